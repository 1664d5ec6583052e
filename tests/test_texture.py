"""Tests of jaxshade._texture against independent NumPy reference formulas."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshade._texture import construct_mip, mip_shapes, texture


FILTERS = ("nearest", "linear")
WRAPS = ("repeat", "clamp")

# Most tests call one jit-compiled sampler: eager mode would compile every primitive apart.
_jitted = jax.jit(texture, static_argnames=("filter", "mip", "wrap"))


def sample(tex, uv, **kwargs):
    return _jitted(tex, uv, **kwargs)


# ---------------------------------------------------------------------------------------
# NumPy references, written from the convention: texel (i, j) has its centre at
# uv ((j + 0.5) / W, (i + 0.5) / H), row 0 at the top.
# ---------------------------------------------------------------------------------------


def ref_index(k: int, size: int, wrap: str) -> int:
    if wrap == "repeat":
        return k % size
    return min(max(k, 0), size - 1)


def ref_nearest(tex: np.ndarray, u: float, v: float, wrap: str) -> np.ndarray:
    h, w = tex.shape[:2]
    if wrap == "repeat":
        u, v = u % 1.0, v % 1.0
    j = ref_index(math.floor(u * w), w, wrap)
    i = ref_index(math.floor(v * h), h, wrap)
    return tex[i, j]


def ref_bilinear(tex: np.ndarray, u: float, v: float, wrap: str) -> np.ndarray:
    """Weights from the distance to the texel centres left/above and right/below."""
    h, w = tex.shape[:2]
    if wrap == "repeat":
        u, v = u % 1.0, v % 1.0
    # the centre of column j is at u = (j + 0.5) / w; find the one at or left of u
    j0 = math.floor(u * w - 0.5)
    i0 = math.floor(v * h - 0.5)
    a = u * w - (j0 + 0.5)  # fraction of the way to the next centre
    b = v * h - (i0 + 0.5)
    out = np.zeros(tex.shape[2])
    for di, wi in ((0, 1 - b), (1, b)):
        for dj, wj in ((0, 1 - a), (1, a)):
            i = ref_index(i0 + di, h, wrap)
            j = ref_index(j0 + dj, w, wrap)
            out = out + wi * wj * tex[i, j]
    return out


def ref_sample(tex: np.ndarray, uv: np.ndarray, filt: str, wrap: str) -> np.ndarray:
    one = ref_nearest if filt == "nearest" else ref_bilinear
    flat = uv.reshape(-1, 2)
    out = np.stack([one(tex, float(u), float(v), wrap) for u, v in flat])
    return out.reshape(*uv.shape[:-1], tex.shape[2])


def ref_mip(tex: np.ndarray) -> list[np.ndarray]:
    """Mip chain by explicit loops over the clamped 2x2 footprints."""
    levels = [tex.astype(np.float64)]
    while levels[-1].shape[:2] != (1, 1):
        prev = levels[-1]
        h, w = prev.shape[:2]
        nh, nw = max(1, h // 2), max(1, w // 2)
        out = np.zeros((nh, nw, tex.shape[2]))
        for i in range(nh):
            for j in range(nw):
                acc = np.zeros(tex.shape[2])
                for a in (0, 1):
                    for b in (0, 1):
                        acc += prev[min(2 * i + a, h - 1), min(2 * j + b, w - 1)]
                out[i, j] = acc / 4
        levels.append(out)
    return levels


def ref_lod(uv_da: np.ndarray, h: int, w: int, n_levels: int, bias: float = 0.0) -> float:
    rho_x = math.hypot(uv_da[0] * w, uv_da[1] * h)
    rho_y = math.hypot(uv_da[2] * w, uv_da[3] * h)
    rho = max(rho_x, rho_y)
    lod = (math.log2(rho) if rho > 0 else -math.inf) + bias
    return min(max(lod, 0.0), n_levels - 1.0)


def da_for_lod(lod: float, w: int) -> np.ndarray:
    """uv derivatives whose rho is 2**lod (along x only)."""
    return np.array([2.0**lod / w, 0.0, 0.0, 0.0], np.float32)


# ---------------------------------------------------------------------------------------
# Fixtures
# ---------------------------------------------------------------------------------------
# Fixtures and data. The tests share a few array shapes so that jit caches are reused.
# ---------------------------------------------------------------------------------------

H, W, C, N = 5, 6, 3, 30  # the plain texture; N = H * W sample points
MH, MW = 8, 8  # the mipmapped texture (4 levels)


@pytest.fixture
def x64():
    """Enable float64 for one test and restore the previous setting afterwards."""
    previous = jax.config.read("jax_enable_x64")
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


def random_tex(seed: int, h: int = H, w: int = W, c: int = C, dtype: type = np.float32):
    return np.random.default_rng(seed).uniform(0, 1, (h, w, c)).astype(dtype)


def random_uv(seed: int, n: int = N, lo: float = -1.3, hi: float = 2.2, dtype: type = np.float32):
    return np.random.default_rng(seed).uniform(lo, hi, (n, 2)).astype(dtype)


def centres(h: int, w: int) -> np.ndarray:
    """(h * w, 2) uv of every texel centre, row-major."""
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return np.stack([(j + 0.5) / w, (i + 0.5) / h], axis=-1).astype(np.float32).reshape(-1, 2)


def points_with_edges() -> np.ndarray:
    """N uv: texel centres of the plain texture with a few replaced by edges and corners."""
    uv = centres(H, W)
    uv[:6] = [[0.0, 0.0], [1.0, 1.0], [0.5, 0.0], [0.0, 0.5], [1.0, 0.0], [2.0, -1.0]]
    return uv


# ---------------------------------------------------------------------------------------
# Values
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("filt", FILTERS)
@pytest.mark.parametrize("wrap", WRAPS)
def test_texel_centres_are_exact(filt, wrap):
    tex = random_tex(0)
    out = sample(tex, centres(H, W), filter=filt, wrap=wrap)
    np.testing.assert_array_equal(np.asarray(out), tex.reshape(-1, C))


def test_checker_2x2():
    tex = np.array([[[0.0], [1.0]], [[1.0], [0.0]]], np.float32)
    uv = np.array(
        [
            [0.25, 0.25],  # the 4 texel centres
            [0.75, 0.25],
            [0.25, 0.75],
            [0.75, 0.75],
            [0.5, 0.5],  # the middle: all 4 texels at weight 1/4 (nearest: texel (1, 1))
            [0.0, 0.0],  # a corner: repeat blends the 4 wrapped neighbours, clamp texel 0
            [0.5, 0.25],  # halfway between texels (0, 0) and (0, 1); nearest: (0, 1)
            [1.25, 0.75],  # u = 1.25: repeat reads u = 0.25, clamp the right column
        ],
        np.float32,
    )
    want = {
        ("nearest", "repeat"): [0, 1, 1, 0, 0, 0, 1, 1],
        ("nearest", "clamp"): [0, 1, 1, 0, 0, 0, 1, 0],
        ("linear", "repeat"): [0, 1, 1, 0, 0.5, 0.5, 0.5, 1],
        ("linear", "clamp"): [0, 1, 1, 0, 0.5, 0, 0.5, 0],
    }
    for (filt, wrap), expected in want.items():
        got = np.asarray(sample(tex, uv, filter=filt, wrap=wrap))[:, 0]
        np.testing.assert_array_equal(got, np.asarray(expected, np.float32), f"{filt} {wrap}")


@pytest.mark.parametrize("filt", FILTERS)
@pytest.mark.parametrize("wrap", WRAPS)
def test_matches_reference(filt, wrap):
    tex = random_tex(1)
    uv = random_uv(2)
    got = np.asarray(sample(tex, uv, filter=filt, wrap=wrap))
    want = ref_sample(tex.astype(np.float64), uv.astype(np.float64), filt, wrap)
    np.testing.assert_allclose(got, want, atol=2e-5)


def test_batch_shapes_and_single_uv():
    tex = random_tex(3)
    uv = random_uv(4)
    out = sample(tex, uv.reshape(5, 6, 2))
    assert out.shape == (5, 6, C)
    assert out.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(out).reshape(N, C), np.asarray(sample(tex, uv)))
    single = sample(tex, uv[7])
    assert single.shape == (C,)
    np.testing.assert_allclose(np.asarray(single), np.asarray(out[1, 1]), rtol=1e-6)


def test_integer_texels_are_converted():
    tex = np.arange(H * W * C, dtype=np.int32).reshape(H, W, C)
    out = sample(tex, centres(H, W), filter="nearest")
    assert out.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(out), tex.reshape(-1, C).astype(np.float32))


# ---------------------------------------------------------------------------------------
# Mipmaps
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(8, 4), (5, 3), (1, 6), (1, 1)])
def test_construct_mip_matches_reference(shape):
    tex = random_tex(5, *shape, c=2)
    got = construct_mip(tex)
    want = ref_mip(tex)
    assert len(got) == len(want) == len(mip_shapes(*shape))
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        assert g.shape == (max(1, shape[0] >> k), max(1, shape[1] >> k), 2)
        np.testing.assert_allclose(np.asarray(g), w, atol=1e-6)


def test_mip_shapes():
    assert mip_shapes(8, 4) == ((8, 4), (4, 2), (2, 1), (1, 1))
    assert mip_shapes(5, 3) == ((5, 3), (2, 1), (1, 1))
    assert mip_shapes(1, 1) == ((1, 1),)
    assert len(mip_shapes(256, 3)) == 9


def levels_of(tex: np.ndarray) -> list[np.ndarray]:
    return ref_mip(tex.astype(np.float64))


@pytest.mark.parametrize("filt", FILTERS)
def test_mip_nearest_selects_level(filt):
    tex = random_tex(6, MH, MW)
    uv = random_uv(7)
    levels = levels_of(tex)
    for lod, level in [(0.0, 0), (1.0, 1), (1.4, 1), (1.6, 2), (2.5, 3), (3.0, 3)]:
        got = sample(tex, uv, filter=filt, mip="nearest", uv_da=da_for_lod(lod, MW))
        want = ref_sample(levels[level], uv.astype(np.float64), filt, "repeat")
        np.testing.assert_allclose(np.asarray(got), want, atol=2e-5, err_msg=f"lod {lod}")


@pytest.mark.parametrize("wrap", WRAPS)
def test_trilinear_blend(wrap):
    tex = random_tex(8, MH, MW)
    uv = random_uv(9)
    uv64 = uv.astype(np.float64)
    levels = levels_of(tex)
    for lod in [0.0, 0.25, 1.5, 2.75, 3.0]:
        da = da_for_lod(lod, MW)
        lod_ref = ref_lod(da.astype(np.float64), MH, MW, len(levels))
        lo = math.floor(lod_ref)
        hi = min(lo + 1, len(levels) - 1)
        t = lod_ref - lo
        a = ref_sample(levels[lo], uv64, "linear", wrap)
        b = ref_sample(levels[hi], uv64, "linear", wrap)
        got = sample(tex, uv, mip="linear", wrap=wrap, uv_da=da)
        np.testing.assert_allclose(np.asarray(got), (1 - t) * a + t * b, atol=3e-5)


def test_lod_uses_largest_axis_and_both_sizes():
    tex = random_tex(10, MH, MW // 2)  # H = 8, W = 4
    uv = random_uv(11)
    levels = levels_of(tex)
    # dv/dy * H = 4 -> rho = 4 -> lod 2, though the x derivatives are small
    da = np.array([0.1 / 4, 0.0, 0.0, 4.0 / 8], np.float32)
    assert ref_lod(da.astype(np.float64), 8, 4, len(levels)) == 2.0
    got = sample(tex, uv, mip="nearest", filter="nearest", uv_da=da)
    want = ref_sample(levels[2], uv.astype(np.float64), "nearest", "repeat")
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-6)


def test_lod_clamps_bias_and_defaults():
    tex = random_tex(12, MH, MW)
    uv = random_uv(13)
    uv64 = uv.astype(np.float64)
    levels = levels_of(tex)
    level = lambda k: ref_sample(levels[k], uv64, "linear", "repeat")
    run = lambda **kw: np.asarray(sample(tex, uv, mip="linear", **kw))
    np.testing.assert_allclose(run(uv_da=da_for_lod(10.0, MW)), level(3), atol=2e-5)
    np.testing.assert_allclose(run(uv_da=np.zeros(4, np.float32)), level(0), atol=2e-5)
    np.testing.assert_allclose(run(uv_da=da_for_lod(-4.0, MW)), level(0), atol=2e-5)
    np.testing.assert_allclose(run(), level(0), atol=2e-5)  # uv_da=None -> level 0
    biased = run(uv_da=da_for_lod(0.0, MW), lod_bias=2.0)
    np.testing.assert_allclose(biased, level(2), atol=2e-5)


def test_per_sample_uv_da():
    tex = random_tex(14, MH, MW)
    uv = random_uv(15)
    lods = np.arange(N) % 4
    da = np.stack([da_for_lod(float(lod), MW) for lod in lods])
    got = np.asarray(sample(tex, uv, mip="nearest", uv_da=da))
    levels = levels_of(tex)
    uv64 = uv.astype(np.float64)
    want = np.stack([ref_sample(levels[k], uv64, "linear", "repeat") for k in range(4)])
    np.testing.assert_allclose(got, want[lods, np.arange(N)], atol=2e-5)


# ---------------------------------------------------------------------------------------
# Gradients (float64 central differences)
# ---------------------------------------------------------------------------------------


def central_diff(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Jacobian of f at x, shape f(x).shape + x.shape, by central differences (one batch)."""
    steps = (eps * np.eye(x.size)).reshape((x.size, *x.shape))
    batched = jax.jit(jax.vmap(f))
    plus, minus = np.asarray(batched(x + steps)), np.asarray(batched(x - steps))
    fd = (plus - minus) / (2 * eps)  # (x.size, *f(x).shape)
    return np.moveaxis(fd, 0, -1).reshape(fd.shape[1:] + x.shape)


def central_diff_rows(f, xs: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Per-row Jacobians (N, C, d) of a row-wise f: (N, d) -> (N, C), by central differences."""
    f = jax.jit(f)
    cols = []
    for k in range(xs.shape[1]):
        step = np.zeros_like(xs)
        step[:, k] = eps
        cols.append((np.asarray(f(xs + step)) - np.asarray(f(xs - step))) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize(
    "wrap, mip, mode",
    [("repeat", "none", "fwd"), ("clamp", "none", "rev"), ("repeat", "linear", "rev"),
     ("clamp", "linear", "fwd")],
)  # fmt: skip
def test_grad_uv_matches_finite_differences(x64, wrap, mip, mode):
    tex = jnp.asarray(random_tex(16, MH, MW, dtype=np.float64))
    da = jnp.asarray([0.5 / MW, 0.1 / MH, -0.05, 0.2], jnp.float64)  # lod between 1 and 2
    f = lambda uv: texture(tex, uv, wrap=wrap, mip=mip, uv_da=da)
    jac = jax.jit(jax.vmap(jax.jacfwd(f) if mode == "fwd" else jax.jacrev(f)))
    uvs = random_uv(17, dtype=np.float64)
    jacs = np.asarray(jac(uvs))
    assert jacs.shape == (N, C, 2)
    np.testing.assert_allclose(jacs, central_diff_rows(f, uvs), atol=1e-5)
    assert np.abs(jacs).max() > 0.1


@pytest.mark.parametrize("filt, mip", [("nearest", "nearest"), ("linear", "linear")])
def test_grad_texels_matches_finite_differences(x64, filt, mip):
    tex = random_tex(18, 4, 4, 1, np.float64)
    uv = jnp.asarray(random_uv(19, 5, dtype=np.float64))
    da = jnp.asarray([0.3, 0.0, 0.1, 0.2], jnp.float64)
    f = lambda t: texture(t, uv, filter=filt, mip=mip, uv_da=da)
    jac = np.asarray(jax.jit(jax.jacrev(f))(jnp.asarray(tex)))
    np.testing.assert_allclose(jac, central_diff(f, tex), atol=1e-6)


def test_grad_uv_da_trilinear(x64):
    tex = jnp.asarray(random_tex(20, MH, MW, 1, np.float64))
    uv = jnp.asarray([0.31, 0.77], jnp.float64)
    f = lambda da: texture(tex, uv, mip="linear", uv_da=da)
    da = np.array([0.3, 0.05, -0.1, 0.2], np.float64)  # lod ~ 1.3
    jac = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(da)))
    np.testing.assert_allclose(jac, central_diff(f, da), atol=1e-5)
    assert np.abs(jac).max() > 0


def test_nearest_has_zero_uv_gradient():
    tex = jnp.asarray(random_tex(21))
    f = lambda uv: texture(tex, uv, filter="nearest").sum()
    g = jax.jit(jax.grad(f))(jnp.asarray(random_uv(22)))
    np.testing.assert_array_equal(np.asarray(g), 0.0)


@pytest.mark.parametrize("wrap", WRAPS)
def test_gradients_finite_at_singular_points(wrap):
    """Texel centres, edges, corners; rho = 0 and lod exactly at the clamp bounds."""
    tex = jnp.asarray(random_tex(23))  # 5 x 6: 3 levels

    def loss(uv, d, t):
        return texture(t, uv, mip="linear", wrap=wrap, uv_da=d).sum()

    @jax.jit
    def derivatives(uv, d, t):  # (the texel gradient is a sum of finite weights)
        rev = jax.grad(loss, argnums=(0, 1))(uv, d, t)
        fwd = jax.jvp(lambda a, b: loss(a, b, t), (uv, d), (jnp.ones_like(uv), jnp.ones_like(d)))
        return (*rev, fwd[1])

    points = jnp.asarray(points_with_edges())
    for lod in (None, 0.0, 1.0, 2.0, 40.0):  # None: all derivatives zero
        da = jnp.asarray(np.zeros(4, np.float32) if lod is None else da_for_lod(lod, W))
        for g in derivatives(points, da, tex):
            assert np.all(np.isfinite(np.asarray(g))), f"lod {lod}"


# ---------------------------------------------------------------------------------------
# Transformations
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "filt, mip", [("nearest", "none"), ("linear", "nearest"), ("linear", "linear")]
)
def test_jit_equals_eager(filt, mip):
    tex = jnp.asarray(random_tex(24, MH, MW))
    uv = jnp.asarray(random_uv(25))
    da = jnp.asarray(np.random.default_rng(26).uniform(-0.5, 0.5, (N, 4)), jnp.float32)
    f = lambda t, p, d: texture(t, p, filter=filt, mip=mip, uv_da=d, wrap="clamp")
    np.testing.assert_allclose(
        np.asarray(jax.jit(f)(tex, uv, da)), np.asarray(f(tex, uv, da)), rtol=1e-6, atol=1e-6
    )


@pytest.mark.parametrize("mip", ["none", "linear"])
def test_vmap_over_single_uv_equals_batched(mip):
    tex = jnp.asarray(random_tex(27, MH, MW))
    levels = construct_mip(tex)
    uv = jnp.asarray(random_uv(28))
    da = jnp.asarray(np.random.default_rng(29).uniform(-0.4, 0.4, (N, 4)), jnp.float32)
    one = lambda p, d: texture(tex, p, mip=mip, uv_da=d, mip_levels=levels)
    batched = np.asarray(jax.jit(one)(uv, da))
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(one))(uv, da)), batched, atol=1e-6)


def test_vmap_over_textures():
    texs = jnp.asarray(np.stack([random_tex(k) for k in range(3)]))
    uv = jnp.asarray(random_uv(30))
    got = jax.jit(jax.vmap(lambda t: texture(t, uv)))(texs)
    for k in range(3):
        want = np.asarray(sample(texs[k], uv))
        np.testing.assert_allclose(np.asarray(got[k]), want, rtol=1e-6, atol=1e-7)


def test_lod_bias_is_traceable():
    tex = jnp.asarray(random_tex(31, MH, MW))
    uv = jnp.asarray(random_uv(32))
    da = da_for_lod(0.0, MW)
    f = lambda b: texture(tex, uv, mip="linear", uv_da=da, lod_bias=b).sum()
    g = jax.jit(jax.grad(f))(1.5)
    assert np.isfinite(float(g)) and float(g) != 0.0


# ---------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------


def test_unknown_options():
    tex, uv = np.zeros((2, 2, 1), np.float32), np.zeros(2, np.float32)
    with pytest.raises(ValueError, match=r"unknown filter='bilinear'.*'nearest', 'linear'"):
        texture(tex, uv, filter="bilinear")
    with pytest.raises(ValueError, match=r"unknown mip='trilinear'.*'none', 'nearest', 'linear'"):
        texture(tex, uv, mip="trilinear")
    with pytest.raises(ValueError, match=r"unknown wrap='mirror'.*'repeat', 'clamp'"):
        texture(tex, uv, wrap="mirror")
    with pytest.raises(ValueError, match=r"unknown filter=None; valid options"):
        texture(tex, uv, filter=None)  # type: ignore[arg-type]


def test_bad_shapes():
    uv = np.zeros(2, np.float32)
    with pytest.raises(ValueError, match=r"tex must have shape \(H, W, C\).*got shape \(4, 4\)"):
        texture(np.zeros((4, 4), np.float32), uv)
    with pytest.raises(ValueError, match=r"tex must have shape \(H, W, C\)"):
        construct_mip(np.zeros(4, np.float32))
    tex = np.zeros((4, 4, 1), np.float32)
    with pytest.raises(ValueError, match=r"uv must have shape \(\.\.\., 2\).*got shape \(5, 3\)"):
        texture(tex, np.zeros((5, 3), np.float32))
    with pytest.raises(ValueError, match=r"uv must have shape \(\.\.\., 2\).*got shape \(\)"):
        texture(tex, np.float32(0.5))
    with pytest.raises(ValueError, match=r"uv_da must have shape \(\.\.\., 4\).*got shape \(2,\)"):
        texture(tex, uv, mip="linear", uv_da=np.zeros(2, np.float32))
    levels = construct_mip(tex)[:2]
    with pytest.raises(ValueError, match=r"mip_levels must be construct_mip\(tex\): 3 levels"):
        texture(tex, uv, mip="linear", uv_da=np.zeros(4), mip_levels=levels)
