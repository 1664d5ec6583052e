"""The `jaxshade` command line."""

import json
import os

import numpy as np
import pytest

import jaxshade as js
from jaxshade import effects
from jaxshade._cli import main


def test_effects_lists_every_effect_and_parameter(capsys):
    assert main(["effects"]) == 0
    out = capsys.readouterr().out
    for name in effects.names():
        assert f"{name}:" in out
    assert "thickness (float) = 0.04" in out and "levels (int) = 6" in out


def test_render_writes_png_with_params(tmp_path, capsys):
    out = tmp_path / "cel.png"
    args = ["render", "cel-shading", "-o", str(out), "--size", "24x20", "--mesh", "icosphere",
            "--param", "thickness=0.08", "--param", "light direction=1,-0.5,0"]  # fmt: skip
    assert main(args) == 0
    img = js.load_image(out)
    assert img.shape == (20, 24, 4)
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["render", "celshading", "-o", "x.png"], "unknown effect 'celshading'; valid effects: "),
        (["render", "cel-shading", "-o", "x.png", "--param", "thicknes=1"],
         "unknown parameter 'thicknes'; valid parameters: ambient, diffuse_color"),
        (["render", "cel-shading", "-o", "x.png", "--mesh", "tepot"],
         "unknown mesh 'tepot'; valid meshes: "),
        (["render", "cel-shading", "-o", "x.png", "--size", "0x10"], "--size must be between"),
        (["render", "cel-shading", "-o", "x.png", "--param", "ambient=1,2"],
         "--param ambient needs 1 number"),
        (["animate", "wavs", "-o", "x.gif"], "unknown effect 'wavs'"),
    ],
)  # fmt: skip
def test_unknown_names_exit_2_and_list_valid_ones(args, message, capsys, tmp_path):
    os.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err
    assert not (tmp_path / "x.png").exists()


def test_demo_renders_every_effect_with_gallery(tmp_path):
    out = tmp_path / "demo"
    # Animations are checked by test_animate_writes_gif (each costs another compile).
    # 24 x 24, the size of tests/test_effects_seed2.py, which reuses these compiled draws
    # when it runs in the same process (same shader structure, size, states and shapes;
    # time is an input): always without xdist, when the worker is shared with it.
    assert main(["demo", "--out", str(out), "--size", "24x24", "--frames", "0"]) == 0
    for name in effects.names():
        img = js.load_image(out / f"{name}.png")
        assert img.shape == (24, 24, 4) and np.all(np.isfinite(img))
    page = (out / "index.html").read_text()
    assert all(f"{name}.png" in page for name in effects.names())
    index = json.loads((out / "index.json").read_text())  # read by the docs site's gallery
    assert [r["name"] for r in index["effects"]] == effects.names()
    assert all((out / r["file"]).is_file() for r in index["effects"])


def test_animate_writes_gif(tmp_path):
    from PIL import Image

    out = tmp_path / "w.gif"
    assert main(["animate", "waves", "-o", str(out), "--frames", "3", "--fps", "6",
                 "--size", "16x16"]) == 0  # fmt: skip
    with Image.open(out) as im:
        assert im.n_frames >= 2


def test_demo_animates_waves_flag_and_particles():
    # `jaxshade demo` writes a GIF (through js.animate, tested above) for animated effects.
    for name in ("waves", "flag", "particles", "explosion", "fog"):
        assert getattr(effects.get(name), "animated", False), name


def test_save_then_render_a_shader_file(tmp_path, capsys):
    # 24 x 24 as `demo` above, whose compiled vertex-color draw these renders reuse.
    f = tmp_path / "vc.jss.json"
    assert main(["save", "vertex-color", "-o", str(f), "--size", "24x24"]) == 0
    assert "with its 24x24 scene" in capsys.readouterr().out
    from_file, from_effect = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["render", str(f), "-o", str(from_file)]) == 0  # the file's scene and size
    assert main(["render", "vertex-color", "-o", str(from_effect), "--size", "24x24"]) == 0
    np.testing.assert_array_equal(js.load_image(from_file), js.load_image(from_effect))
    assert js.load_shader(f).program == effects.get("vertex-color").program


def test_save_options_and_shader_file_errors(tmp_path, capsys):
    import json

    f = tmp_path / "cel.jss.json"
    assert main(["save", "cel-shading", "-o", str(f), "--mesh", "icosphere", "--size", "8x8",
                 "--param", "levels=3"]) == 0  # fmt: skip
    scene = json.loads(f.read_text())["scene"]
    assert scene["meshes"] == [{"builtin": "icosphere", "args": {}}]  # by name, not arrays
    assert scene["params"] == {"levels": 3.0} and scene["size"] == [8, 8]
    g = tmp_path / "bare.jss.json"
    assert main(["save", "waves", "-o", str(g), "--no-scene"]) == 0
    assert "scene" not in json.loads(g.read_text())
    capsys.readouterr()
    bad = tmp_path / "bad.jss.json"
    bad.write_text(f.read_text().replace('"op": "normalize"', '"op": "normalise"', 1))
    for args, message in [
        (["render", str(tmp_path / "none.jss.json"), "-o", "x.png"], "does not exist"),
        (["render", str(bad), "-o", "x.png"], "bad.jss.json: shaders[0].nodes["),
        (["render", str(f), "-o", "x.png", "--param", "levls=2"], "unknown parameter 'levls'"),
        (["save", "cel-shadin", "-o", str(g)], "unknown effect 'cel-shadin'"),
    ]:
        os.chdir(tmp_path)
        assert main(args) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "x.png").exists()


def test_export_and_share_take_a_shader_file(tmp_path, capsys):
    # No render: GLSL from the file's compiled graph, the same as from the effect.
    f = tmp_path / "cel.jss.json"
    assert main(["save", "cel-shading", "-o", str(f), "--no-scene"]) == 0
    a, b = tmp_path / "from_file", tmp_path / "from_effect"
    assert main(["export", str(f), "--glsl", str(a)]) == 0
    assert main(["export", "cel-shading", "--glsl", str(b)]) == 0
    for name in ("vertex.glsl", "fragment.glsl"):  # the header comment names the class
        got, want = ((d / name).read_text().splitlines() for d in (a, b))
        assert [x for x in got if "LoadedShader" not in x] == [
            x for x in want if "CelShading" not in x
        ]
        assert len(got) == len(want) > 20
    page = tmp_path / "cel.html"
    assert main(["share", str(f), "-o", str(page), "--size", "32x32"]) == 0
    assert "<iframe" in capsys.readouterr().out
    assert (a / "fragment.glsl").read_text().splitlines()[-2] in page.read_text()
    assert main(["share", str(tmp_path / "missing.jss.json"), "-o", str(page)]) == 2
