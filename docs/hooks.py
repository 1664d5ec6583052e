"""mkdocs hooks: the pages made from the code, and the check that every public name is documented.

Generated at build time, so they cannot drift from the library:

- `language.md`: every operation of `jaxshade.sl`, grouped, with its Minko name and the
  first line of its docstring, and every built-in input (`jaxshade._ops.BUILTIN_DOCS`).
- `effects.md`: every effect with its picture and GIF from `jaxshade demo` and the table of
  its parameters (default, integer, bounds).
- `cli.md`: the help of `jaxshade` and of each subcommand, from the argparse parser.
- `benchmarks.md`: BENCHMARKS.md as it is in the repository.

The gallery's pictures come from a `jaxshade demo` folder: `JAXSHADE_DOCS_GALLERY=DIR`
(CI passes the wheel smoke test's demo), else `.cache/docs-gallery/`, made on first use
with `jaxshade demo --size 160x160`.

`check_public_api()` fails the build (and `tests/test_docs.py`) when a public name of
`jaxshade`, `jaxshade.meshes`, `jaxshade.effects` or `jaxshade.fit` has no docstring or
is on no API page, or when an operation or built-in of `jaxshade.sl` has no docstring.
"""

from __future__ import annotations

import html
import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# The language reference, in Minko's own grouping (shared/reference/minko.md). An operation
# of `sl.OPERATIONS` missing here fails the build.
GROUPS: dict[str, list[str]] = {
    "Arithmetic": [
        "add", "subtract", "multiply", "divide", "negate", "reciprocal", "fractional",
        "floor", "ceil", "modulo", "absolute", "sign", "saturate", "min", "max", "clamp",
        "power", "exp", "exp2", "log", "log2", "sqrt", "rsqrt",
    ],
    "Trigonometry": ["sin", "cos", "tan", "asin", "acos", "atan", "atan2"],
    "Vectors and matrices": [
        "dot_product2", "dot_product3", "dot_product4", "cross_product", "normalize",
        "length", "reflect", "multiply4x4", "multiply3x3",
    ],
    "Comparisons and logic (results are 0.0 or 1.0)": [
        "less_than", "greater_equal", "greater_than", "less_equal", "equal", "not_equal",
        "logical_and", "logical_or", "logical_not",
    ],
    "Blending and smoothing": ["mix", "ternary", "smoothstep", "linstep"],
    "Building and packing values": ["float1", "float2", "float3", "float4", "pack", "unpack"],
    "Stages, textures and discard": ["interpolate", "sample_texture", "kill"],
    "Parameters and vertex attributes": [
        "get_named_parameter", "param", "get_vertex_attribute",
    ],
}  # fmt: skip
# Minko's spelling where it is not the camelCase of jaxshade's; None: no Minko counterpart.
MINKO_NAMES: dict[str, str | None] = {
    "logical_and": "and",
    "logical_or": "or",
    "logical_not": "not",
    "float1": "float",
    "exp2": None,
    "log": None,
    "log2": None,
    "param": None,
}
API_MODULES = ("jaxshade", "jaxshade.meshes", "jaxshade.effects", "jaxshade.fit", "jaxshade.lab")
# Names a module serves lazily (not in its __all__, so its page names where they live).
LAZY = {"jaxshade.lab": {n: f"jaxshade.lab._server.{n}" for n in ("Lab", "create_app", "serve")}}
# Names re-exported on purpose without an API entry of their own.
NOT_API = {"jaxshade": {"sl", "meshes", "effects", "fit"}}


def minko_name(op: str) -> str | None:
    """Minko's name of the jaxshade operation `op` (None: jaxshade only)."""
    if op in MINKO_NAMES:
        return MINKO_NAMES[op]
    head, *rest = op.split("_")
    return head + "".join(w[:1].upper() + w[1:] for w in rest)


def _first_line(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def language_page() -> str:
    """The markdown of the shader-language reference."""
    from jaxshade import _ops, sl

    missing = sorted(set(sl.OPERATIONS) - {op for ops in GROUPS.values() for op in ops})
    if missing:
        raise RuntimeError(f"docs/hooks.py GROUPS: operations without a group: {missing}")
    out = [
        "# The shader language",
        "",
        "Every operation is a function of `jaxshade.sl` and a method of `jaxshade.Shader`",
        "(the seed calls them as inherited methods: `self.multiply4x4(...)`). Python",
        "operators (`+ - * / **`, unary `-`, comparisons) and swizzles (`v.xyz`, `c.rgb`,",
        "`v.x = ...`) build the same nodes. The Minko column gives the name a Minko shader",
        "uses, so a seed shader ports line by line; a dash marks a jaxshade addition.",
        "Step-like operations keep their exact value and take the derivative of a smooth",
        "surrogate ([Differentiability](differentiability.md)).",
        "",
    ]
    for group, ops in GROUPS.items():
        out += [f"## {group}", "", "| jaxshade | Minko | signature | what it does |"]
        out += ["|---|---|---|---|"]
        for op in ops:
            fn = getattr(sl, op)
            sig = str(inspect.signature(fn)).replace("'", "").replace(" -> Value", "")
            sig = re.sub(r" -> None$", "", sig)
            minko = minko_name(op)
            out.append(
                f"| `{op}` | {'`' + minko + '`' if minko else '—'} | `{_cell(sig)}` "
                f"| {_cell(_first_line(fn))} |"
            )
        out.append("")
    out += [
        "## Built-in inputs",
        "",
        "Module attributes of `jaxshade.sl` and properties of `Shader` (each access gives",
        "a fresh value). Vertex attributes are read in the vertex stage and reach the",
        "fragment stage through `interpolate`.",
        "",
        "| name | what it is |",
        "|---|---|",
    ]
    undocumented = sorted(set(sl.BUILTINS) - set(_ops.BUILTIN_DOCS))
    if undocumented:
        raise RuntimeError(f"jaxshade._ops.BUILTIN_DOCS lacks built-ins: {undocumented}")
    out += [f"| `{n}` | {_cell(_ops.BUILTIN_DOCS[n])} |" for n in sl.BUILTINS]
    return "\n".join(out) + "\n"


def gallery_dir() -> Path:
    """The `jaxshade demo` folder the gallery shows (made on first use when absent)."""
    given = os.environ.get("JAXSHADE_DOCS_GALLERY")
    folder = Path(given) if given else ROOT / ".cache" / "docs-gallery"
    if not (folder / "index.json").is_file():
        if given:
            raise RuntimeError(f"JAXSHADE_DOCS_GALLERY={given}: no index.json (a demo folder)")
        print(f"docs: rendering the effects gallery into {folder} (jaxshade demo, once)")
        subprocess.run(
            [sys.executable, "-m", "jaxshade", "demo", "--out", str(folder), "--size", "160x160"],
            check=True,
            cwd=ROOT,
        )
    return folder


def _fmt(value) -> str:
    import numpy as np

    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return f"{float(a):g}"
    return "(" + ", ".join(f"{float(x):g}" for x in a.ravel()) + ")"


def _param_rows(shader) -> list[str]:
    infos = {}
    try:
        infos = {p.name: p for p in shader.program.params}
    except Exception:  # multi-pass effects: parameters come from several programs
        pass
    rows = []
    for name, default in shader.parameters.items():
        info = infos.get(name.replace(" ", "_")) or infos.get(name)
        integer = "yes" if info is not None and info.integer else ""
        bounds = ""
        if info is not None and info.bounds is not None:
            lo, hi = info.bounds
            bounds = f"[{'−∞' if lo is None else f'{lo:g}'}, {'∞' if hi is None else f'{hi:g}'}]"
        rows.append(f"| `{name}` | {_fmt(default)} | {integer} | {bounds} |")
    return rows


def effects_page(gallery: Path) -> str:
    """The markdown of the effects gallery (pictures from `gallery`'s index.json)."""
    from jaxshade import effects

    index = {r["name"]: r for r in json.loads((gallery / "index.json").read_text())["effects"]}
    out = [
        "# Effects gallery",
        "",
        "Every effect of the Minko posts, as `jaxshade demo` renders it on its built-in mesh",
        "(the pictures on this page are that command's output). Get one with",
        '`effects.get("NAME")`; render it with `jaxshade render NAME -o out.png`.',
        "",
    ]
    for name in effects.names():
        shader = effects.get(name)
        row = index.get(name)
        if row is None:
            raise RuntimeError(f"the gallery {gallery} has no picture of effect {name!r}")
        out += [f"## {name}", "", html.escape(shader.description), ""]
        media = f'![{name}](gallery/{row["file"]}){{ width="240" }}'
        if "gif" in row:
            media += f' ![{name}, animated](gallery/{row["gif"]}){{ width="240" }}'
        out += [media, ""]
        cls = type(shader)
        out += [f"Class: `jaxshade.effects.{cls.__name__}`." if cls.__name__ else "", ""]
        rows = _param_rows(shader)
        if rows:
            out += ["| parameter | default | integer | bounds |", "|---|---|---|---|", *rows]
        else:
            out += ["No named parameters."]
        out.append("")
    return "\n".join(out)


def cli_page() -> str:
    """The markdown of the command-line reference (argparse's own help texts)."""
    import argparse

    from jaxshade._cli import build_parser

    parser = build_parser()
    out = ["# Command line", "", "```text", parser.format_help().rstrip(), "```", ""]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += [f"## jaxshade {name}", "", "```text", sub.format_help().rstrip(), "```"]
                out.append("")
    return "\n".join(out)


def _api_pages() -> str:
    return "\n".join(p.read_text() for p in sorted((ROOT / "docs" / "api").glob("*.md")))


def check_public_api() -> list[str]:
    """Every problem with the documentation of the public surface (empty: none)."""
    import importlib

    from jaxshade import _ops, sl

    pages = _api_pages()
    # effects/ and fit/ are read from their source folders (the wheel maps them into
    # jaxshade/), so their pages say `::: effects` and `::: fit`.
    documented = set(re.findall(r"^::: ([\w.]+)", pages, re.M))
    documented |= {f"jaxshade.{m}" for m in ("effects", "fit") if m in documented}
    problems = []
    for modname in API_MODULES:
        mod = importlib.import_module(modname)
        names = getattr(mod, "__all__", None) or [n for n in dir(mod) if not n.startswith("_")]
        lazy = LAZY.get(modname, {})
        names = [*names, *lazy]
        for name in names:
            if name in NOT_API.get(modname, set()):
                continue
            obj = getattr(mod, name)
            if inspect.ismodule(obj):
                continue
            full = f"{modname}.{name}"
            if not (inspect.getdoc(obj) or "").strip():
                problems.append(f"{full}: no docstring")
            if not {full, modname, lazy.get(name)} & documented:
                problems.append(f"{full}: on no page of docs/api/ (add '::: {full}')")
    for op in sl.OPERATIONS:
        if not (getattr(sl, op).__doc__ or "").strip():
            problems.append(f"jaxshade.sl.{op}: no docstring")
    problems += [
        f"jaxshade.sl.{n}: no line in jaxshade._ops.BUILTIN_DOCS"
        for n in sl.BUILTINS
        if n not in _ops.BUILTIN_DOCS
    ]
    return problems


# ------------------------------------------------------------------------- mkdocs hooks


def on_files(files, config):
    """Add the generated pages and the gallery's pictures to the site."""
    from mkdocs.exceptions import PluginError
    from mkdocs.structure.files import File

    problems = check_public_api()
    if problems:
        raise PluginError("undocumented public names:\n  " + "\n  ".join(problems))
    gallery = gallery_dir()
    pages = {
        "language.md": language_page(),
        "effects.md": effects_page(gallery),
        "cli.md": cli_page(),
        "benchmarks.md": (ROOT / "BENCHMARKS.md").read_text(),
    }
    for uri, text in pages.items():
        files.append(File.generated(config, uri, content=text))
    for pic in sorted(gallery.iterdir()):
        if pic.suffix in (".png", ".gif"):
            files.append(File.generated(config, f"gallery/{pic.name}", abs_src_path=str(pic)))
    return files
