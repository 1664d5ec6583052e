"""Render states of a draw: blending, depth test and write, culling, colour mask.

Names and presets follow Minko (reference/minko.md 1.7). Blending computes, per channel,
out = src · F_src + dst · F_dst, with the factors below; Minko's presets are

| preset   | F_src          | F_dst                  |
|----------|----------------|------------------------|
| opaque   | one            | zero                   |
| alpha    | source_alpha   | one_minus_source_alpha |
| additive | source_alpha   | one                    |
| light    | zero           | source_color           |
| modulate | destination_color | source_color        |

(`additive` is Minko 2012's SRC_ALPHA|ONE, the seed's era; Minko 2.3 used ONE|ONE, which
is `("one", "one")`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ._raster import CULLING_MODES, DEPTH_TESTS


FACTORS = (
    "zero", "one", "source_color", "one_minus_source_color", "source_alpha",
    "one_minus_source_alpha", "destination_color", "one_minus_destination_color",
    "destination_alpha", "one_minus_destination_alpha",
)  # fmt: skip
PRESETS = {
    "opaque": ("one", "zero"),
    "normal": ("one", "zero"),
    "alpha": ("source_alpha", "one_minus_source_alpha"),
    "additive": ("source_alpha", "one"),
    "light": ("zero", "source_color"),
    "modulate": ("destination_color", "source_color"),
}
_ALIASES = {"src": "source", "dst": "destination", "dest": "destination"}


def _factor_name(name: str) -> str:
    key = str(name).strip().lower().replace("-", "_")
    parts = [_ALIASES.get(p, p) for p in key.split("_")]
    key = "_".join(parts)
    if key not in FACTORS:
        raise ValueError(f"unknown blend factor {name!r}; valid factors: {', '.join(FACTORS)}")
    return key


def blend_factors(blending) -> tuple[str, str]:
    """Normalise `blending` (a preset name or a (source, destination) pair of factors)."""
    if isinstance(blending, str):
        key = blending.strip().lower()
        if key not in PRESETS:
            raise ValueError(
                f"unknown blending {blending!r}; presets: {', '.join(PRESETS)}, or a pair "
                f"(source, destination) of factors from: {', '.join(FACTORS)}"
            )
        return PRESETS[key]
    try:
        src, dst = blending
    except (TypeError, ValueError):
        raise ValueError(
            f"`blending` must be a preset name or a (source, destination) pair, got {blending!r}"
        ) from None
    return _factor_name(src), _factor_name(dst)


def _factor(name: str, src: jax.Array, dst: jax.Array) -> jax.Array:
    one = jnp.ones_like(src)
    table = {
        "zero": lambda: jnp.zeros_like(src),
        "one": lambda: one,
        "source_color": lambda: src,
        "one_minus_source_color": lambda: one - src,
        "source_alpha": lambda: jnp.broadcast_to(src[..., 3:4], src.shape),
        "one_minus_source_alpha": lambda: one - src[..., 3:4],
        "destination_color": lambda: dst,
        "one_minus_destination_color": lambda: one - dst,
        "destination_alpha": lambda: jnp.broadcast_to(dst[..., 3:4], dst.shape),
        "one_minus_destination_alpha": lambda: one - dst[..., 3:4],
    }
    return table[name]()


def blend(src: jax.Array, dst: jax.Array, factors: tuple[str, str]) -> jax.Array:
    """src · F_src + dst · F_dst for (..., 4) RGBA arrays."""
    return src * _factor(factors[0], src, dst) + dst * _factor(factors[1], src, dst)


# Source factors under which src · F_src is affine in dst channel by channel:
# (coefficient of dst, constant) as functions of src.
_SRC_AFFINE = {
    "destination_color": lambda s: (s, jnp.zeros_like(s)),
    "one_minus_destination_color": lambda s: (-s, s),
}


def is_affine(factors: tuple[str, str]) -> bool:
    """Whether blending is dst -> A · dst + B per channel, with A and B from src only.

    Then a pixel's blended fragments compose associatively, so a draw can be composited
    in one pass (`jaxshade._render`). Not affine: a destination factor that reads dst
    (dst · dst) and a source factor that reads dst's alpha (couples channels).
    """
    src, dst = factors
    return not dst.startswith(("destination", "one_minus_destination")) and (
        src in _SRC_AFFINE or not src.startswith(("destination", "one_minus_destination"))
    )


def blend_affine(src: jax.Array, factors: tuple[str, str]):
    """(A, B) (..., 4) such that `blend(src, dst, factors) == A * dst + B` for every dst.

    Only for `is_affine(factors)`.
    """
    s_name, d_name = factors
    a = _factor(d_name, src, src)  # the destination factor does not read dst here
    if s_name in _SRC_AFFINE:
        a_s, b = _SRC_AFFINE[s_name](src)
        return a + a_s, b
    return a, src * _factor(s_name, src, src)


ANTIALIAS_MODES = ("derivative", "blend", "off")


def antialias_mode(antialias: bool | str) -> str:
    """The silhouette-antialiasing mode of a draw, from `render`'s `antialias` argument.

    - True or "derivative" (the default): the forward value is the aliased image a GPU
      draws; the analytic edge antialiasing shapes only the derivatives (silhouette and
      occlusion gradients), and an undifferentiated render does none of its work.
    - "blend": the forward value is the antialiased image too (nvdiffrast's `antialias`).
    - False or "off": no silhouette derivatives (the image is still the aliased one).
    """
    if not isinstance(antialias, str):
        if antialias is None or isinstance(antialias, bool | int):
            return "derivative" if antialias else "off"
        raise ValueError(f"`antialias` must be a bool or a mode name, got {antialias!r}")
    mode = antialias.strip().lower()
    if mode not in ANTIALIAS_MODES:
        raise ValueError(
            f"`antialias` must be True / 'derivative' (exact image, silhouette gradients), "
            f"'blend' (antialiased image) or False / 'off', got {antialias!r}"
        )
    return mode


@dataclass(frozen=True)
class States:
    """The static render states of one draw (hashable; part of the jit cache key)."""

    blending: tuple[str, str] = ("one", "zero")
    depth_test: str = "less"
    depth_write: bool = True
    culling: str = "back"
    color_mask: tuple[bool, bool, bool, bool] = (True, True, True, True)
    antialias: str = "derivative"  # one of ANTIALIAS_MODES
    max_layers: int = 64
    max_fragments: int | None = None

    @property
    def opaque(self) -> bool:
        return self.blending == ("one", "zero")


def make_states(
    blending="opaque",
    depth_test: str = "less",
    depth_write: bool = True,
    culling: str = "back",
    color_mask=(True, True, True, True),
    antialias: bool | str = True,
    max_layers: int = 64,
    max_fragments: int | None = None,
) -> States:
    """Validate render-state arguments (errors list the valid names) into `States`."""
    factors = blend_factors(blending)
    test = str(depth_test).strip().lower()
    if test not in DEPTH_TESTS:
        raise ValueError(
            f"unknown depth test {depth_test!r}; valid tests: {', '.join(DEPTH_TESTS)}"
        )
    if culling not in CULLING_MODES:
        raise ValueError(f"`culling` must be one of {CULLING_MODES}, got {culling!r}")
    mask = tuple(bool(m) for m in color_mask)
    if len(mask) != 4:
        raise ValueError(f"`color_mask` must be 4 booleans (R, G, B, A), got {color_mask!r}")
    if int(max_layers) < 1:
        raise ValueError(f"`max_layers` must be >= 1, got {max_layers!r}")
    if max_fragments is not None and int(max_fragments) < 1:
        raise ValueError(
            f"`max_fragments` must be >= 1 (or None: 64 per pixel), got {max_fragments!r}"
        )
    return States(
        factors, test, bool(depth_write), culling, mask, antialias_mode(antialias), int(max_layers),
        None if max_fragments is None else int(max_fragments),
    )  # fmt: skip
