"""`jaxshade lab` in a real browser: Debian's chromium driven by Playwright against the real
server (`python -m jaxshade lab` in a subprocess on a free port), as a person uses it.

The steps share one page and run in order (each one builds on the last): load
cel-shading; drag the thickness slider and see the image change with no recompile; add
a node and wire it into the colour; make a bad connection and see the error at the node;
preview a node; save and reload the file and get the same image; fit one parameter to a
target and see its slider move; share; and a request without the token is refused.
Renders are 40x40. References are independent of the page: `jaxshade.load_shader` of
the saved file, rendered in this process.

Without chromium or playwright the tests skip, unless JAXSHADE_REQUIRE_BROWSER=1.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from browser import data_url_image, lab_fit, lab_idle, lab_page, lab_server, require

import jaxshade as js


SIZE = (40, 40)


pytestmark = require("starlette", "uvicorn")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("lab")


@pytest.fixture(scope="module")
def server(folder):
    with lab_server("cel-shading", folder, SIZE) as url:
        yield url


@pytest.fixture(scope="module")
def page(server):
    with lab_page(server) as pg:
        yield pg


_idle = lab_idle


def _img(page, sel="#render") -> np.ndarray:
    return data_url_image(page.eval_on_selector(sel, "e => e.src"))


def _gl(page) -> np.ndarray:
    page.wait_for_function("(() => { const w = document.getElementById('gl').contentWindow;"
                           " return w.jaxshade && w.jaxshade.ready; })()")  # fmt: skip
    url = page.evaluate("document.getElementById('gl').contentDocument.getElementById('c')"
                        ".toDataURL('image/png')")  # fmt: skip
    return data_url_image(url)


def test_1_loads_cel_shading(page):
    assert page.inner_text("#name") == "cel-shading"
    n_doc = page.evaluate("window.lab.graph.doc.shaders[0].nodes.length")
    assert page.evaluate("window.lab.lg._nodes.length") == n_doc + 1  # and the output node
    names = page.eval_on_selector_all("[data-param]", "es => es.map(e => e.dataset.param)")
    assert {"thickness", "levels", "ambient", "diffuse_color"} <= set(names)
    assert page.get_attribute("[data-param=levels]", "type") == "number"  # integer stepper
    assert page.get_attribute("[data-param=diffuse_color]", "type") == "color"
    # the JAX render and the WebGL viewport (part 1's GLSL) show the same picture
    err = np.abs(_img(page) - _gl(page)).max(-1)
    assert np.mean(err > 0.05) < 0.06 and np.median(err) < 0.02


def test_2_drag_thickness_slider(page):
    before = _img(page)
    renders = page.evaluate("window.lab.renders")
    box = page.locator("[data-param=thickness]").bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 4, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.5, y, steps=4)
    page.mouse.up()
    page.wait_for_function(f"window.lab.renders > {renders} && window.lab.idle()")
    value = page.evaluate("window.lab.values.thickness[0]")
    assert value > 0.1
    after = _img(page)
    assert np.abs(after - before).max() > 0.3  # a thicker outline
    assert page.evaluate("window.lab.lastRender.traces") == 1  # values never recompile
    assert re.fullmatch(r"\d+\.\d ms", page.inner_text("#frametime"))
    page.wait_for_timeout(100)
    err = np.abs(after - _gl(page)).max(-1)  # the viewport followed the slider
    assert np.mean(err > 0.05) < 0.06


def _slot_xy(page, node_expr: str, slot: int, is_input: bool) -> tuple[float, float]:
    """Page coordinates of a node's slot on the litegraph canvas."""
    xy = page.evaluate(f"""(() => {{
        const n = {node_expr}, C = window.lab.canvas;
        const p = n.getConnectionPos({str(is_input).lower()}, {slot});
        const q = C.ds.convertOffsetToCanvas(p);
        const r = C.canvas.getBoundingClientRect();
        return [r.left + q[0], r.top + q[1]];
    }})()""")
    return xy[0], xy[1]


def test_3_add_a_node_and_wire_it_into_the_colour(page):
    before = _img(page)
    version = page.evaluate("window.lab.graph.version")
    page.fill("#addop", "multiply")
    page.press("#addop", "Enter")
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
    pending = page.evaluate("window.lab.graph.doc.shaders[0]['x-pending']")
    assert [n["op"] for n in pending] == ["multiply"]  # waits for its inputs, no error
    mid = pending[0]["id"]
    page.fill("#addop", "const")
    page.press("#addop", "Enter")
    _idle(page)
    # wire: colour -> multiply.a, const 0.5 -> multiply.b, multiply -> output colour
    mid = page.evaluate("window.lab.graph.doc.shaders[0]['x-pending'][0].id")  # renumbered
    page.evaluate(f"""(() => {{
        const L = window.lab, out = L.output(), m = L.byJs({mid});
        const link = L.lg.links[out.inputs[1].link];
        const color = L.lg.getNodeById(link.origin_id);
        const consts = L.lg._nodes.filter(n => n.properties.op === 'const');
        const c = consts.reduce((a, b) => (b.properties.jsid > a.properties.jsid ? b : a));
        c.widgets[0].value = '0.5'; c.setField('value', '0.5');
        color.connect(0, m, 0);
        c.connect(0, m, 1);
    }})()""")
    _idle(page)
    assert page.evaluate("window.lab.error") is None, page.inner_text("#status")
    # the multiply is complete now (renumbered after its inputs): the one feeding nothing
    page.evaluate("window._mid = window.lab.lg._nodes.find(n => n.properties.op === 'multiply'"
                  " && !(n.outputs[0].links || []).length).properties.jsid")  # fmt: skip
    # the last wire with the mouse: drag from the multiply's output to the output's colour
    page.evaluate("window.lab.canvas.ds.offset = [0, 0]; window.lab.canvas.ds.scale = 0.5;"
                  "(() => { const m = window.lab.byJs(window._mid); m.pos = [60, 520];"
                  " window.lab.output().pos = [300, 520]; window.lab.canvas.setDirty(true, true);"
                  " window.lab.canvas.draw(true, true); })()")  # fmt: skip
    x0, y0 = _slot_xy(page, "window.lab.byJs(window._mid)", 0, False)
    x1, y1 = _slot_xy(page, "window.lab.output()", 1, True)
    version = page.evaluate("window.lab.graph.version")
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=6)
    page.mouse.up()
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
    doc = page.evaluate("window.lab.graph.doc.shaders[0]")
    col = doc["nodes"][doc["outputs"]["color"]]
    assert col["op"] == "multiply", page.inner_text("#status")
    assert doc["outputs"]["color"] == page.evaluate("window._mid")
    assert "error" not in page.inner_text("#status")
    after = _img(page)
    changed = np.abs(after - before).max(-1) > 0.05
    assert changed.mean() > 0.1  # the lit mesh got darker (x 0.5)
    assert np.all(after <= before + 1.5 / 255)  # and nothing got brighter


def test_4_bad_connection_shows_the_error_at_the_node(page):
    version = page.evaluate("window.lab.graph.version")
    page.evaluate("""(() => {
        const L = window.lab, m = L.byJs(window._mid);
        const normal = L.lg._nodes.find(n => n.properties.component === 'NORMAL');
        normal.connect(0, m, 1);   // a vertex-stage value into a fragment-stage multiply
    })()""")
    page.wait_for_function("window.lab.error !== null && window.lab.idle()")
    err = page.evaluate("window.lab.error")
    assert err["node"] == page.evaluate("window._mid")
    assert "interpolate" in err["error"]
    assert page.evaluate("window.lab.byJs(window._mid).labError") == err["error"]
    assert "interpolate" in page.inner_text("#status")
    assert page.evaluate("window.lab.graph.version") == version  # the server kept its graph
    page.click("#undo")  # back to the last good graph
    page.wait_for_function("window.lab.error === null")
    assert page.evaluate("window.lab.byJs(window._mid).labError") is None
    # undo, redo: the history of accepted graphs (both compiled already: no wait)
    wired = _img(page)
    page.click("#undo")
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
    doc = page.evaluate("window.lab.graph.doc.shaders[0]")
    assert doc["nodes"][doc["outputs"]["color"]]["op"] != "multiply"
    assert np.abs(_img(page) - wired).max() > 0.1
    page.click("#redo")
    page.wait_for_function(f"window.lab.graph.version > {version + 1} && window.lab.idle()")
    doc = page.evaluate("window.lab.graph.doc.shaders[0]")
    assert doc["nodes"][doc["outputs"]["color"]]["op"] == "multiply"
    np.testing.assert_array_equal(_img(page), wired)


def test_5_preview_a_node(page):
    page.evaluate("""(() => {
        const L = window.lab;
        const sat = L.lg._nodes.find(n => n.properties.op === 'saturate');
        L.canvas.selectNodes([sat, L.byJs(window._mid)]);
        window._sat = sat.properties.jsid;
    })()""")
    page.click("#preview")
    page.wait_for_function("window.lab.previewCount > 0 && window.lab.idle()", timeout=90_000)
    p = page.evaluate(
        "(() => { const p = window.lab.byJs(window._sat).preview;"
        " return {range: p.range, size: p.size, nonfinite: p.nonfinite}; })()"
    )
    assert p["size"] == 1 and p["nonfinite"] == 0
    assert 0 <= p["range"][0] < p["range"][1] <= 1  # saturate: a grey ramp within [0, 1]
    assert page.evaluate("window.lab.byJs(window._mid).preview.size") == 4
    assert page.evaluate("window.lab.previewTraces") == 1  # both from one compiled call
    assert "range" in page.inner_text("#bigtext")
    big = _img(page, "#bigimg")
    assert big.std() > 0.05  # an image, not a flat colour


def test_6_save_and_reload_gives_the_same_image(page, folder):
    before = _img(page)
    page.fill("#path", "mine.jss.json")
    page.click("#save")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
    saved = folder / "mine.jss.json"
    assert saved.exists()
    # the saved file is an ordinary shader file: jaxshade renders the lab's image from it
    ref = np.clip(np.asarray(js.load_shader(str(saved)).render_scene(SIZE))[..., :3], 0, 1)
    np.testing.assert_allclose(before, ref, atol=1.5 / 255)
    # change the sliders, then load the file back
    page.evaluate("(() => { const e = document.querySelector('[data-param=ambient]');"
                  " e.value = 0.9; e.dispatchEvent(new Event('input')); })()")  # fmt: skip
    _idle(page)
    assert np.abs(_img(page) - before).max() > 0.1
    version = page.evaluate("window.lab.graph.version")
    page.click("#load")
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
    page.wait_for_timeout(50)
    _idle(page)
    np.testing.assert_array_equal(_img(page), before)


def test_7_fit_one_parameter_moves_its_slider(page, folder, tmp_path):
    start = page.evaluate("window.lab.values.ambient[0]")
    want = 0.55
    shader = js.load_shader(str(folder / "mine.jss.json"))
    target = np.asarray(shader.render_scene(SIZE, params={"ambient": want}))
    lab_fit(page, target, "ambient", 8, tmp_path / "target.png")
    got = page.evaluate("window.lab.values.ambient[0]")
    assert abs(got - want) < abs(start - want) / 4, (start, got)
    slider = float(page.input_value("[data-param=ambient]"))
    assert slider == pytest.approx(got, abs=2e-3)  # the fitted value is in the slider
    assert page.inner_text("#fitstate") == "done"


def test_8_share_and_token(page, server):
    page.click("#share")
    page.wait_for_function("!document.getElementById('sharebox').hidden")
    assert page.input_value("#snippet").startswith("<iframe")
    assert page.get_attribute("#sharelink", "href").startswith("blob:")
    base = server.split("?")[0]
    # a request without the token (another page, another local user) is refused
    bare = page.context.browser.new_context()  # type: ignore[union-attr]
    try:
        r = bare.request.get(base + "api/graph")
        assert r.status == 403
        r = bare.request.post(base + "api/render", data={"params": {}})
        assert r.status == 403
    finally:
        bare.close()
    assert not page.messages  # type: ignore[attr-defined]


def test_9_two_tabs_stay_consistent(page, server):
    other = page.context.new_page()  # a second tab (same cookie)
    try:
        other.goto(server.split("?")[0])
        _idle(other)
        v0 = page.evaluate("window.lab.graph.version")
        other.fill("#addop", "sin")  # an edit in the other tab (waits for its input)
        other.press("#addop", "Enter")
        other.wait_for_function(f"window.lab.graph.version > {v0} && window.lab.idle()")
        v1 = other.evaluate("window.lab.graph.version")
        page.fill("#addop", "cos")  # this tab still holds v0: refused, then reloaded
        page.press("#addop", "Enter")
        page.wait_for_function(f"window.lab.graph.version === {v1} && window.lab.idle()")
        assert "reload" in page.inner_text("#status")
        ops = page.evaluate("window.lab.graph.doc.shaders[0]['x-pending'].map(n => n.op)")
        assert "sin" in ops and "cos" not in ops  # the other tab's edit, not lost
        # delete the waiting node (litegraph's remove, as the Delete key does)
        v2 = page.evaluate("window.lab.graph.version")
        page.evaluate("window.lab.lg.remove(window.lab.lg._nodes.find("
                      "n => n.properties.op === 'sin'))")  # fmt: skip
        page.wait_for_function(f"window.lab.graph.version > {v2} && window.lab.idle()")
        ops = page.evaluate("(window.lab.graph.doc.shaders[0]['x-pending'] || []).map(n => n.op)")
        assert "sin" not in ops
    finally:
        other.close()


def test_10_rename_a_parameter(page):
    before = _img(page)
    value = page.evaluate("window.lab.values.ambient")
    version = page.evaluate("window.lab.graph.version")
    # click the param node's name field (litegraph opens its prompt), type, Enter
    xy = page.evaluate("""(() => {
        const L = window.lab, C = L.canvas;
        const n = L.lg._nodes.find(
            n => n.properties.op === 'param' && n.properties.name === 'ambient');
        C.ds.scale = 1; C.ds.offset = [100 - n.pos[0], 100 - n.pos[1]];
        C.setDirty(true, true); C.draw(true, true);
        const w = n.widgets.find(w => w.name === 'name');
        const q = C.ds.convertOffsetToCanvas([n.pos[0] + 40, n.pos[1] + w.last_y + 10]);
        const r = C.canvas.getBoundingClientRect();
        return [r.left + q[0], r.top + q[1]];
    })()""")
    page.mouse.click(xy[0], xy[1])
    page.wait_for_selector(".graphdialog input.value")
    page.fill(".graphdialog input.value", "glow")
    page.press(".graphdialog input.value", "Enter")
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
    assert page.evaluate("window.lab.error") is None, page.inner_text("#status")
    params = page.evaluate("window.lab.graph.doc.shaders[0].parameters.map(p => p.name)")
    assert "glow" in params and "ambient" not in params  # the declaration followed
    names = page.evaluate("window.lab.lg._nodes.filter(n => n.properties.op === 'param')"
                          ".map(n => n.properties.name)")  # fmt: skip
    assert "glow" in names and "ambient" not in names
    assert page.locator("[data-param=glow]").count() == 1  # the slider followed
    assert page.locator("[data-param=ambient]").count() == 0
    assert page.evaluate("window.lab.values.glow") == value  # with its value
    np.testing.assert_array_equal(_img(page), before)  # the same picture
    # the slider drives the renamed parameter
    page.evaluate("(() => { const e = document.querySelector('[data-param=glow]');"
                  " e.value = 0.95; e.dispatchEvent(new Event('input')); })()")  # fmt: skip
    _idle(page)
    assert np.abs(_img(page) - before).max() > 0.1


def test_11_cancel_a_fit(page, tmp_path):
    # a new graph (renamed): fit compiles before its first step, so Cancel, pressed at
    # once, stops it at its first callback (deterministic, whatever the machine's speed)
    from PIL import Image

    before = page.evaluate("window.lab.values.glow[0]")
    path = tmp_path / "noise.png"
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 255, (SIZE[1], SIZE[0], 3), dtype=np.uint8)).save(path)
    page.set_input_files("#target", str(path))
    for e in page.query_selector_all("[data-fit]:checked"):
        e.uncheck()
    page.check("[data-fit=glow]")
    page.fill("#steps", "500")
    page.click("#fitgo")
    page.wait_for_function("window.lab.fit && window.lab.fit.state === 'running'")
    page.click("#fitcancel")
    page.wait_for_function("window.lab.fit.state !== 'running'", timeout=120_000)
    fit = page.evaluate("window.lab.fit")
    assert fit["state"] == "cancelled", fit
    assert fit["steps"] < 500
    assert page.inner_text("#fitstate") == "cancelled"
    assert "cancelled" in page.inner_text("#status")
    # the slider holds the last value the fit reported (or the start if none came)
    got = page.evaluate("window.lab.values.glow[0]")
    want = fit["params"]["glow"][0] if fit["params"].get("glow") else before
    assert got == pytest.approx(want, abs=1e-6)
    # the server keeps serving: a new value renders
    renders = page.evaluate("window.lab.renders")
    page.evaluate("(() => { const e = document.querySelector('[data-param=glow]');"
                  " e.value = 0.2; e.dispatchEvent(new Event('input')); })()")  # fmt: skip
    page.wait_for_function(f"window.lab.renders > {renders} && window.lab.idle()")
    assert page.evaluate("window.lab.values.glow[0]") == pytest.approx(0.2, abs=2e-3)  # a step
