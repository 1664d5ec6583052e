"""The real browser the page tests drive: Debian's chromium through Playwright.

`require(*modules)` is what a browser test module calls at import: it returns the
`pytest.mark.skipif` to assign to `pytestmark` when chromium, playwright or one of the
extra `modules` (e.g. the lab's starlette) is missing, and raises instead when
JAXSHADE_REQUIRE_BROWSER=1 (CI sets it, so a missing browser fails CI).
"""

from __future__ import annotations

import importlib.util
import os
import shutil

import pytest


CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
_EXTRAS = {"starlette": "jaxshade[lab]", "uvicorn": "jaxshade[lab]"}


def reason(*modules: str) -> str | None:
    """Why the browser tests cannot run here, or None."""
    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed (pip install playwright)"
    if not os.path.exists(CHROMIUM):
        return "chromium is not installed (apt-get install -y chromium)"
    for m in modules:
        if importlib.util.find_spec(m) is None:
            return f"{m} is not installed (pip install '{_EXTRAS.get(m, m)}')"
    return None


# WebGL2 on SwiftShader, headless (the GPU-less machines of CI)
ARGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist"]  # fmt: skip


def launch(playwright):
    """Debian's chromium, headless, through a started `sync_playwright()` instance."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)


def require(*modules: str):
    """The module's `pytestmark`: skip without a browser (fail under CI's flag)."""
    why = reason(*modules)
    if why and os.environ.get("JAXSHADE_REQUIRE_BROWSER") == "1":
        raise RuntimeError(f"JAXSHADE_REQUIRE_BROWSER=1 but {why}")
    return pytest.mark.skipif(why is not None, reason=str(why))
