"""Issue 16's "Done when", in a real browser: `jaxshade lab waves` as a person uses it.

Debian's chromium (Playwright) against the real server (`python -m jaxshade lab waves`
in a subprocess, `browser.lab_server`), at 48x48. The steps share one page and run in
order: open the lab on waves and see any node's value (click a node: its preview, from
one compiled function for every node); change the waves by dragging the first
amplitude slider; wire a new node into the colour; fit the amplitude to a picture
rendered by jaxshade with a hidden amplitude (uploaded as the page's file input does);
share the result as an embed page and open that page: its WebGL2 canvas draws the
lab's picture. References are independent of the page: `jaxshade.load_shader` of the
file the page saves, rendered in this process; the WebGL page is compared with the
JAX image.

Without chromium or playwright the tests skip, unless JAXSHADE_REQUIRE_BROWSER=1.
"""

from __future__ import annotations

import numpy as np
import pytest
from browser import data_url_image, lab_fit, lab_idle, lab_page, lab_server, require

import jaxshade as js


SIZE = (48, 48)
HIDDEN = 0.02  # the amplitude of the first wave in the target picture (default 0.03)

pytestmark = require("starlette", "uvicorn")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("waves-lab")


@pytest.fixture(scope="module")
def page(folder):
    with lab_server("waves", folder, SIZE) as url, lab_page(url) as pg:
        yield pg
        assert not pg.messages  # type: ignore[attr-defined]  # no script error all along


_idle = lab_idle


_decode = data_url_image


def _img(page, sel="#render") -> np.ndarray:
    return _decode(page.eval_on_selector(sel, "e => e.src"))


def _click_node(page, jsid: int) -> None:
    """Bring node `jsid` into view and click its title, as a person selects a node."""
    xy = page.evaluate(f"""(() => {{
        const L = window.lab, C = L.canvas, n = L.byJs({jsid});
        C.ds.scale = 1; C.ds.offset = [120 - n.pos[0], 120 - n.pos[1]];
        C.setDirty(true, true); C.draw(true, true);
        const q = C.ds.convertOffsetToCanvas([n.pos[0] + 12, n.pos[1] - 10]);
        const r = C.canvas.getBoundingClientRect();
        return [r.left + q[0], r.top + q[1]];
    }})()""")
    page.mouse.click(xy[0], xy[1])


def test_1_open_waves_and_see_any_nodes_value(page):
    assert page.inner_text("#name") == "waves"
    g = page.evaluate("window.lab.graph")
    nodes = g["doc"]["shaders"][0]["nodes"]
    assert page.evaluate("window.lab.lg._nodes.length") == len(nodes) + 1  # and the output
    # every node that has a picture (1 to 4 components, not a constant) can be previewed
    info = {int(k): v for k, v in g["info"].items()}
    want = sorted(k for k, v in info.items() if v["stage"] != "const" and 1 <= v["size"] <= 4)
    assert g["drawable"] == want and len(want) > 200
    # click nodes of each stage: each shows its value, all from ONE compiled function
    vert = next(k for k in want if info[k]["stage"] == "vertex" and info[k]["size"] == 1)
    unif = next(k for k in want if info[k]["stage"] == "uniform" and info[k]["size"] == 1)
    color = g["doc"]["shaders"][0]["outputs"]["color"]
    for k, size in ((vert, 1), (unif, 1), (color, 4)):
        n = page.evaluate("window.lab.browsed || 0")
        _click_node(page, k)
        page.wait_for_function(f"(window.lab.browsed || 0) > {n} && window.lab.idle()",
                               timeout=90_000)  # fmt: skip
        p = page.evaluate(
            f"(() => {{ const p = window.lab.byJs({k}).preview;"
            " return {range: p.range, size: p.size, nonfinite: p.nonfinite}; })()"
        )
        assert p["size"] == size and p["nonfinite"] == 0 and p["range"] is not None
        assert f"node {k} " in page.inner_text("#bigtext")
    assert page.evaluate("window.lab.previewTraces") == 1  # three nodes, one compile
    # the vertex value is interpolated to pixels: it varies over the image
    vr = page.evaluate(f"window.lab.byJs({vert}).preview.range")
    assert vr[1] > vr[0]
    # the output colour's preview is the rendered picture on the water (the sky behind
    # it, the background, is the preview's checker)
    big, rnd = _img(page, "#bigimg"), _img(page)
    bg = np.asarray(g["doc"]["scene"]["background"])[:3]
    water = np.abs(rnd - bg).max(-1) > 1 / 255
    assert 0.1 < water.mean() < 0.8
    np.testing.assert_allclose(big[water], rnd[water], atol=1.5 / 255)


def test_2_drag_the_amplitude_slider(page):
    before = _img(page)
    renders = page.evaluate("window.lab.renders")
    sel = "[data-param=amplitude][data-comp='0']"
    assert page.locator("[data-param=amplitude]").count() == 4  # one slider per wave
    box = page.locator(sel).bounding_box()
    assert box is not None
    lo, hi = float(page.get_attribute(sel, "min")), float(page.get_attribute(sel, "max"))
    y = box["y"] + box["height"] / 2

    def x(v):  # chromium's range track: the thumb's centre runs from 8 px to width - 8
        return box["x"] + 8 + (box["width"] - 16) * (v - lo) / (hi - lo)

    page.mouse.move(x(0.03), y)  # the thumb, at the default 0.03
    page.mouse.down()
    page.mouse.move(x(0.09), y, steps=4)
    page.mouse.up()
    page.wait_for_function(f"window.lab.renders > {renders} && window.lab.idle()")
    value = page.evaluate("window.lab.values.amplitude[0]")
    assert 0.06 < value < 0.12, value  # higher waves
    after = _img(page)
    assert np.mean(np.abs(after - before).max(-1) > 0.05) > 0.1  # the waves changed
    assert page.evaluate("window.lab.lastRender.traces") == 1  # a value never recompiles


def test_3_wire_a_new_node_into_the_colour(page):
    before = _img(page)
    version = page.evaluate("window.lab.graph.version")
    for op in ("multiply", "const"):
        page.fill("#addop", op)
        page.press("#addop", "Enter")
        page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()")
        version = page.evaluate("window.lab.graph.version")
    # colour -> multiply.a, const (0.2, 0.2, 1, 1) -> multiply.b, multiply -> output colour
    page.evaluate("""(() => {
        const L = window.lab, out = L.output();
        const m = L.lg._nodes.find(n => n.properties.op === 'multiply' && !n.inputs[0].link);
        const color = L.lg.getNodeById(L.lg.links[out.inputs[1].link].origin_id);
        const consts = L.lg._nodes.filter(n => n.properties.op === 'const');
        const c = consts.reduce((a, b) => (b.properties.jsid > a.properties.jsid ? b : a));
        c.widgets[0].value = '0.2, 0.2, 1, 1'; c.setField('value', '0.2, 0.2, 1, 1');
        color.connect(0, m, 0);
        c.connect(0, m, 1);
        m.connect(0, out, 1);
    })()""")
    page.wait_for_function(f"window.lab.graph.version > {version} && window.lab.idle()",
                           timeout=90_000)  # fmt: skip
    assert page.evaluate("window.lab.error") is None, page.inner_text("#status")
    doc = page.evaluate("window.lab.graph.doc.shaders[0]")
    col = doc["nodes"][doc["outputs"]["color"]]
    assert col["op"] == "multiply"
    after = _img(page)
    bg = np.asarray(page.evaluate("window.lab.graph.doc.scene.background"))[:3]
    sky = np.abs(before - bg).max(-1) < 1 / 255
    assert 0.2 < sky.mean() < 0.9  # the water and the sky behind it
    # on the water red and green are scaled by 0.2, blue is kept: the new node is in the
    # colour; the sky (the background) is unchanged
    s = ~sky
    np.testing.assert_allclose(after[s][:, 0], before[s][:, 0] * 0.2, atol=1.5 / 255)
    np.testing.assert_allclose(after[s][:, 1], before[s][:, 1] * 0.2, atol=1.5 / 255)
    np.testing.assert_allclose(after[s][:, 2], before[s][:, 2], atol=1.5 / 255)
    np.testing.assert_array_equal(after[sky], before[sky])


def test_4_fit_the_amplitude_to_a_picture(page, folder, tmp_path):
    # the lab's graph as the page saves it: an ordinary shader file
    page.fill("#path", "waves.jss.json")
    page.click("#save")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
    shader = js.load_shader(str(folder / "waves.jss.json"))
    np.testing.assert_allclose(np.clip(np.asarray(shader.render_scene(SIZE))[..., :3], 0, 1),
                               _img(page), atol=1.5 / 255)  # fmt: skip
    start = page.evaluate("window.lab.values.amplitude")
    hidden = [HIDDEN, *start[1:]]
    target = np.asarray(shader.render_scene(SIZE, params={"amplitude": hidden}))
    lab_fit(page, target, "amplitude", 12, tmp_path / "target.png")
    got = page.evaluate("window.lab.values.amplitude[0]")
    assert abs(got - HIDDEN) < 0.004, (start[0], got)  # from ~0.09 to the hidden 0.02
    slider = float(page.input_value("[data-param=amplitude][data-comp='0']"))
    assert slider == pytest.approx(got, abs=2e-3)  # the fitted value is in the slider
    _idle(page)
    err = np.abs(_img(page) - target[..., :3]).max(-1)  # the lab shows the target picture
    assert np.median(err) < 2 / 255 and np.mean(err > 0.05) < 0.02


def test_5_share_as_an_embed_page(page, tmp_path):
    page.click("#share")
    page.wait_for_function("!document.getElementById('sharebox').hidden")
    snippet = page.input_value("#snippet")
    assert snippet.startswith("<iframe") and 'src="page.html"' in snippet
    html = page.evaluate("fetch(document.getElementById('sharelink').href).then(r => r.text())")
    path = tmp_path / "page.html"
    path.write_text(html, encoding="utf-8")
    lab_img = _img(page)
    shared = page.context.new_page()
    try:
        t = page.evaluate("window.lab.graph.doc.scene.time || 0")
        shared.goto(path.as_uri() + f"#t={t}")  # frozen at the lab's time: the waves move
        shared.wait_for_function("window.jaxshade && window.jaxshade.ready", timeout=60_000)
        url = shared.evaluate("document.getElementById('c').toDataURL('image/png')")
    finally:
        shared.close()
    gl = _decode(url)
    assert gl.shape[:2] == (SIZE[1], SIZE[0])
    assert gl.std() > 0.02 and gl.max() > 0.1  # WebGL drew the surface, not a blank canvas
    # and it is the lab's picture (the fitted values, the wired node): GPU vs JAX
    err = np.abs(gl - lab_img).max(-1)
    assert np.mean(err > 0.05) < 0.06 and np.median(err) < 0.02
