"""Batches sharded over devices (`render_batch`, `animate`, `fit`'s views) and two
processes joined by `jax.distributed`.

The suite's own process has one CPU device, so the sharded runs are subprocesses
(tests/shard_worker.py) started with XLA_FLAGS forcing host devices before jax is
imported; each runs several checks against unsharded references it computes itself.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest


WORKER = os.path.join(os.path.dirname(__file__), "shard_worker.py")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Two programs (sharded and not) fused differently agree to ~1e-5 at the suite's compile
# options (tests/conftest.py); a view, parameter or frame sent to the wrong device or
# shard differs by more than the spread between them (> 0.05).
PROGRAMS = 1e-4


def _env(devices: int) -> dict:
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
    flags.append(f"--xla_force_host_platform_device_count={devices}")
    if not any("xla_backend_optimization_level" in f for f in flags):
        flags.append("--xla_backend_optimization_level=0")  # as conftest sets
    env.update(XLA_FLAGS=" ".join(flags), JAX_PLATFORMS="cpu", JAXSHADE_NO_CACHE="1")
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _run(args, env, timeout=300):
    proc = subprocess.run([sys.executable, WORKER, *args], env=env, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
    out = tmp_path_factory.mktemp("shard") / "out.json"
    _run(["devices", str(out), "--fit"], _env(4))
    return json.loads(out.read_text())


def test_subprocess_sees_four_devices(four_devices):
    assert four_devices["devices"] == [0, 1, 2, 3]


def test_render_batch_of_views_equals_renders_one_view_per_device(four_devices):
    r = four_devices["views"]
    assert r["spread"] > 0.05  # the views differ, so a mix-up would show
    assert r["diff"] < PROGRAMS and r["shard_diff"] < PROGRAMS
    # Each of the 4 devices holds (and computed) one of the 4 views.
    assert sorted(d for d, _ in r["shards"]) == [0, 1, 2, 3]
    assert all(shape == [1, 16, 16, 4] for _, shape in r["shards"])


def test_render_batch_of_params_and_times_padded_to_the_devices(four_devices):
    r = four_devices["params"]
    assert r["shape"] == [3, 16, 16, 4]  # 3 images over 2 devices: padded, then trimmed
    assert r["spread"] > 0.05 and r["diff"] < PROGRAMS


def test_animate_shards_each_batch_and_equals_frame_renders(four_devices):
    r = four_devices["animate"]
    assert r["shape"] == [6, 16, 16, 4]
    assert r["spread"] > 0.05 and r["diff"] < PROGRAMS
    assert len(r["batch_shards"]) == 2  # 6 frames in batches of 4
    for batch in r["batch_shards"]:
        assert sorted(d for d, _ in batch) == [0, 1, 2, 3]
        assert all(shape == [1, 16, 16, 4] for _, shape in batch)


def test_animate_sequential_effect_sharded(four_devices):
    r = four_devices["sequential"]
    assert r["spread"] > 0.05 and r["diff"] < 1e-5


@pytest.fixture(scope="module")
def single_fit():
    """The multi-view fit in this process: one device, the views one after another."""
    import jax
    import shard_worker  # tests/ is on sys.path (conftest)

    assert len(jax.devices()) == 1
    return shard_worker.fit_views()


def test_fit_views_sharded_equals_single_device(four_devices, single_fit):
    r = four_devices["fit"]
    # The views' renders went through shard_map over the 4 devices (4 views per batch).
    assert r["sharded_calls"] and all(c == [4, 4] for c in r["sharded_calls"])
    # One compile of the solver's step for the whole fit (the start check included): its
    # iterate and state are placed on the 4 devices as the step returns them.
    assert r["step_compiles"] == 1
    adam = four_devices["adam"]  # and so with Adam's step
    assert adam["step_compiles"] == 1 and adam["loss"] < adam["start"]
    assert abs(single_fit.params["ambient"] - 0.3) < 1e-4  # the fit converged from 0.1
    assert abs(r["ambient"] - single_fit.params["ambient"]) < 1e-6
    assert r["steps"] == single_fit.steps and r["success"] == single_fit.success
    np.testing.assert_allclose(r["loss"], single_fit.loss, rtol=1e-3, atol=1e-9)


def test_integer_candidates_sharded_equal_one_device(four_devices):
    import shard_worker

    r, one = four_devices["integer"], shard_worker.integer_fit()
    # The scans of the integer search went through shard_map, one candidate per device
    # a call (the 8 candidates: 2 calls), all one program.
    assert len(r["scans"]) >= 2 and all(n == 4 for n in r["scans"]) and r["compiles"] == 1
    assert one.params["k"] == 5 and r["k"] == 5 and r["success"] and one.success
    np.testing.assert_allclose(r["loss"], one.loss, rtol=1e-6, atol=1e-12)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_with_jax_distributed(tmp_path, single_fit):
    coordinator = f"127.0.0.1:{_free_port()}"
    env = _env(1)
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                WORKER,
                "process",
                str(tmp_path / f"p{i}.npz"),
                coordinator,
                "2",
                str(i),
                "--fit",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        for i in range(2)
    ]
    for p in procs:
        out, _ = p.communicate(timeout=300)
        assert p.returncode == 0, out[-4000:]
    got = [np.load(tmp_path / f"p{i}.npz") for i in range(2)]
    assert all(int(g["devices"]) == 2 for g in got)  # each process sees both devices
    # `jaxshade animate --coordinator ...`: process 0 wrote the GIF, process 1 nothing;
    # its frames are those of the same command in this process (one device).
    import shard_worker
    from PIL import Image, ImageSequence

    from jaxshade._cli import main

    assert not (tmp_path / "p1.gif").exists()
    assert main(shard_worker.animate_cli(str(tmp_path / "ref.gif"))) == 0

    def frames(path):
        with Image.open(path) as im:
            return np.stack([np.asarray(f.convert("RGBA")) for f in ImageSequence.Iterator(im)])

    want = frames(tmp_path / "ref.gif")
    assert len(want) >= 2 and np.abs(want[0].astype(int) - want[-1]).max() > 10  # it moves
    np.testing.assert_array_equal(frames(tmp_path / "p0.gif"), want)
    for g in got:  # every process has the same fit as one process
        assert abs(float(g["ambient"]) - single_fit.params["ambient"]) < 1e-6
        assert int(g["steps"]) == single_fit.steps
        np.testing.assert_allclose(float(g["loss"]), single_fit.loss, rtol=1e-3, atol=1e-9)


def test_cli_scale_out_options_are_checked(tmp_path, capsys):
    from jaxshade._cli import main

    out = str(tmp_path / "x.gif")
    assert main(["animate", "waves", "-o", out, "--devices", "5"]) == 2
    assert "`devices` must be between 1 and 1" in capsys.readouterr().err
    assert main(["animate", "waves", "-o", out, "--coordinator", "127.0.0.1:1"]) == 2
    assert "go together" in capsys.readouterr().err
    assert not os.path.exists(out)


def test_devices_argument_is_checked():
    import jaxshade as js
    from jaxshade import _shard

    with pytest.raises(ValueError, match="between 1 and"):
        _shard.resolve_devices(0)
    with pytest.raises(TypeError, match="`devices` must be"):
        _shard.resolve_devices("all")
    with pytest.raises(ValueError, match="needs a batch"):
        js.render_batch(js.Shader(), js.meshes.triangle())
    with pytest.raises(ValueError, match="batch lengths differ"):
        js.render_batch(None, None, cameras=[js.Camera.look_at()], times=[0.0, 1.0])
