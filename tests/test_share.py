"""`jaxshade share`: the self-contained WebGL2 page, in a real browser.

Debian's `chromium` driven by Playwright, headless, WebGL2 on SwiftShader. The page is
opened through file:// with its time frozen (``#t=...``), the canvas read back with
`toDataURL` and compared with `jaxshade.render(..., antialias=False)`; a drag must orbit
the camera (the image changes) and the console must show no error. Thresholds are looser
than llvmpipe's in test_glsl.py: the canvas and the page's textures are 8-bit and
SwiftShader's rasterization and filtering differ in details; at most 6% of the pixels
may differ by more than 4e-2 (silhouette and fill-rule pixels), and the median by 1e-2.

Without chromium or playwright the tests skip, unless JAXSHADE_REQUIRE_BROWSER=1 (CI sets
it: a missing browser fails CI).
"""

from __future__ import annotations

import numpy as np
import pytest
from browser import data_url_image, launch, require

import jaxshade as js
from jaxshade import effects
from jaxshade._cli import main


SIZE = (32, 32)
TOL = 4e-2  # per channel (8-bit canvas and textures, SwiftShader)
FRACTION = 0.06
MULTI_PASS = {"portal", "render-to-texture", "shadow-mapping"}


pytestmark = require()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


def _canvas(page) -> np.ndarray:
    return data_url_image(page.evaluate("document.getElementById('c').toDataURL('image/png')"),
                          "RGBA")  # fmt: skip


def _open(browser, path, t):
    page = browser.new_page()
    messages = []
    page.on("console", lambda m: messages.append((m.type, m.text)))
    page.on("pageerror", lambda e: messages.append(("pageerror", str(e))))
    page.goto(f"file://{path}#t={t}")
    page.wait_for_function("window.jaxshade && (window.jaxshade.ready || window.jaxshade.error)")
    assert page.evaluate("window.jaxshade.error") is None, messages
    return page, messages


# the spritesheet's billboard faces the camera at the orbit's centre: orbiting keeps it
@pytest.mark.parametrize("name, time, orbits", [("waves", 0.7, True), ("spritesheet", 0.5, False)])
def test_shared_page_draws_the_render(browser, tmp_path, capsys, name, time, orbits):
    path = tmp_path / f"{name}.html"
    size = f"{SIZE[0]}x{SIZE[1]}"
    assert main(["share", name, "-o", str(path), "--size", size, "--time", str(time)]) == 0
    out = capsys.readouterr().out
    assert f'<iframe src="{name}.html" width="32" height="32"' in out
    text = path.read_text()
    assert "http://" not in text and "https://" not in text  # nothing fetched at view time

    page, messages = _open(browser, path, time)
    got = _canvas(page)[..., :3]
    shader = effects.get(name)
    kw = dict(shader.render_kwargs(), time=time)
    if hasattr(shader, "render_scene"):
        ours = np.asarray(shader.render_scene(SIZE, time=time))
    else:
        mesh = shader.prepare_mesh(shader.default_mesh())
        cam = shader.default_camera(aspect=SIZE[0] / SIZE[1])
        ours = np.asarray(js.render(shader, mesh, cam, SIZE, antialias=False, **kw))
    ours = np.clip(ours[..., :3], 0.0, 1.0)  # the canvas is 8-bit
    err = np.abs(ours - got).max(-1)
    print(f"{name}: max {err.max():.3f}, mean {err.mean():.4f}, > {TOL}: {np.mean(err > TOL):.2%}")
    assert np.mean(err > TOL) <= FRACTION
    assert np.median(err) < 1e-2

    # orbit by dragging: the image changes, and no error shows in the console
    box = page.locator("#c").bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 12, cy + 4, steps=3)
    page.mouse.up()
    moved = _canvas(page)[..., :3]
    assert (np.abs(moved - got).max() > 0.05) == orbits
    assert not [m for m in messages if m[0] in ("error", "pageerror")], messages
    page.close()


@pytest.mark.parametrize("name", [n for n in effects.names() if n not in MULTI_PASS])
def test_every_single_pass_effect_in_chromium_matches_llvmpipe(browser, tmp_path, name):
    # The same exported program on two real pipelines: Chromium's WebGL2 (SwiftShader) and
    # llvmpipe, which tests/test_glsl.py holds to jaxshade's render (no JAX compile here).
    from test_glsl import REASON as GL_REASON, TIMES, draw_gl

    if GL_REASON is not None:
        pytest.skip(GL_REASON)
    time = TIMES.get(name, 0.0)
    path = tmp_path / f"{name}.html"
    assert main(["share", name, "-o", str(path), "--size", "24x24", "--time", str(time)]) == 0
    page, messages = _open(browser, path, time)
    got = _canvas(page)[..., :3]
    page.close()
    shader = effects.get(name)
    mesh = shader.prepare_mesh(shader.default_mesh())
    cam = shader.default_camera(aspect=1.0)
    if hasattr(shader, "passes"):  # particles: sorted back to front, as the page does
        (draw,) = shader.passes(mesh, cam, None, time)
        mesh = draw.mesh
    kw = shader.render_kwargs()
    glsl = js.to_glsl(shader, dialect="webgl2")
    bg = kw.get("background", (0, 0, 0, 1))
    gl = draw_gl(glsl, mesh, cam, (24, 24), textures=kw.get("textures"), time=time, background=bg)
    err = np.abs(np.clip(gl[..., :3], 0, 1) - got).max(-1)
    print(f"{name}: max {err.max():.3f}, median {np.median(err):.4f}, > {TOL}: "
          f"{np.mean(err > TOL):.2%}")  # fmt: skip
    assert np.mean(err > TOL) <= FRACTION
    assert np.median(err) < 1e-2
    assert not [m for m in messages if m[0] in ("error", "pageerror")], messages


def test_animated_page_advances_time(browser, tmp_path):
    path = tmp_path / "waves.html"
    assert main(["share", "waves", "-o", str(path), "--size", "24x24"]) == 0
    page = browser.new_page()
    page.goto(f"file://{path}")  # not frozen: animates
    page.wait_for_function("window.jaxshade && window.jaxshade.frames > 3", timeout=30000)
    assert page.evaluate("window.jaxshade.error") is None
    page.close()


def test_share_multipass_exits_2(tmp_path, capsys):
    assert main(["share", "portal", "-o", str(tmp_path / "p.html")]) == 2
    assert "multi-pass" in capsys.readouterr().err


def test_controls_slider_changes_the_parameter(browser, tmp_path, capsys):
    path = tmp_path / "cel.html"
    assert main(["share", "cel-shading", "-o", str(path), "--size", "24x24", "--controls"]) == 0
    n = sum(1 for v in effects.get("cel-shading").parameters.values() if not isinstance(v, tuple))
    assert f'height="{24 + 26 * n}"' in capsys.readouterr().out  # the frame holds the sliders
    page, messages = _open(browser, path, 0.0)
    before = _canvas(page)
    sliders = page.locator("input.js-slider")
    assert sliders.count() == n
    ambient = page.locator('input.js-slider[data-param="ambient"]')
    ambient.fill("0.9")  # sets the value and fires `input`
    after = _canvas(page)
    assert np.abs(after - before).max() > 0.1
    assert page.evaluate("window.jaxshade.error") is None
    assert not [m for m in messages if m[0] in ("error", "pageerror")], messages
    page.close()
