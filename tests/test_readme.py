"""The README's examples run (at small sizes), so they cannot rot."""

import os
import re

import numpy as np


README = os.path.join(os.path.dirname(__file__), "..", "README.md")


def _blocks() -> list[str]:
    text = open(README).read()
    return re.findall(r"```python\n(.*?)```", text, re.S)


def _small(code: str) -> str:
    return re.sub(r"size=\(\d+, \d+\)", "size=(24, 24)", code).replace("(64, 64)", "(16, 16)")


def test_readme_shader_and_passes_examples_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = _blocks()
    shader_block = next(b for b in blocks if "class Toon" in b)
    passes_block = next(b for b in blocks if "render_passes" in b)
    env: dict = {}
    exec(_small(shader_block), env)
    assert os.path.exists("toon.png")
    assert set(env["shader"].parameters) == {"light_direction", "ambient", "color"}
    exec(_small(passes_block), env)
    img = np.asarray(env["img"])
    assert img.shape == (24, 24, 4) and np.all(np.isfinite(img))
