"""Image files: save rendered images (PNG or any Pillow format), load textures, write GIFs.

Every write is atomic: the file is written to a temporary file in the destination
directory and moved into place with `os.replace`, so a reader never sees a half-written
file and a failed write leaves nothing behind. Values are stored as they are (no gamma
curve is applied): [0, 1] maps linearly to 0..255.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image


__all__ = ["load_image", "save_gif", "save_image"]

_CHANNEL_MODES = {3: "RGB", 4: "RGBA"}
_NO_ALPHA_FORMATS = ("JPEG", "BMP", "PPM")


# ---------------------------------------------------------------------------------------
# Checks and conversions
# ---------------------------------------------------------------------------------------


def _as_float_array(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name} must be a float array, got dtype {arr.dtype}")
    return arr.astype(np.float64)


def _check_finite(name: str, arr: np.ndarray, path: Path) -> None:
    """Raise if any pixel has a NaN channel; arr is (H, W), (H, W, C) or (N, H, W, C)."""
    nan = np.isnan(arr)
    if arr.ndim >= 3:  # a pixel is NaN when any of its channels is
        nan = nan.any(axis=-1)
    count = int(nan.sum())
    if count:
        raise ValueError(
            f"{name} contains {count} NaN pixel(s) out of {nan.size}; "
            f"refusing to write {str(path)!r}"
        )


def _to_uint8(arr: np.ndarray) -> np.ndarray:
    """Floats in [0, 1] (clipped) -> uint8 0..255, rounded to nearest."""
    return np.round(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)


def _image_mode(img: np.ndarray) -> str:
    if img.ndim == 2:
        return "L"
    if img.ndim == 3 and img.shape[-1] in _CHANNEL_MODES:
        return _CHANNEL_MODES[img.shape[-1]]
    raise ValueError(
        "img must have shape (H, W), (H, W, 3) or (H, W, 4) (grey, RGB or RGBA), "
        f"got shape {img.shape}"
    )


def _format_for(path: Path) -> str:
    extensions = Image.registered_extensions()
    fmt = extensions.get(path.suffix.lower())
    if fmt is None:
        known = ", ".join(sorted({".png", ".jpg", ".gif", ".bmp", ".tif", ".webp"}))
        raise ValueError(
            f"cannot tell the image format of {str(path)!r} from its suffix "
            f"{path.suffix!r}; use a suffix Pillow knows, e.g. {known}"
        )
    return fmt


# ---------------------------------------------------------------------------------------
# Atomic writes
# ---------------------------------------------------------------------------------------


def _atomic_write(path: Path, write: Callable[[str], None]) -> None:
    """Call write(temp_path) for a temporary file beside `path`, then move it onto path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


# ---------------------------------------------------------------------------------------
# Public functions
# ---------------------------------------------------------------------------------------


def save_image(img: object, path: str | os.PathLike[str]) -> None:
    """Write an image file, atomically.

    Args:
        img: (H, W, 4) RGBA, (H, W, 3) RGB or (H, W) grey float values in [0, 1], a JAX
            or NumPy array (row 0 is the top of the image). Values are clipped to [0, 1]
            and stored as uint8 as they are (no gamma curve).
        path: destination; the format follows the suffix (".png", or any format Pillow
            writes). Missing parent directories are created. Formats without an alpha
            channel (JPEG, BMP, PPM) get the RGB channels of an RGBA image.

    Raises:
        ValueError: img has a NaN (the message counts the NaN pixels; nothing is
            written), the wrong shape (the expected shapes are listed) or the suffix
            names no known format.
    """
    path = Path(path)
    arr = _as_float_array("img", img)
    mode = _image_mode(arr)
    fmt = _format_for(path)
    _check_finite("img", arr, path)
    pil = Image.fromarray(_to_uint8(arr))
    if mode == "RGBA" and fmt in _NO_ALPHA_FORMATS:
        pil = pil.convert("RGB")
    _atomic_write(path, lambda tmp: pil.save(tmp, format=fmt))


def _pil_to_rgba(pil: Image.Image) -> np.ndarray:
    """Any Pillow image -> (H, W, 4) float32 RGBA in [0, 1]."""
    if pil.mode in ("I;16", "I;16L", "I;16B", "I"):  # 16-bit grey
        grey = np.asarray(pil, dtype=np.float64) / 65535.0
        grey = np.clip(grey, 0.0, 1.0).astype(np.float32)
        return np.stack([grey, grey, grey, np.ones_like(grey)], axis=-1)
    if pil.mode == "F":
        grey = np.clip(np.asarray(pil, dtype=np.float32), 0.0, 1.0)
        return np.stack([grey, grey, grey, np.ones_like(grey)], axis=-1)
    rgba = np.asarray(pil.convert("RGBA"), dtype=np.float32)
    return rgba / np.float32(255.0)


def load_image(path: str | os.PathLike[str]) -> np.ndarray:
    """Read an image file as RGBA floats.

    Args:
        path: any image Pillow reads (PNG, JPEG, GIF (first frame), ...).

    Returns:
        (H, W, 4) float32 RGBA in [0, 1], row 0 at the top. Grey, grey+alpha, RGB and
        palette images are converted to RGBA (alpha 1 where the file has none); 16-bit
        grey is scaled by 1/65535. Values are as stored (no gamma curve is removed).

    Raises:
        FileNotFoundError: no file at `path` (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no image file at {str(path)!r}")
    with Image.open(path) as pil:
        pil.load()
        return _pil_to_rgba(pil)


def _gif_frames(frames: object, path: Path) -> list[Image.Image]:
    arr = _as_float_array("frames", frames)
    if arr.ndim != 4 or arr.shape[-1] not in _CHANNEL_MODES or arr.shape[0] < 1:
        raise ValueError(
            "frames must have shape (N, H, W, 3) or (N, H, W, 4) with N >= 1 "
            f"(N RGB or RGBA images), got shape {arr.shape}"
        )
    _check_finite("frames", arr, path)
    return [Image.fromarray(frame) for frame in _to_uint8(arr)]


def save_gif(frames: object, path: str | os.PathLike[str], fps: float = 24, loop: int = 0) -> None:
    """Write an animated GIF, atomically.

    Args:
        frames: (N, H, W, 3) RGB or (N, H, W, 4) RGBA float values in [0, 1], JAX or
            NumPy; clipped and quantised to uint8, then to a 256-colour palette per frame
            by Pillow. GIF transparency is 1-bit: with RGBA, pixels whose alpha rounds
            to 0 become transparent and all others are opaque (colours not premultiplied).
        path: destination file (missing parent directories are created).
        fps: frames per second, > 0. GIF stores delays in 1/100 s, so the delay
            1000 / fps ms is rounded by the format.
        loop: number of repetitions; 0 loops forever.

    Pillow merges a frame identical to the one before it into that frame (adding up
    their delays), so the file may hold fewer than N frames while playing as long.

    Raises:
        ValueError: a NaN in frames (counted; nothing is written), the wrong shape, or
            fps <= 0.
    """
    path = Path(path)
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    images = _gif_frames(frames, path)
    options = {
        "format": "GIF",
        "save_all": True,
        "append_images": images[1:],
        "duration": 1000.0 / fps,
        "loop": int(loop),
        "disposal": 2 if images[0].mode == "RGBA" else 1,
    }
    _atomic_write(path, lambda tmp: images[0].save(tmp, **options))
