"""`jaxshade lab`'s server API, through Starlette's TestClient (no browser, no socket).

One lab on cel-shading at 32x32 for the module (its compiled draws are shared). The
references are independent of the lab: `jaxshade.render` of the effect, the DSL's own
messages (`_ops.result_size`), NumPy over the raw node values, `jaxshade.load_shader`.
"""

from __future__ import annotations

import copy
import io
import json
import os
import sys
import time

import numpy as np
import pytest
from browser import data_url_image

import jaxshade as js
from jaxshade import _ops, _shaderfile, effects
from jaxshade._dsl import FRAGMENT, Node


pytest.importorskip("starlette")
from starlette.testclient import TestClient  # noqa: E402

from jaxshade.lab import _server  # noqa: E402


SIZE = (32, 32)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lab")
    return _server.Lab("cel-shading", str(folder), SIZE, token="tok-123")


@pytest.fixture(scope="module")
def client(lab):
    c = TestClient(_server.create_app(lab), base_url="http://127.0.0.1")
    r = c.get("/api/graph?token=tok-123")  # the URL the lab prints: sets the cookie
    assert r.status_code == 200
    return c


def _png(url: str) -> np.ndarray:
    return data_url_image(url, "RGBA")


def _render(client, params=None) -> dict:
    r = client.post("/api/render", json={"params": params or {}})
    assert r.status_code == 200, r.text
    return r.json()


def test_token_required(lab):
    app = _server.create_app(lab)
    bare = TestClient(app, base_url="http://127.0.0.1")
    for url in ("/", "/api/graph", "/api/vocabulary", "/static/lab.js", "/share"):
        r = bare.get(url)
        assert r.status_code == 403, url
        assert "token" in r.json()["error"]
    assert bare.get("/api/graph?token=wrong").status_code == 403
    bare.cookies.set(_server.COOKIE, "wrong")
    assert bare.get("/api/graph").status_code == 403
    ok = TestClient(app, base_url="http://127.0.0.1")
    r = ok.get("/?token=tok-123")
    assert r.status_code == 200 and "litegraph" in r.text
    assert "HttpOnly" in r.headers["set-cookie"] and "SameSite=Strict" in r.headers["set-cookie"]
    assert ok.get("/api/graph").status_code == 200  # the cookie carries the token now
    assert ok.get("/static/vendor/litegraph/LICENSE").status_code == 200


def test_vocabulary_is_the_loaders_op_table(client):
    voc = client.get("/api/vocabulary").json()
    assert [o["op"] for o in voc["ops"]] == list(_shaderfile.OPS)
    assert set(voc["builtins"]) >= {"time", "local_to_screen_matrix", "fragment_position"}


def test_render_matches_jaxshade_and_never_recompiles(client, lab):
    fx = effects.get("cel-shading")
    a = _render(client, {"thickness": 0.04})
    b = _render(client, {"thickness": 0.3, "levels": 3})
    assert b["traces"] == a["traces"] == 1  # new values are arguments: one trace in all
    assert not b["compiled"]
    assert b["ms"] > 0
    img_a, img_b = _png(a["png"]), _png(b["png"])
    scene = _shaderfile.effect_scene(fx, SIZE)
    ref = js.render(fx, scene["mesh"], scene["camera"], SIZE,
                    params={"thickness": 0.3, "levels": 3},
                    background=scene["background"])  # fmt: skip
    np.testing.assert_allclose(img_b, np.clip(np.asarray(ref), 0, 1), atol=1.5 / 255)
    assert np.abs(img_a - img_b).max() > 0.5  # the thicker outline changed pixels
    bad = client.post("/api/render", json={"params": {"nope": 1}})
    assert bad.status_code == 422 and "unknown parameter 'nope'" in bad.json()["error"]
    bad = client.post("/api/render", json={"params": {"thickness": [1, 2]}})
    assert bad.status_code == 422 and "takes 1" in bad.json()["error"]
    assert client.get("/api/graph").status_code == 200  # still serving


def _mismatch_message() -> str:
    """What the DSL itself says for add(float4, float3) in the fragment stage."""
    fake = (Node("input", (), 4, FRAGMENT), Node("input", (), 3, FRAGMENT))
    with pytest.raises(ValueError) as e:
        _ops.result_size("add", fake, (), "")
    return str(e.value).strip().splitlines()[-1].split(": ", 1)[-1]


def test_bad_graph_error_names_the_node(client, lab):
    g = client.get("/api/graph").json()
    doc = copy.deepcopy(g["doc"])
    nodes = doc["shaders"][0]["nodes"]
    color = doc["shaders"][0]["outputs"]["color"]  # a float4 of the fragment stage
    normal = next(n["id"] for n in nodes if n.get("component") == "NORMAL")  # float3, vertex
    frag3 = next(n["id"] for n in nodes if n["op"] == "interpolate" and
                 lab.scene.shader.program.instrs[n["id"]].size == 3)  # fmt: skip
    # a component mismatch: float4 + float3
    nodes.append({"id": 900, "op": "add", "inputs": [color, frag3]})
    doc["shaders"][0]["outputs"]["color"] = 900
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 422
    assert r.json()["node"] == 900
    dsl = _mismatch_message()
    assert "component counts differ" in dsl and dsl.split(";")[0] in r.json()["error"]
    # a vertex value in the fragment stage without interpolate
    nodes[-1] = {"id": 901, "op": "multiply", "inputs": [normal, frag3]}
    doc["shaders"][0]["outputs"]["color"] = color
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 422 and r.json()["node"] == 901
    assert "interpolate" in r.json()["error"]
    # a cycle, and an unconnected input feeding the output
    nodes[-1] = {"id": 902, "op": "negate", "inputs": [903]}
    nodes.append({"id": 903, "op": "negate", "inputs": [902]})
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 422 and r.json()["node"] in (902, 903) and "cycle" in r.json()["error"]
    nodes[-2:] = [{"id": 904, "op": "multiply", "inputs": [color, None]}]
    doc["shaders"][0]["outputs"]["color"] = 904
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 422 and r.json()["node"] == 904
    # nothing changed on the server, and it still renders
    assert client.get("/api/graph").json()["version"] == g["version"]
    assert _render(client)["traces"] >= 1


def test_edit_pending_node_stale_version_and_recompile(client, lab):
    g = client.get("/api/graph").json()
    doc = copy.deepcopy(g["doc"])
    sh = doc["shaders"][0]
    color = sh["outputs"]["color"]
    scene_before = lab.scene
    # a node with an unconnected input waits (no error) and costs no recompile
    sh["nodes"].append({"id": 500, "op": "multiply", "inputs": [color, None]})
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 200, r.text
    g2 = r.json()
    assert g2["version"] == g["version"] + 1
    assert [n["op"] for n in g2["doc"]["shaders"][0]["x-pending"]] == ["multiply"]
    assert lab.scene is scene_before
    # a stale version is refused
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 409 and "reload" in r.json()["error"]
    # wire it: color * 0.5 (a new const) into the output; the image halves
    doc = copy.deepcopy(g2["doc"])
    sh = doc["shaders"][0]
    pend = sh.pop("x-pending")[0]
    sh["nodes"].append({"id": 600, "op": "const", "value": [0.5]})
    pend["inputs"] = [color, 600]
    sh["nodes"].append(pend)
    sh["outputs"]["color"] = pend["id"]
    before = _png(_render(client)["png"])
    raw_before, _ = lab.scene.image()
    r = client.post("/api/graph", json={"version": g2["version"], "doc": doc})
    assert r.status_code == 200, r.text
    after = _png(_render(client)["png"])
    raw_after, _ = lab.scene.image()
    _, fg = lab.scene.raw_values([])  # coverage (the background is opaque too)
    assert lab.scene is not scene_before
    np.testing.assert_allclose(raw_after[fg], raw_before[fg] * 0.5, rtol=1e-6)
    np.testing.assert_array_equal(after[~fg], before[~fg])  # the background stays
    # undo: post the earlier document back
    r = client.post("/api/graph", json={"version": r.json()["version"], "doc": g["doc"]})
    assert r.status_code == 200
    np.testing.assert_array_equal(_png(_render(client)["png"]), before)


def test_rename_parameter(client):
    g = client.get("/api/graph").json()
    doc = copy.deepcopy(g["doc"])
    sh = doc["shaders"][0]
    for p in sh["parameters"]:
        if p["name"] == "ambient":
            p["name"] = "base light"  # read as base_light, as the DSL does
    for n in sh["nodes"]:
        if n.get("name") == "ambient":
            n["name"] = "base light"
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 200, r.text
    assert "base_light" in r.json()["params"] and "ambient" not in r.json()["params"]
    a = _render(client, {"base_light": 0.2})
    b = _render(client, {"base_light": 0.9})
    assert np.abs(_png(a["png"]) - _png(b["png"])).max() > 0.3
    r = client.post("/api/graph", json={"version": r.json()["version"], "doc": g["doc"]})
    assert r.status_code == 200


def test_previews_one_compile_ranges_and_nonfinite(client, lab):
    g = client.get("/api/graph").json()
    doc = copy.deepcopy(g["doc"])
    sh = doc["shaders"][0]
    prog = lab.scene.shader.program
    frag3 = next(i.out for i in prog.instrs if i.op == "normalize" and i.stage == "fragment")
    # sqrt(x of the normal): NaN where x < 0
    sh["nodes"] += [{"id": 700, "op": "extract", "inputs": [frag3], "components": [0]},
                    {"id": 701, "op": "sqrt", "inputs": [700]},
                    {"id": 702, "op": "add", "inputs": [sh["outputs"]["color"], 701]}]  # fmt: skip
    r = client.post("/api/graph", json={"version": g["version"], "doc": doc})
    assert r.status_code == 200, r.text
    g2 = r.json()
    ids = {n["op"] + str(n.get("inputs")): n["id"] for n in g2["doc"]["shaders"][0]["nodes"]}
    x = next(v for k, v in ids.items() if k.startswith("extract[" + str(frag3)))
    root = next(v for k, v in ids.items() if k == f"sqrt[{x}]")
    ambient = next(n["id"] for n in g2["doc"]["shaders"][0]["nodes"] if n.get("name") == "ambient")
    vert = next(n["id"] for n in g2["doc"]["shaders"][0]["nodes"] if n.get("component") == "NORMAL")
    color = g2["doc"]["shaders"][0]["outputs"]["color"]
    want = [x, root, ambient, vert, color]
    r = client.post("/api/preview", json={"nodes": want, "params": {"ambient": 0.35}})
    assert r.status_code == 200, r.text
    out = r.json()
    # the selector function (every node), then, since the sqrt is NaN somewhere and a NaN
    # leaks into the selector's sums, the exact draws of these nodes: two compiles
    assert out["traces"] == 2
    pv = {int(k): v for k, v in out["previews"].items()}
    assert set(pv) == set(want)
    assert pv[ambient]["range"] == pytest.approx([0.35, 0.35])  # a uniform: its value
    assert pv[vert]["size"] == 3  # a vertex value, interpolated to pixels
    # NumPy over the raw values: sqrt is NaN exactly where x < 0
    raw, covered = lab.scene.raw_values(want, {"ambient": 0.35})  # the same compiled call
    xs = raw[want.index(x)][..., 0]
    assert pv[root]["nonfinite"] == int(np.sum(covered & (xs < 0))) > 0
    assert pv[x]["range"] == pytest.approx([xs[covered].min(), xs[covered].max()], abs=1e-6)
    img = _png(pv[root]["png"])
    nan_px = covered & (xs < 0)
    np.testing.assert_allclose(
        img[nan_px][:, :3], np.broadcast_to((1.0, 0.0, 1.0), (nan_px.sum(), 3))
    )
    # the output node's preview is the rendered image where covered
    rnd = _png(_render(client, {"ambient": 0.35})["png"])
    np.testing.assert_allclose(_png(pv[color]["png"])[covered][:, :3], rnd[covered][:, :3],
                               atol=1.5 / 255)  # fmt: skip
    # new values, same nodes: no new compile
    r = client.post("/api/preview", json={"nodes": want, "params": {"ambient": 0.5}})
    assert r.json()["traces"] == 2
    assert client.post("/api/preview", json={"nodes": "x"}).status_code == 400
    r = client.post("/api/graph", json={"version": g2["version"], "doc": g["doc"]})
    assert r.status_code == 200


def test_selector_previews_equal_exact_draws_and_compile_once(client, lab):
    sc = lab.scene
    drawable = sc.drawable()
    info = {int(k): v for k, v in client.get("/api/graph").json()["info"].items()}
    assert drawable == sorted(k for k, v in info.items()
                              if v["stage"] != "const" and 1 <= v["size"] <= 4)  # fmt: skip
    stages = {}
    for k in drawable:  # one node of each stage
        stages.setdefault(info[k]["stage"], k)
    some = sorted(stages.values())
    first, cov = sc.raw_values(some, {"ambient": 0.4})
    every, _ = sc.raw_values(drawable, {"ambient": 0.4})  # every node: no new compile
    traces = sc.value_traces
    sc.raw_values(drawable[::-1][:5], {"ambient": 0.6})
    assert sc.value_traces == traces  # any set, any values: the same compiled function
    np.testing.assert_array_equal(every[[drawable.index(k) for k in some]], first)
    # the exact path (one draw per node, an independent compile) gives the same values,
    # to the ~1e-4 two programs fused differently differ by at the suite's compile options
    # (tests/conftest.py); a wrong node's values differ by far more
    fn, kept = sc._values_fn(tuple(some))
    exact = np.asarray(fn(sc.arrays({"ambient": 0.4})))
    np.testing.assert_allclose(exact[:-1], first, rtol=0, atol=1e-3)
    np.testing.assert_array_equal(exact[-1, ..., 3] > 0.5, cov)


def test_save_load_round_trip_and_paths(client, lab, tmp_path):
    before = _render(client, {"thickness": 0.1})
    r = client.post("/api/save", json={"path": "sub/cel.jss.json"})
    assert r.status_code == 200, r.text
    full = os.path.join(lab.folder, "sub", "cel.jss.json")
    loaded = js.load_shader(full)  # an ordinary shader file
    ref = loaded.render_scene(SIZE, params={"thickness": 0.1})
    np.testing.assert_allclose(_png(before["png"]), np.clip(np.asarray(ref), 0, 1), atol=1.5 / 255)
    assert "sub/cel.jss.json" in client.get("/api/files").json()["files"]
    r = client.post("/api/load", json={"path": "sub/cel.jss.json"})
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(_png(_render(client, {"thickness": 0.1})["png"]),
                                  _png(before["png"]))  # fmt: skip
    # paths outside the folder are refused, for save and load
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x.jss.json").write_text(open(full).read())
    os.symlink(outside, os.path.join(lab.folder, "link"))
    os.symlink(outside / "x.jss.json", os.path.join(lab.folder, "y.jss.json"))
    for path, what in [("../x.jss.json", ".."), ("sub/../../x.jss.json", ".."),
                       (str(outside / "x.jss.json"), "absolute"), ("/etc/x.jss.json", "absolute"),
                       ("link/x.jss.json", "outside"), ("y.jss.json", "outside"),
                       ("cel.txt", ".jss.json"), ("", "file name"), (3, "file name")]:  # fmt: skip
        for ep in ("/api/save", "/api/load"):
            r = client.post(ep, json={"path": path})
            assert r.status_code == 400, (ep, path, r.text)
            assert what in r.json()["error"], (path, r.json())
    assert open(outside / "x.jss.json").read() == open(full).read()  # not overwritten
    assert client.post("/api/load", json={"path": "none.jss.json"}).status_code == 404
    (tmp_path / "bad").mkdir()
    with open(os.path.join(lab.folder, "bad.jss.json"), "w") as f:
        f.write('{"format": "jaxshade-shader", "version": 1, "shaders": []}')
    r = client.post("/api/load", json={"path": "bad.jss.json"})
    assert r.status_code == 422 and "shaders" in r.json()["error"]


def test_body_and_upload_limits(client, monkeypatch):
    monkeypatch.setattr(_server, "BODY_LIMIT", 1000)
    r = client.post("/api/render", content=json.dumps({"params": {}, "pad": "x" * 2000}),
                    headers={"content-type": "application/json"})  # fmt: skip
    assert r.status_code == 413 and "limit" in r.json()["error"]

    def chunks():  # no content-length: the streamed body is counted
        for _ in range(10):
            yield b" " * 200

    r = client.post("/api/graph", content=chunks())
    assert r.status_code == 413
    monkeypatch.setattr(_server, "UPLOAD_LIMIT", 5000)
    r = client.post("/api/fit", files={"target": ("t.png", b"0" * 6000, "image/png")},
                    data={"params": "thickness"})  # fmt: skip
    assert r.status_code == 413
    r = client.post("/api/fit", files={"target": ("t.png", b"not an image", "image/png")},
                    data={"params": "thickness"})  # fmt: skip
    assert r.status_code == 400 and "not an image" in r.json()["error"]
    assert client.post("/api/render", content=b"{nope").status_code == 400


def test_share(client):
    r = client.get("/api/share")
    assert r.status_code == 200
    out = r.json()
    assert "<canvas" in out["html"] and "jaxshade-data" in out["html"]
    assert out["snippet"].startswith("<iframe")
    page = client.get("/share?params=" + json.dumps({"thickness": 0.2}))
    assert page.status_code == 200 and "<canvas" in page.text


def test_fit_errors_and_cancel(client, monkeypatch):
    from PIL import Image

    from jaxshade import fit as jfit

    calls = []

    def slow_fit(shader, mesh, cam, target, params, init, size, max_steps, callback, **kw):
        # the lab's job (progress, cancel), not the solver, is under test here
        # (test_lab_browser fits for real): one call of fit, a callback per step
        calls.append(max_steps)
        p = {n: np.asarray(init[n], np.float32) for n in params}
        best = {n: v.copy() for n, v in p.items()}
        for k in range(1, max_steps + 1):
            time.sleep(0.02)
            p = {n: v + np.float32(0.01) for n, v in p.items()}
            if k == 3:
                best = {n: v.copy() for n, v in p.items()}
            info = jfit.FitProgress(step=k, index=k, loss=1.0 / k, params=p, phase="solve",
                                    level=size, renders=k, best_loss=1.0 / k,
                                    seconds=0.02 * k)  # fmt: skip
            if callback(info):
                break
        # a stopped fit returns its best point (here: step 3), not the last one
        return type("R", (), {"params": best, "loss": 1.0 / 3, "steps": k,
                              "success": False})()  # fmt: skip

    monkeypatch.setattr(jfit, "fit", slow_fit)

    buf = io.BytesIO()
    Image.new("RGBA", (64, 64), (200, 30, 30, 255)).save(buf, format="PNG")
    png = buf.getvalue()
    r = client.post("/api/fit", files={"target": ("t.png", png, "image/png")}, data={"params": ""})
    assert r.status_code == 400 and "tick" in r.json()["error"]
    r = client.post("/api/fit", files={"target": ("t.png", png, "image/png")},
                    data={"params": "nope"})  # fmt: skip
    assert r.status_code == 400 and "unknown parameter" in r.json()["error"]
    r = client.post("/api/fit", files={"target": ("t.png", png, "image/png")},
                    data={"params": "ambient", "steps": "400"})  # fmt: skip
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "running"
    assert client.post("/api/fit", files={"target": ("t.png", png, "image/png")},
                       data={"params": "ambient"}).status_code == 409  # fmt: skip
    time.sleep(0.35)
    client.post("/api/fit/cancel")
    t0 = time.time()
    while client.get("/api/fit").json()["state"] == "running" and time.time() - t0 < 120:
        time.sleep(0.2)
    st = client.get("/api/fit").json()
    assert st["state"] == "cancelled", st
    assert calls == [400]  # ONE call of fit, with the steps asked for
    n = len(st["losses"])
    assert 3 < n < 400 and st["steps"] == n  # stopped by the callback, at once
    assert st["losses"] == [1.0 / k for k in range(1, n + 1)]  # the loss of every step
    assert st["levels"] == [list(SIZE)] * n
    # the values reported at the end are the result's (a cancelled fit's best point)
    assert st["params"]["ambient"][0] == pytest.approx(0.2 + 0.03)
    assert st["loss"] == pytest.approx(1.0 / 3)


def test_missing_extra_names_it(monkeypatch, capsys):
    import importlib

    monkeypatch.setitem(sys.modules, "starlette", None)
    monkeypatch.setitem(sys.modules, "starlette.applications", None)
    monkeypatch.delitem(sys.modules, "jaxshade.lab._server")
    import jaxshade.lab

    monkeypatch.delattr(jaxshade.lab, "_server")  # `from . import _server` imports again
    with pytest.raises(js.JaxshadeError, match=r"jaxshade\[lab\]"):
        importlib.import_module("jaxshade.lab._server")
    from jaxshade._cli import main

    assert main(["lab", "cel-shading", "--no-browser"]) == 2  # a message, no traceback
    assert "pip install 'jaxshade[lab]'" in capsys.readouterr().err


def test_cli_lab_unknown_effect(capsys):
    from jaxshade._cli import main

    assert main(["lab", "nope", "--no-browser"]) == 2
    assert "cel-shading" in capsys.readouterr().err
    assert main(["lab", "missing.jss.json", "--no-browser"]) == 2


def test_the_lab_imports_only_public_jaxshade():
    """DESIGN.md: the lab calls the public API only. No module of jaxshade/lab imports a
    private jaxshade module (``jaxshade._x``, ``from jaxshade import _x``, ``from .. import
    _x``); its own private modules (``from . import _graph``) are its business."""
    import ast

    import jaxshade.lab

    folder = os.path.dirname(jaxshade.lab.__file__)
    bad, seen = [], 0
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".py"):
            continue
        tree = ast.parse(open(os.path.join(folder, name), encoding="utf-8").read())
        for node in ast.walk(tree):
            mods: list[str] = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level == 1:  # from . import _graph: the lab's own modules
                    continue
                base = node.module or ""
                if node.level >= 2:  # from .. (jaxshade) or from ..x
                    base = "jaxshade" + ("." + base if base else "")
                mods = [f"{base}.{a.name}" for a in node.names] + [base]
            for m in mods:
                parts = m.split(".")
                if parts[0] == "jaxshade":
                    seen += 1
                    if any(p.startswith("_") for p in parts[1:]):
                        bad.append(f"{name}:{getattr(node, 'lineno', '?')}: {m}")
    assert seen > 3  # the walk saw the lab's jaxshade imports
    assert not bad, bad


def test_shader_file_format_describes_every_effects_nodes():
    fmt = js.shader_file_format()
    assert fmt["suffix"] == ".jss.json" and fmt["limits"]["file_bytes"] > 0
    used = set()
    for name in effects.names():
        doc = js.shader_document(effects.get(name))
        for sh in doc["shaders"]:
            for nd in sh["nodes"]:
                spec = fmt["ops"][nd["op"]]  # every op an effect uses is described
                used.add(nd["op"])
                lo, hi = spec["inputs"]
                assert lo <= len(nd.get("inputs", [])) <= hi, nd
                assert set(nd) - {"id", "op", "inputs"} <= set(spec["fields"]), nd
    assert len(used) > 20
    # a step-like op has an exact forward and a surrogate derivative: the DSL's list
    assert {op for op, s in fmt["ops"].items() if s["step"]} == set(_ops.STEP_OPS)
    assert fmt["builtins"]["time"] == 1 and fmt["components"]["NORMAL"] == 3
    # what the format says a file is, parse_shader reads (and names what is wrong)
    doc = js.shader_document(effects.get("cel-shading"))
    want = effects.get("cel-shading").parameters.keys()
    assert js.parse_shader(json.dumps(doc)).parameters.keys() == want
    doc["shaders"][0]["nodes"][0]["op"] = "no_such_op"
    with pytest.raises(js.ShaderFileError, match=r"shaders\[0\]\.nodes\[0\]"):
        js.parse_shader(json.dumps(doc))
    assert js.parameter_name(" diffuse color-2") == "diffuse_color_2"


def test_multipass_previews_the_main_pass(tmp_path):
    """shadow-mapping: the main pass's nodes are previewed with the shadow map the first
    pass draws; the colour's preview is the scene's picture where the main pass drew."""
    lab = _server.Lab("shadow-mapping", str(tmp_path), (16, 16), token="t")
    assert lab.scene.multipass
    sh = lab.doc["shaders"][0]
    color = sh["outputs"]["color"]
    sampled = next(n["id"] for n in sh["nodes"] if n["op"] == "sample_texture")
    out = lab.scene.values([color, sampled])
    assert set(out) == {color, sampled} and out[color]["nonfinite"] == 0
    raw, covered = lab.scene.raw_values([color])
    ref = np.asarray(js.parse_shader(json.dumps(lab.doc)).render_scene((16, 16)))
    assert 0.2 < covered.mean() < 1.0  # the main pass's surface, not the background
    # Two programs (the preview's selector and the scene's draw) compute the same float32
    # values, fused differently: equal to round-off (2.6e-5 seen), not bit for bit; the
    # wrong pass or a missing shadow map would differ by tenths.
    np.testing.assert_allclose(raw[0][covered][:, :3], ref[covered][:, :3], atol=2e-4)
    # the shadow map reached the preview: the sampled depth is not all one value
    lo, hi = out[sampled]["range"]
    assert hi > lo
    with pytest.raises(_server._Refused, match="multi-pass"):
        lab.fit_start(np.zeros((16, 16, 4), np.float32), ["ambient"], {}, 4)
    with pytest.raises(_server._Refused, match="multi-pass"):
        lab.share()
