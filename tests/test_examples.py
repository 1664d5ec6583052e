"""The scene-fitting examples (examples/*.py) run and fit: each at reduced steps, with a
bound on its final error that a fit that did not work would miss, and well below its
start's error."""

import importlib.util
import os


EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, os.path.join(EXAMPLES, f"{name}.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cube_vertices_and_colours_from_random_views():
    out = _example("cube_fit").main(steps=200, progress=False)
    assert out["position_rms_start"] > 0.1 and out["color_rms_start"] > 0.3
    assert out["position_rms"] < 0.04 and out["position_rms"] < 0.25 * out["position_rms_start"]
    assert out["color_rms"] < 0.15 and out["color_rms"] < 0.4 * out["color_rms_start"]


def test_teapot_pose_from_one_image():
    out = _example("pose_fit").main(steps=40, progress=False)
    assert out["angle_deg_start"] > 15.0 and out["translation_start"] > 0.15
    assert out["angle_deg"] < 4.0 and out["translation"] < 0.03


def test_texture_from_four_views():
    out = _example("texture_fit").main(steps=100, progress=False)
    assert out["solver"] == "adam"  # 192 scalars: "auto" picks Adam
    assert out["texel_rms_start"] > 0.25
    assert out["texel_rms"] < 0.03 and out["texel_rms"] < 0.1 * out["texel_rms_start"]
