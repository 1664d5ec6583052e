"""Smoke tests of the benchmark harness (`jaxshade._bench`) at tiny sizes; no timing asserts.

- the adversarial scenes agree with the NumPy reference rasterizer at 16..32 pixels;
- the OpenGL peer (`benchmarks/gl_lambert.py`) renders the same Lambert image as
  jaxshade (mean absolute difference < 0.02 over non-silhouette pixels);
- the standard camera covers about 60% of the viewport;
- the analysis (targets, linearity) and the markdown / text writers.
"""

import json

import numpy as np
import pytest

import jaxshade as js
from jaxshade import _bench


GL_REASON = _bench.gl_unavailable_reason()
GL_TOLERANCE = 0.02  # mean |jaxshade - llvmpipe| over interior pixels, RGB in [0, 1]


SMALL = 24  # every scene padded to the same shapes: one rasterize compile for all
SCENES = [
    _bench.scene_fullscreen(SMALL),
    _bench.scene_subpixel(SMALL, n=500, seed=1),
    _bench.scene_one_tile(SMALL, n=300, seed=2),
    _bench.scene_near_wall(SMALL, n_side=6, seed=3),
    _bench.scene_near_spikes(SMALL, n_side=6, seed=4),
]
N_VERT, N_TRI = max(len(s.pos) for s in SCENES), max(len(s.tri) for s in SCENES)


@pytest.mark.parametrize("scene", SCENES, ids=lambda s: s.name)
def test_adversarial_scene_matches_reference(scene):
    row = _bench.check_scene(_bench.pad_scene(scene, N_VERT, N_TRI), SMALL)
    assert "skipped" not in row
    assert row["mismatch"] == 0, row
    assert row["ids_missing"] == 0, row
    assert row["ok"], row
    if not scene.name.startswith("near"):  # exact coverage: snap-safe vertices, nothing ambiguous
        assert row["ids_jaxshade"] == row["ids_reference"] > 0
        assert row["ambiguous_differ"] == 0


def test_padding_draws_nothing():
    scene = _bench.scene_one_tile(16, n=50)
    padded = _bench.pad_scene(scene, len(scene.pos) + 7, 80)
    assert padded.tri.shape == (80, 3) and padded.pos.shape == (len(scene.pos) + 7, 4)
    a = _bench.check_scene(scene, 16)
    b = _bench.check_scene(padded, 16)
    assert a["ids_reference"] == b["ids_reference"] and b["ok"]


@pytest.mark.parametrize("spikes", [False, True])
def test_near_wall_mostly_crosses_the_near_plane(spikes):
    scene = _bench.scene_near_wall(32, n_side=10, spikes=spikes)
    d = scene.pos[:, 2] + scene.pos[:, 3]
    crossing = np.any(d[scene.tri] < 0, 1) & np.any(d[scene.tri] >= 0, 1)
    assert crossing.mean() > 0.5
    assert np.any(scene.pos[:, 3] < 0) == spikes  # spikes reach behind the eye


def test_scene_sizes_follow_the_issue():
    assert len(_bench.scene_fullscreen(512).tri) == 1
    assert _bench.scene_subpixel(64).tri.shape[0] == round(1_000_000 * 64**2 / 512**2)
    assert _bench.standard_mesh(20480).num_triangles == 20480
    assert _bench.standard_mesh(81920).num_triangles == 81920


@pytest.fixture(scope="module")
def lambert_scene():
    """The standard scene (1,280 triangles) at 48², rendered by jaxshade without AA."""
    size = 48
    mesh = _bench.standard_mesh(1280)
    cam = _bench.standard_camera()
    shader = _bench.lambert_shader()
    img = js.render(shader, mesh, cam, (size, size), background=_bench.BACKGROUND, antialias=False)
    mask = _bench.coverage_mask(shader, mesh, cam, size)
    return {"size": size, "mesh": mesh, "cam": cam, "image": np.asarray(img), "mask": mask}


def test_standard_camera_covers_about_60_percent(lambert_scene):
    assert abs(lambert_scene["mask"].mean() - _bench.COVERAGE) < 0.03
    assert _bench.camera_distance() == pytest.approx(2.938, abs=1e-3)


@pytest.mark.skipif(GL_REASON is not None, reason=f"OpenGL peer unavailable: {GL_REASON}")
def test_gl_lambert_agrees_with_jaxshade(lambert_scene):
    size, mesh, cam = lambert_scene["size"], lambert_scene["mesh"], lambert_scene["cam"]
    ours = lambert_scene["image"]
    peer = _bench.load_gl_peer()
    assert peer is not None
    with peer.GLLambert(
        np.asarray(mesh.positions), np.asarray(mesh.normals), np.asarray(mesh.triangles),
        (size, size),
    ) as gl:  # fmt: skip
        theirs = gl.render(np.asarray(cam.world_to_clip()), _bench.LIGHT, _bench.DIFFUSE)
    assert theirs.shape == ours.shape == (size, size, 4)
    interior = _bench._interior(lambert_scene["mask"])  # silhouette pixels excluded
    assert interior.sum() > 0.4 * size * size
    diff = np.abs(ours[..., :3] - theirs[..., :3])[interior]
    assert diff.mean() < GL_TOLERANCE
    lit = ours[..., :3].max(-1) > 0.05
    assert np.mean(lit == (theirs[..., :3].max(-1) > 0.05)) > 0.97


def test_interleaved_rotates_and_summarises():
    calls = []
    fns = {k: (lambda k=k: calls.append(k)) for k in "abc"}
    samples = _bench.interleaved(fns, rounds=3, warmup=0)
    assert calls == list("abcbcacab")
    assert {k: len(v) for k, v in samples.items()} == {"a": 3, "b": 3, "c": 3}
    s = _bench.summary([3.0, 1.0, 2.0])
    assert s["median"] == 2.0 and s["min"] == 1.0 and s["n"] == 3
    assert _bench.paired_ratio([2.0, 4.0, 9.0], [1.0, 1.0, 3.0]) == 3.0


def test_parse_sizes():
    assert _bench.parse_sizes("512, 256", quick=False) == (256, 512)
    assert _bench.parse_sizes(None, quick=True) == _bench.QUICK_SIZES
    assert _bench.parse_sizes(None, quick=False) == _bench.FULL_SIZES
    with pytest.raises(ValueError, match="--sizes"):
        _bench.parse_sizes("big", quick=False)


def test_quick_plan_is_reduced():
    jobs = _bench.plan(True, _bench.QUICK_SIZES, with_cel=True)
    cells = [j.spec for j in jobs if j.kind == "cell"]
    assert {(c["triangles"], c["size"]) for c in cells} <= {
        (t, s) for t in (1280, 20480) for s in (256, 512)
    }
    assert sum(c["effect"] == "cel-shading" for c in cells) == 1
    assert not any(j.kind in ("adversarial-time", "batch") for j in jobs)
    full = _bench.plan(False, (256, 512), with_cel=False)
    assert any(j.kind == "adversarial-time" for j in full)
    assert all(j.spec["effect"] == "lambert" for j in full if j.kind == "cell")


def _cell(effect, tris, size, fwd, **extra):
    times = {"forward": {"median": fwd}, "llvmpipe": {"median": fwd / 3}}
    return {
        "effect": effect, "triangles": tris, "size": size, "coverage": 0.6,
        "first_call_s": 2.5, "times": times, "forward_over_calibration": fwd * 10,
        "vg_over_forward": 2.0, "jacfwd_over_forward": 3.0, "rss_mb": 900.0,
        "jaxshade_over_llvmpipe": 3.0, "grad_params": ["light_direction"], **extra,
    }  # fmt: skip


def _kind(label, batch, sequential, ratio):
    times = {"batch": {"median": batch}, "sequential": {"median": sequential}}
    return {"label": label, "times": times, "sequential_over_batch": ratio,
            "first_call_s": 4.0}  # fmt: skip


def _fake_results():
    cells = [
        _cell("lambert", 20480, 512, 0.050),
        _cell("lambert", 81920, 512, 0.090),
        _cell("lambert", 20480, 1024, 0.180),
        _cell("lambert", 81920, 1024, 0.400, rss_mb=2500.0, jaxshade_over_llvmpipe=1.5),
        _cell("lambert", 1280, 256, 0.010, jaxshade_over_llvmpipe=3.5),
        _cell("cel-shading", 20480, 512, 0.090),
        {"effect": "cel-shading", "triangles": 1280, "size": 256, "error": "boom"},
    ]
    res = {
        "date": "2024-01-01T00:00:00", "quick": False, "rounds": 12, "wall_s": 1.0,
        "machine": _bench.machine_info(), "cells": cells,
        "batch": {"batch": 8, "triangles": 20480, "size": 512, "rss_mb": 700.0,
                  "times": {"vmap": {"median": 0.3}, "sequential": {"median": 0.4}},
                  "sequential_over_vmap": 1.33, "vmap_first_call_s": 4.0,
                  "kinds": {"cameras": _kind("8 cameras", 0.3, 0.4, 1.33),
                            "times": _kind("8 times", 0.5, 0.45, 0.9)}},
        "first_calls": [{"effect": "waves", "size": 512, "mesh": "default (x)",
                         "first_call_s": 3.5, "second_call_s": 0.1},
                        {"effect": "portal", "size": 512, "first_call_s": 5.5,
                         "mesh": "own scene (render_scene; 2 triangles)", "second_call_s": 0.1}],
        "second_process": [{"effect": "waves", "mesh": "m", "cached_first_s": 3.0,
                            "second_process_s": 0.6},
                           {"effect": "portal", "mesh": "m", "cached_first_s": 5.0,
                            "second_process_s": 1.4}],
        "adversarial_checks": [
            {"scene": "subpixel", "note": "n", "size": 32, "triangles": 10, "mismatch": 0,
             "ambiguous_differ": 0, "ambiguous": 0, "ids_jaxshade": 5, "ids_reference": 5,
             "ids_missing": 0, "drawn_reference": 7, "ok": True}],
        "adversarial_times": [
            {"scene": "subpixel", "note": "1M", "size": 512, "triangles": 10**6,
             "first_call_s": 5.0, "times": {"scene": {"median": 1.5}}, "over_standard": 9.0}],
        "notes": ["a note"], "speed_witness_jobs": [30.0, None, 14.0, 20.0],
    }  # fmt: skip
    res["linearity"] = _bench.linearity(res)
    res["targets"] = _bench.targets(res)
    return res


def test_targets_and_linearity():
    res = _fake_results()
    lin = {(r["kind"], r["fixed"]): r for r in res["linearity"]}
    assert lin[("triangles", "512²")]["ratio"] == pytest.approx(1.8)
    assert lin[("triangles", "512²")]["per_step"] == pytest.approx(1.8**0.5)  # 4x -> 2x
    assert lin[("pixels", "81920 tris")]["per_step"] == pytest.approx(0.4 / 0.09)
    status = {t["target"]: t["status"] for t in res["targets"]}
    assert status["forward Lambert / llvmpipe at 20k, 512²"] == "MISS"
    assert status["forward Lambert / llvmpipe at 80k, 1024²"] == "PASS"
    assert status["value_and_grad / forward"] == "PASS"
    assert status["first call, every single-pass effect, 512²"] == "MISS"  # waves at 3.5 s
    assert status["first call, every multi-pass effect, 512²"] == "PASS"  # portal at 5.5 s
    assert status["forward Lambert / llvmpipe at 1,280 triangles"] == "MISS"  # 3.5x
    assert status["first call in a second process, every effect, 512²"] == "MISS"  # portal
    assert status["forward cel shading / Lambert, same mesh and size"] == "MISS"  # 1.8x
    # the worst batch kind: 8 times, 1 / 0.9 of its sequential calls (the cameras pass)
    assert status["vmap of 8 views / as many sequential calls"] == "MISS"
    value = {t["target"]: t["value"] for t in res["targets"]}
    where = {t["target"]: t["where"] for t in res["targets"]}
    assert value["forward cel shading / Lambert, same mesh and size"] == pytest.approx(1.8)
    assert value["vmap of 8 views / as many sequential calls"] == pytest.approx(1 / 0.9)
    assert where["vmap of 8 views / as many sequential calls"] == "worst: 8 times"
    assert value["first call in a second process, every effect, 512²"] == pytest.approx(1.4)
    assert where["first call in a second process, every effect, 512²"] == "worst: portal"
    del res["batch"]["kinds"]  # an earlier run's results: the cameras alone
    batch = {t["target"]: t for t in _bench.targets(res)}
    batch = batch["vmap of 8 views / as many sequential calls"]
    assert batch["status"] == "PASS" and batch["value"] == pytest.approx(1 / 1.33)
    assert status["peak RSS at 80k, 1024², with gradients"] == "MISS"
    assert status["time(4P) / time(P), fixed triangles"] == "MISS"  # 4.44 > 4.4


def test_first_call_samples_merge_into_medians_with_their_range():
    samples = [
        {"effect": "waves", "size": 512, "sample": 0, "mesh": "m", "first_call_s": 3.2,
         "second_call_s": 0.10, "optimised_frame_s": 0.05},
        {"effect": "portal", "size": 512, "sample": 0, "error": "boom"},
        {"effect": "waves", "size": 512, "sample": 1, "mesh": "m", "first_call_s": 2.4,
         "second_call_s": 0.30, "optimised_frame_s": 0.04},
        {"effect": "waves", "size": 512, "sample": 2, "mesh": "m", "first_call_s": 2.6,
         "second_call_s": 0.20, "optimised_frame_s": 0.06},
        {"effect": "portal", "size": 512, "sample": 1, "error": "again"},
    ]  # fmt: skip
    merged = {f["effect"]: f for f in _bench.merge_first_calls(samples)}
    assert merged["waves"]["first_call_s"] == pytest.approx(2.6)
    assert merged["waves"]["second_call_s"] == pytest.approx(0.20)
    assert merged["waves"]["first_call_samples"] == [3.2, 2.4, 2.6]
    assert "sample" not in merged["waves"]
    assert merged["portal"]["error"] == "boom"  # every sample failed: the first error
    rows = _bench._first_rows({"first_calls": list(merged.values())})
    assert ["waves", "m", "2.60 (2.40-3.20)"] == rows[-1][:3]
    jobs = _bench.plan(False, (512,), with_cel=True)
    firsts = [j.spec for j in jobs if j.kind == "first-call" and "process" not in j.spec]
    assert {s["sample"] for s in firsts} == set(range(_bench.FIRST_CALL_SAMPLES))
    assert "cel-shading" in {s["effect"] for s in firsts}
    assert firsts[0]["effect"] != firsts[1]["effect"]  # round-robin over the effects
    # Then every effect twice with a cache of its own, the process filling it first.
    later = [j.spec for j in jobs if j.kind == "first-call" and "process" in j.spec]
    assert {s["effect"] for s in later} == {s["effect"] for s in firsts}
    for effect in {s["effect"] for s in later}:
        pair = [s for s in later if s["effect"] == effect]
        assert [s["process"] for s in pair] == [1, 2] and pair[0]["cache"] == pair[1]["cache"]
    assert len({s["cache"] for s in later}) == len(later) // 2


def test_second_process_pairs_merge_per_effect():
    samples = [
        {"effect": "waves", "process": 1, "mesh": "m", "first_call_s": 2.5},
        {"effect": "fog", "process": 1, "mesh": "s", "first_call_s": 5.0},
        {"effect": "waves", "process": 2, "mesh": "m", "first_call_s": 0.4},
        {"effect": "fog", "process": 2, "error": "boom"},
    ]  # fmt: skip
    merged = {f["effect"]: f for f in _bench.second_processes(samples)}
    assert merged["waves"]["second_process_s"] == 0.4
    assert merged["waves"]["cached_first_s"] == 2.5
    assert merged["fog"]["error"] == "boom"
    rows = _bench._first_rows({
        "first_calls": [{"effect": "waves", "mesh": "m", "first_call_s": 2.6, "second_call_s": 0.1},
                        {"effect": "fog", "mesh": "s", "first_call_s": 5.2, "second_call_s": 0.3}],
        "second_process": list(merged.values())})  # fmt: skip
    assert rows[0][-1] == "0.40" and rows[1][-1] == "error"


def test_markdown_and_text_report(tmp_path):
    res = _fake_results()
    path = tmp_path / "BENCHMARKS.md"
    _bench.write_markdown(res, str(path))
    text = path.read_text()
    for needle in ("# jaxshade benchmarks", "## Machine", "CPU:", "RAM:", "jax ", "OpenGL",
                   "## Results", "| effect | tris |", "## Targets", "PASS", "MISS",
                   "## Linearity", "## Adversarial", "subpixel", "error: boom", "a note",
                   "2024-01-01", "second process s", "Speed witness",
                   "median 20.0 (14.0-30.0) over 3 in the jobs"):  # fmt: skip
        assert needle in text, needle
    assert "| 8 times | 500.0 | 450.0 | 0.90 |" in text  # a row per batch kind
    report = _bench.format_report(res)
    assert "Targets" in report and "lambert" in report
    json.dumps(res)  # the results stay JSON-serialisable
