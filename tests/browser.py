"""The real browser the page tests drive: Debian's chromium through Playwright.

`require(*modules)` is what a browser test module calls at import: it returns the
`pytest.mark.skipif` to assign to `pytestmark` when chromium, playwright or one of the
extra `modules` (e.g. the lab's starlette) is missing, and raises instead when
JAXSHADE_REQUIRE_BROWSER=1 (CI sets it, so a missing browser fails CI).
`launch(playwright)` starts chromium; `lab_server(source, folder, size)` runs the real
`python -m jaxshade lab` on a free port and yields its URL (with the token);
`lab_page(url)` opens it and waits for the first render (`lab_idle`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def lab_server(source: str, folder, size: tuple[int, int]):
    """`python -m jaxshade lab SOURCE` in a subprocess on a free port: yields the URL it
    prints (with the session token); on exit, Ctrl-C (SIGINT) and a check that it
    stopped cleanly (status 0, "stopped" printed)."""
    cmd = [sys.executable, "-m", "jaxshade", "lab", source, "--no-browser",
           "--folder", str(folder), "--port", str(_free_port()),
           "--size", f"{size[0]}x{size[1]}"]  # fmt: skip
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # The server compiles with XLA's older elemental fusion emitters: about 40% less
    # compile time (its fit, its previews), and what the tests compare of its pictures
    # (8-bit PNGs, to 1.5/255 or looser) is far above where they round differently
    # (up to ~1e-4 between two programs; the tests' own process keeps XLA's defaults).
    flags = env.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        env["XLA_FLAGS"] = (flags + " --xla_cpu_use_fusion_emitters=false").strip()
    env["JAXSHADE_TIERED"] = "0"  # compiled once, that way (no optimised second compile)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)  # fmt: skip
    assert proc.stdout is not None
    url, lines, t0 = None, [], time.time()
    try:
        while url is None and time.time() - t0 < 60:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?token=\S+)", line)
            url = m.group(1) if m else None
        assert url is not None, "".join(lines)
        yield url
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C: a clean shutdown
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, "".join(lines) + out
    assert "stopped" in out


def lab_idle(page, timeout: int = 90_000) -> None:
    """Wait until the lab page has rendered and has no request in flight."""
    page.wait_for_function("window.lab && window.lab.idle() && window.lab.renders > 0",
                           timeout=timeout)  # fmt: skip


@contextlib.contextmanager
def lab_page(url: str):
    """A chromium page on the lab at `url`, idle after its first render; its script
    errors are collected in `page.messages`."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        try:
            pg = b.new_context(viewport={"width": 1400, "height": 820}).new_page()
            pg.messages = []  # type: ignore[attr-defined]
            pg.on("pageerror", lambda e: pg.messages.append(str(e)))  # type: ignore[attr-defined]
            pg.goto(url)
            lab_idle(pg)
            yield pg
        finally:
            b.close()


def data_url_image(url: str, mode: str = "RGB"):
    """(H, W, 3) float32 in [0, 1] of a PNG `data:` URL (an <img> src, a canvas's
    `toDataURL`, the lab's JSON); (H, W, 4) with `mode` "RGBA"."""
    import base64
    import io

    import numpy as np
    from PIL import Image

    raw = base64.b64decode(url.split(",", 1)[1])
    return np.asarray(Image.open(io.BytesIO(raw)).convert(mode), np.float32) / 255.0


def lab_fit(page, target, name: str, steps: int, path) -> dict:
    """Fit the lab's parameter `name` to `target` ((H, W, 4) float array, written to the
    PNG `path` and chosen in the page's file input, as choosing or dropping a file does)
    in `steps` steps, through the page; returns the finished `window.lab.fit` after
    checking that it ended "done" with a loss and a pyramid level streamed per step, the
    last level the lab's size."""
    import numpy as np
    from PIL import Image

    Image.fromarray((np.clip(target, 0, 1) * 255 + 0.5).astype(np.uint8)).save(path)
    page.set_input_files("#target", str(path))
    page.check(f"[data-fit={name}]")
    page.fill("#steps", str(steps))
    page.click("#fitgo")
    page.wait_for_function("window.lab.fit && window.lab.fit.state !== 'running'",
                           timeout=120_000)  # fmt: skip
    fit = page.evaluate("window.lab.fit")
    assert fit["state"] == "done", fit
    # one fit call: its callback streamed a loss and a pyramid level for every step
    assert len(fit["losses"]) >= fit["steps"] > 0
    w, h = target.shape[1], target.shape[0]
    assert len(fit["levels"]) == len(fit["losses"]) and fit["levels"][-1] == [w, h]
    assert page.inner_text("#fitloss").endswith(f" at {w}x{h}")
    return fit
