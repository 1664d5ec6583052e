"""`report_image`: one PNG summing up a fit: target, start, result, difference, loss curve.

Drawn with Pillow only (no plotting library): five panels side by side, each titled,
the images scaled up by an integer factor (nearest neighbour, so pixels stay visible).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

import jaxshade as js

from ._problem import render_target


__all__ = ["report_image"]

_TITLE = 18  # pixels of the title strip above each panel
_GAP = 6
_BG = (32, 32, 36)
_FG = (230, 230, 230)
_CURVE = (255, 170, 60)


def _to_rgb8(img: np.ndarray, scale: int) -> Image.Image:
    rgb = np.clip(np.asarray(img, np.float64)[..., :3], 0.0, 1.0)
    pil = Image.fromarray(np.round(rgb * 255).astype(np.uint8), "RGB")
    return pil.resize((pil.width * scale, pil.height * scale), Image.Resampling.NEAREST)


def _loss_panel(history: list[float], width: int, height: int) -> Image.Image:
    """The loss per step on a log10 axis (zeros and non-finite values left out)."""
    pil = Image.new("RGB", (width, height), (0, 0, 0))
    draw = ImageDraw.Draw(pil)
    vals = [(i, math.log10(v)) for i, v in enumerate(history) if math.isfinite(v) and v > 0]
    margin = 6
    draw.rectangle([margin, margin, width - margin, height - margin], outline=(90, 90, 90))
    if not vals:
        draw.text((margin + 4, height // 2), "no positive loss", fill=_FG)
        return pil
    lo = min(v for _, v in vals)
    hi = max(v for _, v in vals)
    hi = hi if hi > lo else lo + 1.0
    n = max(len(history) - 1, 1)

    def xy(i: int, v: float) -> tuple[float, float]:
        x = margin + (width - 2 * margin) * i / n
        y = height - margin - (height - 2 * margin) * (v - lo) / (hi - lo)
        return x, y

    pts = [xy(i, v) for i, v in vals]
    if len(pts) > 1:
        draw.line(pts, fill=_CURVE, width=2)
    else:
        x, y = pts[0]
        draw.ellipse([x - 2, y - 2, x + 2, y + 2], fill=_CURVE)
    draw.text((margin + 3, margin + 2), f"1e{hi:.1f}", fill=_FG)
    draw.text((margin + 3, height - margin - 13), f"1e{lo:.1f}", fill=_FG)
    draw.text((width - margin - 52, height - margin - 13), f"{len(history) - 1} steps", fill=_FG)
    return pil


def report_image(
    res,
    shader,
    mesh,
    camera,
    target,
    path: str | os.PathLike,
    *,
    background=(0.0, 0.0, 0.0, 1.0),
    supersample: int = 1,
    min_panel: int = 128,
    **render_kwargs: Any,
) -> np.ndarray:
    """Write a PNG of five panels: target, start, result, |result - target|, loss curve.

    **Arguments:**

    - `res`: the `FitResult` (its `start`, `params` and `history` are used).
    - `shader`, `mesh`, `camera`: what the fit rendered (the first view of a multi-view
      fit).
    - `target`: (H, W, 3 or 4) float array in [0, 1], or an image path.
    - `path`: where the PNG goes (written atomically).
    - `background`, `supersample`, `render_kwargs`: as given to `fit`.
    - `min_panel`: panels are scaled up by an integer factor to at least this width.

    The difference panel is multiplied by the gain shown in its title (the largest
    difference maps to white, gain between 1 and 100).

    **Returns:** the image written, (H', W', 3) float32 in [0, 1].
    """
    if isinstance(target, str | os.PathLike):
        target = js.load_image(target)
    tgt = np.asarray(target, np.float32)
    h, w = tgt.shape[:2]
    kw = dict(render_kwargs, background=background)
    start = render_target(shader, mesh, camera, (w, h), res.start, supersample, **kw)
    # Fitted scene variables (`fit._scene`): the result is drawn with the fitted objects.
    fitted = {k.split(".", 1)[0] for k in res.params if "." in k}
    kw_res = dict(kw)
    if "texture" in fitted:
        kw_res["textures"] = res.textures
    if "transform" in fitted:
        kw_res["transform"] = res.transform
    result = render_target(shader, res.mesh if "mesh" in fitted else mesh,
                           res.camera if "camera" in fitted else camera, (w, h),
                           res.all_params(), supersample, **kw_res)  # fmt: skip
    diff = np.abs(result[..., :3] - tgt[..., :3])
    peak = float(diff.max())
    gain = float(np.clip(1.0 / peak, 1.0, 100.0)) if peak > 0 else 1.0
    scale = max(1, math.ceil(min_panel / w))
    panels = [
        ("target", _to_rgb8(tgt, scale)),
        ("start", _to_rgb8(start, scale)),
        (f"result (loss {res.loss:.2e})", _to_rgb8(result, scale)),
        (f"|result - target| x{gain:.3g}", _to_rgb8(diff * gain, scale)),
        ("loss per step (log)", _loss_panel(list(res.history), w * scale, h * scale)),
    ]
    pw, ph = w * scale, h * scale
    sheet = Image.new("RGB", (5 * pw + 6 * _GAP, ph + _TITLE + 2 * _GAP), _BG)
    draw = ImageDraw.Draw(sheet)
    for i, (title, pil) in enumerate(panels):
        x = _GAP + i * (pw + _GAP)
        draw.text((x, _GAP), title, fill=_FG)
        sheet.paste(pil, (x, _GAP + _TITLE))
    out = np.asarray(sheet, np.float32) / 255.0
    js.save_image(out, path)
    return out
