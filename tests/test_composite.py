"""One-pass compositing of blended draws (`jaxshade._render._composite_tiles`).

Blended draws without depth writes are composited in one pass over their covered
(triangle, 4x4 tile) pairs instead of one full-screen layer per overlap. Checked here
against an independent NumPy reference (tests/reference.py's coverage, blended triangle
by triangle in submission order with the factor equations written out), against the
layer-peeling path it replaces, with finite differences, and for its budget error.
"""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import fragments
from test_states import DST, FLAT, VCOLOR, factor, quads

import jaxshade as js
from jaxshade import _render


W, H = 21, 15  # tiles of 4 do not divide it: partial tiles on the right and bottom
SIZE = (W, H)


def soup(n: int, seed: int):
    """n random clip-space triangles (w = 1), each of one random RGBA colour."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-0.9, 0.9, (n, 1, 2))
    xy = centre + rng.uniform(-0.6, 0.6, (n, 3, 2))
    z = np.repeat(rng.uniform(-0.8, 0.8, (n, 1, 1)), 3, axis=1)
    pos = np.concatenate([xy, z], -1).reshape(-1, 3)
    col = np.repeat(rng.uniform(0.05, 0.95, (n, 1, 4)), 3, axis=1).reshape(-1, 4)
    tri = np.arange(3 * n).reshape(n, 3)
    return js.Mesh(pos, tri, colors=col), pos, tri, col[::3]


def reference(pos, tri, col, blending, mask, depth, test):
    """Blend every triangle's fragments in submission order (float64)."""
    src_f, dst_f = js._states.blend_factors(blending)  # type: ignore[attr-defined]
    img = np.broadcast_to(DST.astype(np.float64), (H, W, 4)).copy()
    clip = np.concatenate([pos, np.ones((len(pos), 1))], 1)
    tests = {"less": np.less, "greater": np.greater, "always": lambda a, b: a == a}
    for t, rows, cols, z, _ in fragments(clip, tri, SIZE, "none"):
        d = z * 0.5 + 0.5
        ok = (z >= -1) & (d < 1) & tests[test](d, depth[rows, cols])
        for r, c in zip(rows[ok], cols[ok], strict=True):
            s, dst = col[t], img[r, c]
            out = s * factor(src_f, s, dst) + dst * factor(dst_f, s, dst)
            img[r, c] = np.where(mask, out, dst)
    return img


CASES = [
    ("alpha", (True, True, True, True), "less"),
    ("additive", (True, True, True, True), "always"),
    ("modulate", (True, False, True, True), "greater"),
    (("one_minus_dst_color", "one_minus_src_alpha"), (True, True, True, False), "less"),
]


@pytest.fixture(scope="module")
def composited():
    """Each case drawn over an opaque quad that fills the depth buffer of half the image
    (z = 0.1): one render_passes call with one target per case."""
    mesh, pos, tri, col = soup(40, seed=3)
    occluder = quads((-1, 0.125, -1, 1, 0.1, (0.9, 0.1, 0.3, 0.8), True))
    passes = []
    for k, (blending, mask, test) in enumerate(CASES):
        name = f"case{k}"
        passes.append(js.Pass(FLAT, occluder, target=name, size=SIZE, clear=DST, priority=1,
                              params={"color": DST}, antialias=False))  # fmt: skip
        passes.append(js.Pass(VCOLOR, mesh, target=name, size=SIZE, blending=blending,
                              depth_write=False, depth_test=test, color_mask=mask, culling="none",
                              antialias=False, max_layers=1))  # fmt: skip
    _, targets = js.render_passes(passes, SIZE, return_targets=True)
    depth = np.ones((H, W))
    depth[:, : int(np.ceil((0.125 + 1) / 2 * W - 0.5))] = 0.1 * 0.5 + 0.5
    return targets, (pos, tri, col), depth


@pytest.mark.parametrize("k", range(len(CASES)))
def test_one_pass_compositing_matches_the_reference(composited, k):
    targets, (pos, tri, col), depth = composited
    blending, mask, test = CASES[k]
    color, dep = (np.asarray(x) for x in targets[f"case{k}"])
    np.testing.assert_allclose(dep, depth, atol=1e-6)  # no depth writes
    want = reference(pos, tri, col, blending, np.array(mask), depth, test)
    layers = np.zeros((H, W), int)
    for _, rows, cols, _, _ in fragments(np.c_[pos, np.ones(len(pos))], tri, SIZE, "none"):
        np.add.at(layers, (rows, cols), 1)
    assert layers.max() >= 5  # deep overlap: max_layers=1 would have raised when peeling
    np.testing.assert_allclose(color, want, rtol=0, atol=2e-5)


def test_one_pass_equals_layer_peeling():
    """Same draw through `_composite_tiles` and through `_peel_in_order` (the path that
    depth writes or non-affine blends still take)."""
    mesh, *_ = soup(30, seed=11)
    prog = _render._program(VCOLOR)
    attrs, tri = _render.mesh_inputs(prog, mesh)
    st = js._states.make_states("alpha", depth_write=False, culling="none",  # type: ignore[attr-defined]
                                antialias=False, max_layers=64)  # fmt: skip
    d = _render._Draw(prog, SIZE, st, {}, attrs, tri, js.Camera.look_at(), {}, 0.0, jnp.eye(4))
    color = jnp.broadcast_to(jnp.asarray(DST), (H, W, 4))
    depth = jnp.ones((H, W))
    # Compiled (op-by-op dispatch of the two loops costs more than their compilation).
    one = jax.jit(lambda c, z: _render._composite_tiles(d, c, z))(color, depth)
    peeled, _ = jax.jit(lambda c, z: _render._peel_in_order(d, c, z))(color, depth)
    np.testing.assert_allclose(np.asarray(one), np.asarray(peeled), atol=1e-6)


def test_gradient_through_one_pass_compositing_matches_finite_differences():
    mesh = quads(
        (-0.75, 0.25, -0.5, 0.5, 0.0, (1, 1, 1, 1), True),
        (-0.25, 0.75, -0.75, 0.25, 0.0, (1, 1, 1, 1), True),
        (-0.5, 0.5, -0.25, 0.75, 0.0, (1, 1, 1, 1), True),
    )
    weights = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (H, W, 4)), jnp.float32)

    def loss(color):
        p = js.Pass(FLAT, mesh, params={"color": color}, blending="alpha", depth_write=False,
                    antialias=False)  # fmt: skip
        img = js.render_passes([p], SIZE, background=DST)
        return jnp.sum(weights * img**2)

    x = jnp.array([0.3, 0.6, 0.2, 0.7])
    # Both modes in one program (one compile), each computed on its own; the differences
    # from one compiled loss.
    g, jf = jax.jit(lambda x: (jax.grad(loss)(x), jax.jacfwd(loss)(x)))(x)
    loss_j, eps = jax.jit(loss), 1e-2
    fd = np.array(
        [(loss_j(x.at[i].add(eps)) - loss_j(x.at[i].add(-eps))) / (2 * eps) for i in range(4)]
    )
    np.testing.assert_allclose(np.asarray(g), fd, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(np.asarray(jf), np.asarray(g), rtol=1e-5, atol=1e-6)


def test_fragment_budget_overflow_raises_instead_of_dropping(caplog, xla_cache):
    mesh, *_ = soup(40, seed=5)
    p = js.Pass(VCOLOR, mesh, blending="additive", depth_write=False, antialias=False,
                max_fragments=16)  # fmt: skip
    # The check is an output of the program, not a host callback, so that XLA's
    # executable is written to the persistent cache (`xla_cache`, tests/conftest.py).
    caplog.set_level(logging.DEBUG, logger="jax._src.compiler")
    caplog.set_level(logging.DEBUG, logger="jax._src.compilation_cache")
    with pytest.raises(RuntimeError, match=r"more than max_fragments=16 fragments"):
        js.render_passes([p], SIZE)
    logs = [r.getMessage() for r in caplog.records if "_passes_impl" in r.getMessage()]
    assert any(m.startswith("Writing jit__passes_impl to persistent") for m in logs), logs
    assert not any("host callbacks" in m for m in logs), logs
    # Under the user's own jit the same check raises from inside the program.
    with pytest.raises(Exception, match=r"more than max_fragments=16 fragments"):
        jax.block_until_ready(jax.jit(lambda c: js.render_passes([p], SIZE, background=c))(DST))
    within = js.Pass(VCOLOR, mesh, blending="additive", depth_write=False, antialias=False)
    assert np.isfinite(np.asarray(js.render_passes([within], SIZE))).all()  # the default fits
    with pytest.raises(ValueError, match=r"`max_fragments` must be >= 1"):
        js.render_passes([js.Pass(VCOLOR, mesh, max_fragments=0)], SIZE)
