"""The derivative machinery's parts, each against a plain reference.

- `persp_bary`'s closed-form JVP against JAX's own differentiation of the same formula
  (forward and reverse mode, with respect to the pixel and to the clip positions).
- The silhouette candidates' packed compaction (`_compaction` / `_select`) against
  `np.nonzero`.
- `antialias` with a capacity far below its candidate count (many chunks: the path a
  long outline takes) against one chunk holding every candidate: the same blended image
  and the same gradients (nothing dropped, nothing counted twice), for the blended
  forward and for the exact one (reverse mode, `jacfwd`, and reverse mode under `vmap`:
  the later chunks' derivative has its own transpose and batching, `jaxshade._linear`).
- The virtual pixels outside the border show what is behind the border pixel beside them.
- `_linear.linear_map` (a linear map with its own transpose) against plain JAX on the
  same map, in reverse and forward mode, under `vmap`, and to second order.
- `any_member`: a `lax.cond` stays a `cond` under `jax.vmap`.

Small sizes; the end-to-end gradient checks are in test_gradients.py.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shaders import Lambert

import jaxshade as js
from jaxshade import _antialias, _linear, _render
from jaxshade._members import any_member


def _triangles(n, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3, 4)).astype(np.float32)
    v[..., 3] = rng.uniform(0.5, 2.0, size=(n, 3))
    p = (rng.normal(size=(n, 2)) * 0.3).astype(np.float32)
    dv = rng.normal(size=(n, 3, 4)).astype(np.float32)
    dp = rng.normal(size=(n, 2)).astype(np.float32)
    return jnp.asarray(p), jnp.asarray(v), jnp.asarray(dp), jnp.asarray(dv)


def test_barycentric_jvp_matches_autodiff():
    p, v, dp, dv = _triangles(64)
    ours = jax.vmap(lambda *a: jax.jvp(_render.persp_bary, a[:2], a[2:]))(p, v, dp, dv)
    ref = jax.vmap(lambda *a: jax.jvp(_render._persp_bary, a[:2], a[2:]))(p, v, dp, dv)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
        scale = np.abs(np.asarray(b)).max(axis=-1, keepdims=True) + 1.0
        np.testing.assert_allclose(np.asarray(a) / scale, np.asarray(b) / scale, atol=2e-5)

    def loss(f):
        return lambda p, v: jnp.sum(jnp.sin(f(p, v)[0]) + jnp.cos(3.0 * f(p, v)[1]))

    g = jax.vmap(jax.grad(loss(_render.persp_bary), argnums=(0, 1)))(p, v)
    g_ref = jax.vmap(jax.grad(loss(_render._persp_bary), argnums=(0, 1)))(p, v)
    for a, b in zip(g, g_ref, strict=True):
        scale = np.abs(np.asarray(b)).reshape(64, -1).max(axis=1) + 1.0
        diff = np.abs(np.asarray(a) - np.asarray(b)).reshape(64, -1).max(axis=1)
        assert np.all(diff / scale < 2e-5), (diff / scale).max()


@pytest.mark.parametrize("density", [0.0, 0.03, 0.5, 1.0])
def test_packed_compaction_selects_like_nonzero(density):
    rng = np.random.default_rng(int(density * 100))
    mask = rng.random(1000) < density  # 1000: not a multiple of the 32-flag word
    table = jax.jit(_antialias._compaction)(jnp.asarray(mask))
    want = np.nonzero(mask)[0]
    assert int(table[2][-1]) == want.size
    for start in (0, 7, 100, 990):
        sel, valid = jax.jit(_antialias._select, static_argnums=2)(table, start, 64)
        got = np.asarray(sel)[np.asarray(valid)]
        np.testing.assert_array_equal(got, want[start : start + 64])
        assert np.all(np.asarray(sel)[~np.asarray(valid)] == 0)


def test_many_chunks_equal_one_chunk_in_value_and_gradient():
    mesh = js.meshes.icosphere(2)
    size = (20, 20)
    shader = Lambert()
    # The outline touches the right border: pairs with the virtual pixels outside.
    cam = js.Camera.look_at(eye=(-0.14, 0.0, 3.0), target=(-0.14, 0.0, 0.0))
    prog_args = _render.render_args(shader, mesh, cam, size, None, None, (0, 0, 0, 1), 0.0,
                                    None, None, True)  # fmt: skip
    prog, sz, states, rest = prog_args[0], prog_args[1], prog_args[2], prog_args[3:]

    @jax.jit  # one program (eagerly, each of the draw's operations compiles on its own)
    def draw():
        d = _render._Draw(prog, sz, states, rest[0], rest[1], rest[2], rest[3], rest[4],
                          rest[6], rest[7], rest[8])  # fmt: skip
        tri_id, dep, _ = d.raster()
        return d.clip, tri_id, dep, d.shade(tri_id)[0]

    clip, tri_id, dep, color = draw()
    rast = js.Rast(tri_id, jnp.zeros(tri_id.shape + (3,)), dep)
    tri, nbr = jnp.asarray(rest[2]), jnp.asarray(rest[8])
    rng = np.random.default_rng(3)
    # What is behind the draw (the border's virtual pixels show it): a colour per pixel,
    # differentiated too (a multi-pass effect's earlier pass).
    behind = jnp.asarray(rng.random(color.shape), jnp.float32)
    wts = jnp.asarray(rng.random(color.shape), jnp.float32)

    def f(c, pos, bh, capacity, forward="blend"):  # the weighted sum of the blended image:
        # a dropped or doubled blend changes it, and its gradient is the derivative of the
        # default (forward="exact": the image unchanged, the blend's derivative)
        out = js.antialias(c, rast, pos, tri, nbr=nbr, capacity=capacity, behind=bh,
                           forward=forward)  # fmt: skip
        return jnp.sum(wts * out)

    shift = jnp.zeros_like(clip).at[:, 0].set(0.05 * clip[:, 3])  # NDC x += 0.05

    def modes(capacity, batched=True):
        exact = lambda c, p, bh=behind: f(c, p, bh, capacity, "exact")
        both = (
            jax.value_and_grad(f, argnums=(0, 1, 2))(color, clip, behind, capacity),
            jax.grad(exact, argnums=(0, 1, 2))(color, clip, behind),  # reverse mode
        )
        if not batched:
            return both
        return both + (
            # forward mode, batched over its tangents (jacfwd): along a colour scale, a
            # sideways shift of the geometry and a scale of what is behind
            jax.jacfwd(lambda s: exact(color * s[0], clip + s[1] * shift, behind * s[2]))(
                jnp.array([1.0, 0.0, 1.0])
            ),
            # reverse mode batched over two images (vmap over parameters or views)
            jax.vmap(jax.grad(exact, argnums=(0, 1)), in_axes=(0, None, 0))(
                jnp.stack([color, 0.5 * color]), clip, jnp.stack([behind, 0.5 * behind])
            ),
        )

    # One chunk: the blend's value and gradient, the exact forward's gradient. Many
    # chunks: those and the batched modes, each against one chunk's reverse-mode gradient
    # (that the modes agree with one chunk too is test_gradients' `both_modes`).
    one, many = jax.jit(lambda: (modes(None, batched=False), modes(7)))()
    ids = np.asarray(tri_id)
    outline = np.sum((ids[:, 1:] < 0) != (ids[:, :-1] < 0)) + np.sum(
        (ids[1:] < 0) != (ids[:-1] < 0)
    )
    assert outline > 7 * 3  # outline pairs alone (all candidates) take several chunks of 7
    (v_1, g_1), (v_n, _) = one[0], many[0]
    assert abs(float(v_1) - float(jnp.sum(wts * color))) > 0.01  # something was blended
    np.testing.assert_allclose(v_n, v_1, rtol=1e-6)  # a pixel's pairs add in another order
    for a, b in zip(jax.tree.leaves(many[:2]), jax.tree.leaves(one), strict=True):
        assert float(jnp.abs(b).max()) > 0
        np.testing.assert_allclose(a, b, atol=1e-5 * float(jnp.abs(b).max()))
    # The exact forward's derivative is the blend's, in both modes and batched.
    g_exact, jac, g_batch = one[1], many[2], many[3]
    for a, b in zip(g_exact, g_1, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5 * float(jnp.abs(b).max()))
    along = [float(jnp.sum(g_1[0] * color)), float(jnp.sum(g_1[1] * shift)),
             float(jnp.sum(g_1[2] * behind))]  # fmt: skip
    assert abs(along[1]) > 1.0  # the shift moves the outline (half a pixel)
    assert abs(along[2]) > 0.01  # outline pixels on the border blend with what is behind
    np.testing.assert_allclose(jac, along, rtol=1e-4)
    for a, b in zip(g_batch, g_1[:2], strict=True):
        np.testing.assert_allclose(a[0], b, atol=1e-5 * float(jnp.abs(b).max()))
    # The blend is linear in the colours: half the colour steps, half the position gradient.
    g_pos = g_batch[1]
    np.testing.assert_allclose(g_pos[1], 0.5 * g_pos[0], atol=1e-5 * float(jnp.abs(g_pos).max()))


@pytest.mark.skipif(not _linear.AVAILABLE, reason="this JAX lacks linear_call (plain-JAX path)")
def test_virtual_pixels_show_what_is_behind_the_border_pixel_they_pair_with():
    h, w = 5, 7
    a, b, _ = _antialias._pairs(h, w, border=True)
    behind = jnp.asarray(np.random.default_rng(0).random((h, w, 3)), jnp.float32)
    rast = js.Rast(jnp.full((h, w), -1, jnp.int32), jnp.zeros((h, w, 3)), jnp.ones((h, w)))
    tri = jnp.array([[0, 1, 2]], jnp.int32)
    blend = _antialias._Blend(behind, rast, jnp.ones((3, 4)), tri, None, None, behind)
    virt = np.asarray(blend.virtual(behind))
    flat = np.asarray(behind).reshape(-1, 3)
    n = h * w
    pairs = [(x, y) for x, y in zip(a, b, strict=True) if max(x, y) >= n]
    assert len(pairs) == 2 * (h + w) == virt.shape[0]  # each virtual pixel in one pair
    for x, y in pairs:  # (virtual, border pixel) in either order
        v, p = (x, y) if x >= n else (y, x)
        np.testing.assert_array_equal(virt[v - n], flat[p])


def test_linear_map_equals_plain_jax_in_every_mode():
    # A map linear in x with a nonlinear residual r, given with its transpose, inside a
    # function nonlinear in both: reverse and forward mode, batched, and second order
    # (the residuals' tangents) must equal plain JAX on the same map.
    def tangent(r, x):
        return (jnp.sin(r[0]) * x[0] + r[1] * x[1][::-1],)

    def transpose(r, ct):
        return (jnp.sin(r[0]) * ct[0], (r[1] * ct[0])[::-1])

    def f(a, custom):
        r, x = (a**2, jnp.exp(a[::-1])), (jnp.cos(a), a[:1] * a)
        y = _linear.linear_map(tangent, transpose, r, x) if custom else tangent(r, x)
        return jnp.sum(y[0] ** 2 * a)

    a = jnp.linspace(0.3, 1.7, 5)
    both = lambda t: [np.asarray(t(functools.partial(f, custom=c))) for c in (True, False)]
    for t in (
        lambda g: jax.grad(g)(a),
        lambda g: jax.jacfwd(g)(a),
        lambda g: jax.hessian(g)(a),
        lambda g: jax.vmap(jax.grad(g))(jnp.stack([a, 2.0 * a])),
        lambda g: jax.jit(jax.jacrev(jax.grad(g)))(a),
    ):
        got, want = both(t)
        assert np.abs(want).max() > 0
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_any_member_keeps_a_cond_under_vmap():
    def f(x, flag):
        return jax.lax.cond(any_member(flag), lambda: x * 2.0, lambda: x)

    xs, flags = jnp.array([1.0, 2.0]), jnp.array([False, True])
    jaxpr = str(jax.make_jaxpr(jax.vmap(f))(xs, flags))
    assert "cond[" in jaxpr and "select_n" not in jaxpr
    np.testing.assert_array_equal(jax.vmap(f)(xs, flags), [2.0, 4.0])  # taken for both
    assert not bool(any_member(jnp.array([False, False])))


def test_traced_topology_equals_the_numpy_one():
    # `neighbours` of traced triangles (one sorted uint64 key per edge) against NumPy's
    # lexsort, on a closed mesh and an open one (boundary edges: -1). (An edge of three
    # or more triangles has no one answer.)
    plane = np.asarray(js.meshes.plane(4, 3).triangles, np.int32)
    for tri in (np.asarray(js.meshes.icosphere(2).triangles, np.int32), plane):
        want = _antialias.neighbours(tri)
        got = np.asarray(jax.jit(_antialias.neighbours)(jnp.asarray(tri)))
        np.testing.assert_array_equal(got, want)
    assert (_antialias.neighbours(plane) == -1).any() and (_antialias.neighbours(plane) >= 0).any()
