"""Procedural textures of the sprite effects: the explosion spritesheet and a soft puff.

Minko's spritesheet example (minko.md section 2.1) loads an artist's `explosion.png`, a
512 x 512 sheet of 5 x 5 frames played over one second. jaxshade does not ship that
image; it generates its own with value-noise fbm, committed as the asset
``effects/assets/explosion.png`` and regenerable bit for bit::

    python -c "from jaxshade.effects import _assets; _assets.write_explosion()"

Everything here is NumPy (float64) with a seeded generator, so the output depends only
on the arguments. The PNG stores 8-bit straight (not premultiplied) RGBA.
"""

from __future__ import annotations

import functools
import os

import numpy as np


__all__ = [
    "EXPLOSION_PATH",
    "explosion_spritesheet",
    "fbm",
    "fire_ramp",
    "load_explosion",
    "soft_puff",
    "write_explosion",
]

EXPLOSION_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "assets", "explosion.png")
"""Where the committed explosion spritesheet lives (inside the installed package too)."""

EXPLOSION_SIZE = 512  # Minko's assets/explosion.png is 512 x 512 (minko.md 2.1)
EXPLOSION_GRID = 5  # 5 x 5 frames, Minko's SpritesheetShader literals
EXPLOSION_SEED = 2012


def _lattice(rng: np.random.Generator, period: int) -> np.ndarray:
    return rng.random((period, period, period))


def _smooth(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)  # Perlin's quintic fade


def value_noise(lattice: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Tileable 3-D value noise in [0, 1]: random values on the integer lattice (period
    `lattice.shape[0]`), blended with Perlin's quintic fade."""
    n = lattice.shape[0]
    xi, yi, zi = np.floor(x), np.floor(y), np.floor(z)
    fx, fy, fz = _smooth(x - xi), _smooth(y - yi), _smooth(z - zi)
    xi, yi, zi = (a.astype(np.int64) % n for a in (xi, yi, zi))
    x1, y1, z1 = (xi + 1) % n, (yi + 1) % n, (zi + 1) % n

    def lerp(a, b, t):
        return a + t * (b - a)

    c00 = lerp(lattice[xi, yi, zi], lattice[x1, yi, zi], fx)
    c10 = lerp(lattice[xi, y1, zi], lattice[x1, y1, zi], fx)
    c01 = lerp(lattice[xi, yi, z1], lattice[x1, yi, z1], fx)
    c11 = lerp(lattice[xi, y1, z1], lattice[x1, y1, z1], fx)
    return lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz)


def fbm(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, *, octaves: int = 5, seed: int = 0
) -> np.ndarray:
    """Fractional Brownian motion: `octaves` octaves of value noise (lacunarity 2, gain
    0.5), normalised to [0, 1]. Deterministic in `seed`."""
    lattice = _lattice(np.random.default_rng(seed), 32)
    total, amp, norm = np.zeros(np.shape(x)), 1.0, 0.0
    for k in range(octaves):
        f = 2.0**k
        # each octave is shifted so the lattices do not line up
        total = total + amp * value_noise(lattice, x * f + 17.3 * k, y * f + 5.1 * k, z * f)
        norm += amp
        amp *= 0.5
    return total / norm


# The fire colour ramp: temperature 0 (cold smoke) to 1 (white-hot core).
_RAMP_T = np.array([0.0, 0.2, 0.45, 0.7, 0.88, 1.0])
_RAMP_RGB = np.array(
    [
        [0.08, 0.07, 0.07],  # soot
        [0.45, 0.07, 0.02],  # dark red
        [0.85, 0.25, 0.03],  # orange-red
        [1.0, 0.58, 0.1],  # orange
        [1.0, 0.86, 0.45],  # yellow
        [1.0, 1.0, 0.92],  # white
    ]
)


def fire_ramp(temperature: np.ndarray) -> np.ndarray:
    """(..., 3) RGB of the fire ramp (soot, dark red, orange, yellow, white) at
    temperatures in [0, 1], piecewise linear."""
    t = np.clip(temperature, 0.0, 1.0)
    return np.stack([np.interp(t, _RAMP_T, _RAMP_RGB[:, c]) for c in range(3)], axis=-1)


def explosion_frame(p: np.ndarray, q: np.ndarray, t: np.ndarray, seed: int) -> np.ndarray:
    """RGBA of the explosion at sprite coordinates (p, q) in [-1, 1]^2 (y up), at life
    fraction t in [0, 1] (frame k of n is t = k / (n - 1)). Arrays broadcast."""
    r = np.hypot(p, q)
    radius = 0.32 + 0.6 * (1.0 - (1.0 - t) ** 3.0)  # fast growth that eases out
    # the noise lattice scales with the growing fireball (the turbulence is advected out)
    scale = 2.4 / (0.45 + 0.55 * radius)
    n = fbm(p * scale + 8.0, q * scale + 3.0, 2.5 * t, seed=seed)
    detail = fbm(p * 2 * scale, q * 2 * scale, 4.0 * t + 9.0, octaves=3, seed=seed + 1)
    d = r / radius
    density = np.clip(1.3 * (1.0 - d) + 1.3 * (n - 0.5) + 0.5 * (detail - 0.5) + 0.1, 0.0, 1.0)
    density = density * density * (3.0 - 2.0 * density)
    heat = np.clip(1.08 - t, 0.0, 1.0) ** 1.2
    core = np.clip(1.0 - d, 0.0, 1.0)
    temperature = np.clip(density * heat * (0.6 + 0.7 * core) * (0.7 + 0.6 * n), 0.0, 1.0)
    rgb = fire_ramp(temperature)
    # smoke: a grey veil that takes over as the fire cools
    smoke = 0.16 + 0.24 * n
    cool = np.clip((t - 0.3) / 0.7, 0.0, 1.0) * (1.0 - temperature)
    rgb = rgb * (1.0 - cool[..., None]) + smoke[..., None] * cool[..., None]
    alpha = density * (1.0 - 0.92 * t**4) * (1.0 - 0.35 * t)  # a faint puff remains
    # the sprite vanishes before the frame's border, so linear filtering never bleeds
    window = np.clip((0.98 - r) / 0.2, 0.0, 1.0)
    alpha = np.clip(alpha * window * window, 0.0, 1.0)
    return np.concatenate([rgb, alpha[..., None]], axis=-1)


def explosion_spritesheet(
    size: int = EXPLOSION_SIZE, grid: int = EXPLOSION_GRID, seed: int = EXPLOSION_SEED
) -> np.ndarray:
    """The explosion spritesheet: (size, size, 4) float32 straight RGBA in [0, 1].

    `grid` x `grid` frames (default 5 x 5, 512 px: 102.4 px a frame, as Minko's asset),
    frame k at column k mod grid, row k // grid (row 0 at the top), played in order: a
    fireball grows from a hot white-yellow core with a noisy (fbm) rim, cools through
    orange and red to soot, and fades. Each frame is radially windowed to alpha 0 before
    its border. Deterministic in its arguments.
    """
    if int(size) != size or size < grid or int(grid) != grid or grid < 1:
        raise ValueError(f"explosion_spritesheet: bad size {size!r} or grid {grid!r}")
    size, grid = int(size), int(grid)
    centres = np.arange(size) + 0.5
    cell = size / grid
    col = np.minimum(np.floor(centres / cell), grid - 1)
    local = (centres - col * cell) / cell  # [0, 1) within the frame
    x = np.broadcast_to(2.0 * local[None, :] - 1.0, (size, size))
    y = np.broadcast_to(1.0 - 2.0 * local[:, None], (size, size))  # y up
    row = col  # the sheet is square: the same cells along y
    frame = row[:, None] * grid + col[None, :]  # row-major frame id
    t = frame / max(grid * grid - 1, 1)
    return explosion_frame(x, y, t, seed).astype(np.float32)


def soft_puff(size: int = 64, seed: int = 3) -> np.ndarray:
    """A soft cloud puff for fog particles: (size, size, 4) float32, white, with alpha a
    smooth radial falloff modulated by fbm (0 at the border)."""
    centres = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(centres, centres)
    r = np.hypot(x, y)
    n = fbm(x * 2.0 + 4.0, y * 2.0 + 1.0, np.zeros_like(x), octaves=4, seed=seed)
    fall = np.clip(1.0 - r, 0.0, 1.0) ** 1.6
    alpha = np.clip(fall * (0.55 + 0.9 * (n - 0.5)) * 1.4, 0.0, 1.0)
    shade = 0.82 + 0.18 * n
    rgb = np.broadcast_to(shade[..., None], (size, size, 3))
    return np.concatenate([rgb, alpha[..., None]], axis=-1).astype(np.float32)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """[0, 1] floats to uint8 the way `jaxshade.save_image` stores them."""
    return np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)


def write_explosion(path: str = EXPLOSION_PATH) -> str:
    """Generate the explosion spritesheet and write it to `path` (PNG); returns `path`."""
    import jaxshade as js

    js.save_image(explosion_spritesheet(), path)
    return path


@functools.lru_cache(maxsize=1)
def load_explosion() -> np.ndarray:
    """The committed explosion spritesheet (512, 512, 4) float32 RGBA, read-only and
    cached; generated in memory when the asset file is missing."""
    if os.path.exists(EXPLOSION_PATH):
        import jaxshade as js

        img = np.asarray(js.load_image(EXPLOSION_PATH), np.float32)
    else:
        img = to_uint8(explosion_spritesheet()).astype(np.float32) / 255.0
    img.setflags(write=False)
    return img


if __name__ == "__main__":  # pragma: no cover
    print(f"wrote {write_explosion()}")
