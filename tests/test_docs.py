"""The documentation site's generated pages and its check of the public surface.

The strict mkdocs build itself runs in .ci/run (it needs the demo's gallery); these tests
keep the pieces it is made of honest without a build.
"""

import importlib.util
import os
import re

import pytest

from jaxshade import sl
from jaxshade._cli import build_parser, main


ROOT = os.path.join(os.path.dirname(__file__), "..")


def _hooks():
    path = os.path.join(ROOT, "docs", "hooks.py")
    spec = importlib.util.spec_from_file_location("docs_hooks", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_public_name_has_a_docstring_and_an_api_entry():
    assert _hooks().check_public_api() == []


def test_the_check_catches_an_undocumented_name(monkeypatch):
    import jaxshade as js

    def undocumented_helper():
        pass

    monkeypatch.setattr(js, "undocumented_helper", undocumented_helper, raising=False)
    problems = _hooks().check_public_api()
    assert "jaxshade.undocumented_helper: no docstring" in problems
    assert any(p.startswith("jaxshade.undocumented_helper: on no page") for p in problems)


def test_language_page_lists_every_operation_and_builtin_with_minko_names():
    hooks = _hooks()
    page = hooks.language_page()
    rows = re.findall(r"^\| `(\w+)` \| (`\w+`|—) \|", page, re.M)
    assert sorted(op for op, _ in rows if op in sl.OPERATIONS) == sorted(sl.OPERATIONS)
    minko = dict(rows)
    # Minko's spelling (shared/reference/minko.md): camelCase, and and/or/not/float
    assert minko["dot_product3"] == "`dotProduct3`"
    assert minko["get_named_parameter"] == "`getNamedParameter`"
    assert minko["logical_not"] == "`not`" and minko["float1"] == "`float`"
    assert minko["exp2"] == "—"
    for name in sl.BUILTINS:
        assert re.search(rf"^\| `{name}` \| \S", page, re.M), name
    # each row carries the operation's own docstring (first paragraph)
    assert "1 where a < b, else 0" in page


def test_language_page_fails_on_an_ungrouped_operation(monkeypatch):
    monkeypatch.setattr(sl, "OPERATIONS", [*sl.OPERATIONS, "brand_new_op"])
    with pytest.raises(RuntimeError, match="brand_new_op"):
        _hooks().language_page()


def test_cli_page_has_every_subcommand():
    page = _hooks().cli_page()
    names = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    for name in names:
        assert f"## jaxshade {name}\n" in page
    assert "--glsl DIR" in page and "docs" in names


def test_effects_page_shows_each_effect_with_its_pictures_and_parameters(tmp_path):
    import json

    from jaxshade import effects

    rows = [{"name": n, "file": f"{n}.png"} for n in effects.names()]
    rows[0]["gif"] = f"{rows[0]['name']}.gif"
    (tmp_path / "index.json").write_text(json.dumps({"size": [8, 8], "effects": rows}))
    page = _hooks().effects_page(tmp_path)
    for n in effects.names():
        assert f"## {n}\n" in page and f"(gallery/{n}.png)" in page
    assert f"(gallery/{rows[0]['name']}.gif)" in page
    # cel shading's table: the integer levels with their declared bounds
    assert re.search(r"^\| `levels` \| 6 \| yes \| \[1, 32\] \|$", page, re.M)
    (tmp_path / "index.json").write_text(json.dumps({"size": [8, 8], "effects": rows[1:]}))
    with pytest.raises(RuntimeError, match="no picture"):
        _hooks().effects_page(tmp_path)


def test_docs_index_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = open(os.path.join(ROOT, "docs", "index.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 2
    env: dict = {}
    for b in blocks:
        exec(re.sub(r"size=\(\d+, \d+\)", "size=(16, 16)", b).replace("(32, 32)", "(16, 16)"), env)
    assert os.path.exists("rim.png") and set(env["shader"].parameters) == {"sharpness", "color"}


def test_docs_command_says_what_is_missing(monkeypatch, capsys):
    import jaxshade._cli as cli

    monkeypatch.setattr(cli, "_docs_config", lambda: None)
    assert main(["docs", "--build", "unused"]) == 2
    err = capsys.readouterr().err
    assert "jaxshade docs" in err and ("from a checkout" in err or "jaxshade[docs]" in err)


# The public signatures the API reference shows with array shapes (jaxtyping).
TYPED = {
    "jaxshade.render": ["textures", "background", "time", "transform", "return"],
    "jaxshade.rasterize": ["pos", "tri", "depth"],
    "jaxshade.barycentrics": ["pos", "tri", "tri_id", "return"],
    "jaxshade.antialias": ["color", "pos", "tri", "nbr", "behind", "return"],
    "jaxshade.texture": ["tex", "uv", "uv_da", "return"],
    "jaxshade.construct_mip": ["tex"],
    "jaxshade.Mesh.__init__": ["positions", "triangles", "normals", "uvs", "colors"],
    "jaxshade.Camera.look_at": ["eye", "target", "up", "fov_y"],
    "jaxshade.Rast": ["tri_id", "bary", "depth"],
    "jaxshade.Camera": ["eye", "target", "up", "fov_y"],
    "jaxshade.fit.fit": ["target", "background", "mask", "targets"],
}


@pytest.mark.parametrize("name", sorted(TYPED))
def test_public_signatures_carry_array_shapes(name):
    import typing

    import jaxtyping

    import jaxshade

    obj = jaxshade
    for part in name.split(".")[1:]:
        obj = getattr(obj, part)

    def shaped(t) -> bool:  # a jaxtyping array type, alone or inside Union/Optional/Mapping
        if isinstance(t, type) and issubclass(t, jaxtyping.AbstractArray):
            return True
        return any(shaped(a) for a in typing.get_args(t))

    hints = typing.get_type_hints(obj)
    for arg in TYPED[name]:
        assert shaped(hints[arg]), f"{name}({arg}): {hints[arg]!r} carries no jaxtyping shape"
