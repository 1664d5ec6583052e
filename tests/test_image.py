"""Tests of jaxshade._image: PNG round trips, atomic writes, errors, animated GIFs."""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from jaxshade._image import load_image, save_gif, save_image


def random_image(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, shape).astype(np.float32)


def test_round_trip_rgba(tmp_path):
    img = random_image(0, (5, 7, 4))
    path = tmp_path / "out.png"
    save_image(img, path)
    back = load_image(path)
    assert back.shape == (5, 7, 4) and back.dtype == np.float32
    np.testing.assert_allclose(back, img, atol=0.5 / 255 + 1e-6)


def test_round_trip_rgb_and_grey_get_opaque_alpha(tmp_path):
    rgb = random_image(1, (4, 3, 3))
    save_image(jnp.asarray(rgb), tmp_path / "rgb.png")  # a JAX array is accepted
    back = load_image(tmp_path / "rgb.png")
    np.testing.assert_allclose(back[..., :3], rgb, atol=1 / 255)
    np.testing.assert_array_equal(back[..., 3], 1.0)
    grey = random_image(2, (4, 3))
    save_image(grey, str(tmp_path / "grey.png"))  # a str path is accepted
    back = load_image(str(tmp_path / "grey.png"))
    for c in range(3):
        np.testing.assert_allclose(back[..., c], grey, atol=1 / 255)
    np.testing.assert_array_equal(back[..., 3], 1.0)


def test_values_are_clipped_and_rounded(tmp_path):
    img = np.array([[[-0.5, 0.0, 1.0, 2.0], [0.5, 1 / 255, 0.999, 0.25]]], np.float32)
    save_image(img, tmp_path / "c.png")
    raw = np.asarray(Image.open(tmp_path / "c.png"))
    np.testing.assert_array_equal(raw, [[[0, 0, 255, 255], [128, 1, 255, 64]]])


def test_row_zero_is_the_top(tmp_path):
    img = np.zeros((2, 1, 3), np.float32)
    img[0] = 1.0
    save_image(img, tmp_path / "top.png")
    pil = Image.open(tmp_path / "top.png").convert("RGB")
    assert pil.getpixel((0, 0)) == (255, 255, 255)
    assert pil.getpixel((0, 1)) == (0, 0, 0)


def test_load_palette_and_grey_alpha(tmp_path):
    pal = Image.new("P", (2, 2))
    pal.putpalette([255, 0, 0, 0, 0, 255] + [0] * 762)
    pal.putpixel((1, 0), 1)
    pal.save(tmp_path / "p.png")
    back = load_image(tmp_path / "p.png")
    np.testing.assert_array_equal(back[0, 0], [1, 0, 0, 1])
    np.testing.assert_array_equal(back[0, 1], [0, 0, 1, 1])
    Image.new("LA", (1, 1), (51, 102)).save(tmp_path / "la.png")
    np.testing.assert_allclose(load_image(tmp_path / "la.png")[0, 0], [0.2, 0.2, 0.2, 0.4])


def test_other_formats_by_suffix(tmp_path):
    img = random_image(3, (6, 6, 4))
    save_image(img, tmp_path / "a.bmp")  # no alpha channel: RGB is written
    assert Image.open(tmp_path / "a.bmp").format == "BMP"
    back = load_image(tmp_path / "a.bmp")
    np.testing.assert_allclose(back[..., :3], img[..., :3], atol=1 / 255)
    np.testing.assert_array_equal(back[..., 3], 1.0)
    save_image(img, tmp_path / "a.jpg")
    assert Image.open(tmp_path / "a.jpg").format == "JPEG"
    with pytest.raises(ValueError, match=r"cannot tell the image format.*'\.nope'"):
        save_image(img, tmp_path / "a.nope")
    assert sorted(os.listdir(tmp_path)) == ["a.bmp", "a.jpg"]


def test_atomic_write_leaves_no_temporary_files(tmp_path):
    path = tmp_path / "img.png"
    save_image(random_image(4, (3, 3, 4)), path)
    save_image(random_image(5, (3, 3, 4)), path)  # overwrite in place
    assert os.listdir(tmp_path) == ["img.png"]


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "img.png"
    old = random_image(6, (3, 3, 4))
    save_image(old, path)
    before = path.read_bytes()

    def broken_save(self, fp, *args, **kwargs):
        with open(fp, "wb") as f:
            f.write(b"half a PNG")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_image(random_image(7, (3, 3, 4)), path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["img.png"]


def test_parent_directory_is_created(tmp_path):
    path = tmp_path / "a" / "b" / "img.png"
    save_image(np.zeros((2, 2, 4), np.float32), path)
    assert path.is_file()


def test_nan_is_refused(tmp_path):
    img = random_image(8, (4, 4, 4))
    img[0, 0, 1] = np.nan
    img[0, 0, 2] = np.nan  # same pixel: still one pixel
    img[2, 3, 0] = np.nan
    img[3, 1, 3] = np.nan
    with pytest.raises(ValueError, match=r"img contains 3 NaN pixel\(s\) out of 16"):
        save_image(img, tmp_path / "nan.png")
    grey = np.zeros((2, 2), np.float32)
    grey[1, 1] = np.nan
    with pytest.raises(ValueError, match=r"img contains 1 NaN pixel\(s\) out of 4"):
        save_image(grey, tmp_path / "nan.png")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("shape", [(4,), (4, 4, 2), (4, 4, 5), (1, 4, 4, 4)])
def test_bad_image_shapes(tmp_path, shape):
    with pytest.raises(
        ValueError, match=r"img must have shape \(H, W\), \(H, W, 3\) or \(H, W, 4\)"
    ):
        save_image(np.zeros(shape, np.float32), tmp_path / "x.png")


def test_non_numeric_image(tmp_path):
    with pytest.raises(ValueError, match=r"img must be a float array, got dtype"):
        save_image(np.array([["a", "b"]]), tmp_path / "x.png")


def test_missing_file(tmp_path):
    path = tmp_path / "missing.png"
    with pytest.raises(FileNotFoundError, match=r"no image file at .*missing\.png"):
        load_image(path)


def frames_of(n: int, channels: int) -> np.ndarray:
    """n distinct frames: a bar moving to the right over a gradient."""
    frames = np.zeros((n, 8, 10, channels), np.float32)
    frames[..., 0] = np.linspace(0, 1, 10)
    for k in range(n):
        frames[k, :, k, 1] = 1.0
    if channels == 4:
        frames[..., 3] = 1.0
    return frames


@pytest.mark.parametrize("channels", [3, 4])
def test_gif_has_n_frames(tmp_path, channels):
    path = tmp_path / "anim.gif"
    save_gif(frames_of(5, channels), path, fps=10)
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert getattr(gif, "n_frames") == 5  # noqa: B009 (not in the stubs)
        assert gif.size == (10, 8)
        assert gif.info["duration"] == 100
        assert gif.info["loop"] == 0
    assert os.listdir(tmp_path) == ["anim.gif"]


def test_gif_frames_look_right(tmp_path):
    frames = frames_of(3, 3)
    path = tmp_path / "sub" / "anim.gif"  # parent created
    save_gif(jnp.asarray(frames), path, fps=25, loop=2)
    with Image.open(path) as gif:
        for k in range(3):
            gif.seek(k)
            rgb = np.asarray(gif.convert("RGB"), np.float32) / 255
            np.testing.assert_allclose(rgb, frames[k], atol=0.05)
        assert gif.info["loop"] == 2


def test_gif_errors(tmp_path):
    path = tmp_path / "bad.gif"
    with pytest.raises(
        ValueError, match=r"frames must have shape \(N, H, W, 3\) or \(N, H, W, 4\)"
    ):
        save_gif(np.zeros((4, 4, 3), np.float32), path)
    with pytest.raises(ValueError, match=r"frames must have shape .*got shape \(2, 4, 4, 2\)"):
        save_gif(np.zeros((2, 4, 4, 2), np.float32), path)
    with pytest.raises(ValueError, match=r"frames must have shape .*N >= 1"):
        save_gif(np.zeros((0, 4, 4, 3), np.float32), path)
    frames = frames_of(3, 3)
    frames[1, 2, 2] = np.nan
    with pytest.raises(ValueError, match=r"frames contains 1 NaN pixel\(s\) out of 240"):
        save_gif(frames, path)
    with pytest.raises(ValueError, match=r"fps must be > 0, got 0"):
        save_gif(frames_of(2, 3), path, fps=0)
    assert os.listdir(tmp_path) == []
