"""The dependency direction: the core never imports `effects` or `fit`."""

import os
import subprocess
import sys


def test_core_imports_neither_effects_nor_fit():
    code = (
        "import sys, jaxshade, jaxshade.sl, jaxshade.meshes; "
        "bad = [m for m in sys.modules if m.startswith(('jaxshade.effects', 'jaxshade.fit'))]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stdout + out.stderr


def _local_imports(module: str) -> set[str]:
    """The jaxshade modules `module` imports (relative imports, read from the source)."""
    import ast

    import jaxshade

    path = os.path.join(os.path.dirname(jaxshade.__file__), module + ".py")
    tree = ast.parse(open(path).read())
    return {
        n.module
        for n in ast.walk(tree)
        if isinstance(n, ast.ImportFrom) and n.level == 1 and n.module
    }


def _closure(modules: list[str]) -> set[str]:
    """Every jaxshade module `modules` import, directly or not."""
    seen, todo = set(), list(modules)
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(_local_imports(m))
    return seen


def test_rasterizer_primitives_know_nothing_of_the_dsl():
    seen = _closure(["_raster", "_texture", "_antialias"])
    assert not seen & {"_dsl", "_ops", "_compile", "_shader", "_render"}, seen


def test_dsl_knows_nothing_of_pixels():
    seen = _closure(["_dsl", "_ops", "_shader"])
    assert not seen & {"_raster", "_render", "_antialias", "_texture"}, seen
