"""Independent NumPy reference rasterizer for jaxshade's conventions (DESIGN.md, "Conventions").

Written from the conventions alone (not from jaxshade's code), deliberately simple: one Python
loop over triangles, each triangle vectorised over the pixels of its bounding box.

- Clip space as OpenGL. Triangles crossing the near plane z = -w are clipped against it
  (Sutherland-Hodgman, polygon of <= 4 vertices fanned from its first vertex); the far plane is
  applied per pixel (z_ndc > 1 discarded); x and y are not clipped.
- Window: x = (x_ndc + 1)/2 W, y = (1 - y_ndc)/2 H (row 0 on top), pixel centres at +0.5;
  vertex window positions snapped to a 1/16 grid (round half to even), z not snapped.
- Facing: sign of det([x, y, w] rows) of the original clip vertices, > 0 is front (CCW in NDC).
  det == 0 is never drawn, nor a piece of zero snapped window area.
- Coverage: edge functions on the snapped piece, top-left rule, exact in float64.
- Depth: z_ndc linear in window space over the snapped piece, depth = z_ndc/2 + 1/2, test LESS
  against a buffer cleared to 1.0 (earlier triangle wins ties).
- Barycentrics: perspective-correct, of the original triangle, at the pixel centre.
- Triangles with a non-finite coordinate are skipped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


SUBPIXEL = 16  # vertex window positions are snapped to a 1/SUBPIXEL pixel grid


class RefRast(NamedTuple):
    tri_id: np.ndarray  # (H, W) int32, -1 where uncovered
    bary: np.ndarray  # (H, W, 3) float32, zeros where uncovered
    depth: np.ndarray  # (H, W) float32, 1.0 where uncovered


def clip_near(v: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman of a (3, 4) clip-space triangle against z >= -w -> (n, 4), n in 0..4.

    Walks the edges v0->v1, v1->v2, v2->v0, emitting each inside start vertex, then the
    intersection if the edge strictly crosses the plane. Intersections get z = -w exactly.
    """
    d = v[:, 2] + v[:, 3]  # signed distance to the near plane, >= 0 inside
    out = []
    for i in range(3):
        a, b, da, db = v[i], v[(i + 1) % 3], d[i], d[(i + 1) % 3]
        if da >= 0:
            out.append(a)
        if da * db < 0:
            p = a + da / (da - db) * (b - a)
            p[2] = -p[3]
            out.append(p)
    return np.array(out, dtype=np.float64).reshape(-1, 4)


def to_window(p: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clip-space points (..., 4) -> unsnapped window x, y and z_ndc."""
    W, H = size
    w = p[..., 3]
    return (p[..., 0] / w + 1) / 2 * W, (1 - p[..., 1] / w) / 2 * H, p[..., 2] / w


def snap(x: np.ndarray, subpixel: int | None = SUBPIXEL) -> np.ndarray:
    """Round to the 1/subpixel grid, half to even (subpixel None: no snapping)."""
    return x if subpixel is None else np.round(x * subpixel) / subpixel


def facing_det(v: np.ndarray) -> float:
    """det of the rows (x, y, w) of the original clip vertices; > 0 front, < 0 back."""
    v = np.asarray(v, np.float64)[:, [0, 1, 3]]
    return float(v[0] @ np.cross(v[1], v[2])) if np.all(np.isfinite(v)) else 0.0


def _polygons(pos, tri, size, culling):
    """Yield (t, v, poly) for each drawable triangle: v (3, 4) original, poly (n, 4) clipped."""
    pos = np.asarray(pos, np.float64)
    for t, idx in enumerate(np.asarray(tri, np.int64).reshape(-1, 3)):
        v = pos[idx]
        if not np.all(np.isfinite(v)):
            continue
        det = facing_det(v)
        if det == 0 or (culling == "back" and det < 0) or (culling == "front" and det > 0):
            continue
        yield t, v, clip_near(v)


def fragments(pos, tri, size, culling="back", subpixel=SUBPIXEL):
    """Yield (t, rows, cols, z_ndc, bary) of every covered pixel of every fan piece.

    Before the far/near discard and the depth test. Pieces of one triangle never overlap.
    `subpixel` changes the snapping grid (256: llvmpipe's coverage grid; None: no snapping).
    """
    assert culling in ("back", "front", "none"), culling
    W, H = size
    for t, v, poly in _polygons(pos, tri, size, culling):
        vh = v[:, [0, 1, 3]]  # homogeneous 2D (x, y, w) of the original vertices
        cross = np.stack([np.cross(vh[(i + 1) % 3], vh[(i + 2) % 3]) for i in range(3)])
        for k in range(1, len(poly) - 1):
            xw, yw, z = to_window(poly[[0, k, k + 1]], size)
            xs, ys = snap(xw, subpixel), snap(yw, subpixel)
            if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(ys))):
                continue
            area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (ys[1] - ys[0]) * (xs[2] - xs[0])
            if area == 0:
                continue
            s = np.sign(area)  # orient so that every edge function is positive inside
            # Pixel centres of the bounding box, clamped to the window.
            c0, c1 = max(int(np.ceil(xs.min() - 0.5)), 0), min(int(np.floor(xs.max() - 0.5)), W - 1)
            r0, r1 = max(int(np.ceil(ys.min() - 0.5)), 0), min(int(np.floor(ys.max() - 0.5)), H - 1)
            if c0 > c1 or r0 > r1:
                continue
            rows, cols = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
            px, py = cols + 0.5, rows + 0.5
            inside = np.ones(px.shape, bool)
            lam = []  # window-space barycentrics of the piece
            for i in range(3):  # edge j -> k opposite vertex i
                j, kk = (i + 1) % 3, (i + 2) % 3
                ax, ay, bx, by = xs[j], ys[j], xs[kk], ys[kk]
                e = s * ((bx - ax) * (py - ay) - (by - ay) * (px - ax))
                A, B = -s * (by - ay), s * (bx - ax)  # E = A px + B py + C
                top_left = A > 0 or (A == 0 and B > 0)
                inside &= (e > 0) | ((e == 0) & top_left)
                lam.append(e / abs(area))
            rows, cols = rows[inside], cols[inside]
            l1, l2 = lam[1][inside], lam[2][inside]
            zf = z[0] + l1 * (z[1] - z[0]) + l2 * (z[2] - z[0])  # exact for constant z
            # Perspective-correct barycentrics of the ORIGINAL triangle at the pixel centre.
            p = np.stack([2 * (cols + 0.5) / W - 1, 1 - 2 * (rows + 0.5) / H, np.ones(len(cols))])
            beta = (cross @ p).T  # beta_i = det(p, v_j, v_k)
            yield t, rows, cols, zf, beta / beta.sum(axis=1, keepdims=True)


def rasterize_ref(pos, tri, size, culling="back", subpixel=SUBPIXEL) -> RefRast:
    """Reference rasterization: tri_id (H, W), bary (H, W, 3), depth (H, W); see module doc."""
    W, H = size
    tri_id = np.full((H, W), -1, np.int32)
    bary = np.zeros((H, W, 3), np.float64)
    depth = np.ones((H, W), np.float64)
    for t, rows, cols, z, b in fragments(pos, tri, size, culling, subpixel):
        d = z * 0.5 + 0.5
        ok = (z >= -1) & (z <= 1) & (d < depth[rows, cols])  # discard, then test LESS
        rows, cols = rows[ok], cols[ok]
        tri_id[rows, cols], bary[rows, cols], depth[rows, cols] = t, b[ok], d[ok]
    return RefRast(tri_id, bary.astype(np.float32), depth.astype(np.float32))


# ---------------------------------------------------------------------------------------------
# Ambiguity masks: pixels where a correct implementation may legitimately differ.
# ---------------------------------------------------------------------------------------------


def zfight_mask(pos, tri, size, culling="back", eps=1e-5, subpixel=SUBPIXEL) -> np.ndarray:
    """(H, W) bool: pixels whose visible outcome hinges on a depth difference below eps.

    The two smallest candidate depths at the pixel (covering fragments of different triangles,
    plus the cleared 1.0) are within eps, or the nearest fragment lies within eps of the near
    (0) or far (1) discard threshold.
    """
    W, H = size
    best = np.full((H, W), np.inf)
    second = np.full((H, W), np.inf)
    near_bound = np.zeros((H, W), bool)
    for _, rows, cols, z, _ in fragments(pos, tri, size, culling, subpixel):
        d = z * 0.5 + 0.5
        near_bound[rows, cols] |= (np.abs(d) < eps) | (np.abs(d - 1) < eps)
        d = np.where(d < -eps, np.inf, d)  # discarded before the test, whatever it is
        b, s = best[rows, cols], second[rows, cols]
        second[rows, cols] = np.where(d < b, b, np.minimum(s, d))
        best[rows, cols] = np.minimum(b, d)
    # The cleared depth 1.0 is a candidate too (it beats fragments at depth >= 1).
    second = np.where(best < 1.0, np.minimum(second, 1.0), best)
    best = np.minimum(best, 1.0)
    return (second - best < eps) | near_bound


def edge_mask(pos, tri, size, culling="back", dist=1 / 8, depth_eps=1e-3) -> np.ndarray:
    """(H, W) bool: pixel centres within `dist` pixels of a visible edge (unsnapped geometry).

    Edges are the boundaries of the near-clipped polygons of drawn triangles, plus their far
    plane lines (z_ndc = 1). An edge counts at a pixel unless its triangle lies clearly behind
    the reference's visible depth there: its plane (exact, or extrapolated from any snapped
    piece, whichever is nearer) is farther than that depth + depth_eps.
    """
    W, H = size
    final = rasterize_ref(pos, tri, size, culling).depth.astype(np.float64)
    rows, cols = np.mgrid[0:H, 0:W]
    px, py = cols + 0.5, rows + 0.5

    def plane(x, y, z):  # z_ndc as an affine function of window (x, y), or None
        M = np.stack([x, y, np.ones(3)], 1)
        return np.linalg.solve(M, z) if abs(np.linalg.det(M)) > 1e-12 else None

    mask = np.zeros((H, W), bool)
    for _, _, poly in _polygons(pos, tri, size, culling):
        n = len(poly)
        if n < 3:
            continue
        xw, yw, z = to_window(poly, size)
        if not (np.all(np.isfinite(xw)) and np.all(np.isfinite(yw))):
            continue
        exact = plane(xw[:3], yw[:3], z[:3])  # the polygon is planar in NDC
        fan = [[0, k, k + 1] for k in range(1, n - 1)]
        planes = [exact] + [plane(snap(xw[f]), snap(yw[f]), z[f]) for f in fan]
        zmin = np.full((H, W), np.inf)
        for g in planes:
            zmin = np.minimum(zmin, -1.0 if g is None else g[0] * px + g[1] * py + g[2])
        relevant = zmin * 0.5 + 0.5 <= final + depth_eps
        near = np.zeros((H, W), bool)
        for i in range(n):  # distance to each boundary segment
            ax, ay, bx, by = xw[i], yw[i], xw[(i + 1) % n], yw[(i + 1) % n]
            ex, ey = bx - ax, by - ay
            u = np.clip(((px - ax) * ex + (py - ay) * ey) / max(ex * ex + ey * ey, 1e-300), 0, 1)
            near |= np.hypot(px - ax - u * ex, py - ay - u * ey) < dist
        if exact is not None and np.hypot(exact[0], exact[1]) > 0:  # the far line z_ndc = 1
            zx = exact[0] * px + exact[1] * py + exact[2]
            near |= np.abs(zx - 1) / np.hypot(exact[0], exact[1]) < dist
        mask |= near & relevant
    return mask


# ---------------------------------------------------------------------------------------------
# Scene helpers shared by the tests.
# ---------------------------------------------------------------------------------------------


def window_to_clip(xw, yw, z_ndc, w, size) -> np.ndarray:
    """Window positions (pixels, row 0 on top), z_ndc and w -> (N, 4) float32 clip positions."""
    W, H = size
    xw, yw, z_ndc, w = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (xw, yw, z_ndc, w)))
    xn, yn = 2 * xw / W - 1, 1 - 2 * yw / H
    return np.stack([xn * w, yn * w, z_ndc * w, w], -1).astype(np.float32)


def snap_safe(rng, x, jitter=0.3) -> np.ndarray:
    """Move window coordinates to (k + u)/16 with |u| <= jitter < 1/2 (k = nearest grid index).

    Such a coordinate is far from the rounding boundaries of the 1/16 snap, so float32 and
    float64 computations of its snapped value agree. jitter=0 puts it on the grid.
    """
    k = np.round(np.asarray(x, np.float64) * SUBPIXEL)
    return (k + rng.uniform(-jitter, jitter, k.shape)) / SUBPIXEL


def snap_safe_clip(rng, pos, size, jitter=0.3) -> np.ndarray:
    """Clip positions (w > 0) moved by < 1/32 pixel so that their window positions snap safely."""
    p = np.asarray(pos, np.float64)
    xw, yw, z = to_window(p, size)
    return window_to_clip(snap_safe(rng, xw, jitter), snap_safe(rng, yw, jitter), z, p[:, 3], size)


def orient_front(pos, tri) -> np.ndarray:
    """Swap two indices of each back-facing triangle so that every triangle is front-facing."""
    tri = np.array(tri, np.int32).reshape(-1, 3)
    pos = np.asarray(pos, np.float64)
    for t in range(len(tri)):
        if facing_det(pos[tri[t]]) < 0:
            tri[t, [1, 2]] = tri[t, [2, 1]]
    return tri


def random_soup(seed, n_tri, size, z_range=(-0.9, 0.9), w_range=(0.5, 3.0), spread=10.0):
    """Independent triangles (random orientation) scattered over and around the window.

    Window positions are snap safe, z_ndc and w uniform per vertex; z_ndc outside [-1, 1]
    puts vertices behind the near plane (clipped) or beyond the far plane.
    """
    rng = np.random.default_rng(seed)
    W, H = size
    centre = rng.uniform(-4, [W + 4, H + 4], (n_tri, 1, 2))
    xy = (centre + rng.normal(0, spread, (n_tri, 3, 2))).reshape(-1, 2)
    z = rng.uniform(*z_range, 3 * n_tri)
    w = rng.uniform(*w_range, 3 * n_tri)
    pos = window_to_clip(snap_safe(rng, xy[:, 0]), snap_safe(rng, xy[:, 1]), z, w, size)
    return pos, np.arange(3 * n_tri, dtype=np.int32).reshape(n_tri, 3)


def random_fan(seed, n_tri, size, radius=(6.0, 30.0)):
    """A closed fan: a centre vertex and a ring of n_tri vertices, front facing, shared edges."""
    rng = np.random.default_rng(seed)
    W, H = size
    ang = np.sort(rng.uniform(0, 2 * np.pi, n_tri))
    r = rng.uniform(*radius, n_tri)
    cx, cy = rng.uniform(0.3, 0.7) * W, rng.uniform(0.3, 0.7) * H
    xw = np.concatenate([[cx], cx + r * np.cos(ang)])
    yw = np.concatenate([[cy], cy - r * np.sin(ang)])  # counter-clockwise with y up
    n = n_tri + 1
    pos = window_to_clip(
        snap_safe(rng, xw),
        snap_safe(rng, yw),
        rng.uniform(-0.9, 0.9, n),
        rng.uniform(0.5, 3.0, n),
        size,
    )
    ring = np.arange(1, n)
    tri = np.stack([np.zeros(n_tri, int), ring, np.roll(ring, -1)], 1)
    return pos, orient_front(pos, tri)


def quad_grid(seed, nx, ny, size, jitter=0.35, half_pixel=False):
    """nx x ny quads tiling the window exactly, each split along a random diagonal.

    Interior vertices are jittered by up to `jitter` cells; with half_pixel they lie on the
    half-pixel grid, so that many edges pass exactly through pixel centres.
    """
    rng = np.random.default_rng(seed)
    W, H = size
    gx, gy = np.meshgrid(np.linspace(0, W, nx + 1), np.linspace(0, H, ny + 1))
    inner = np.zeros(gx.shape, bool)
    inner[1:-1, 1:-1] = True
    gx = gx + inner * rng.uniform(-jitter, jitter, gx.shape) * W / nx
    gy = gy + inner * rng.uniform(-jitter, jitter, gy.shape) * H / ny
    if half_pixel:
        xw, yw = np.round(gx.ravel() * 2) / 2, np.round(gy.ravel() * 2) / 2
    else:
        xw, yw = snap_safe(rng, gx.ravel()), snap_safe(rng, gy.ravel())
    n = len(xw)
    pos = window_to_clip(xw, yw, rng.uniform(-0.9, 0.9, n), rng.uniform(0.5, 3.0, n), size)
    tri = []
    for j in range(ny):
        for i in range(nx):
            a, b = j * (nx + 1) + i, j * (nx + 1) + i + 1
            c, d = a + nx + 1, b + nx + 1
            tri += [[a, b, d], [a, d, c]] if rng.random() < 0.5 else [[a, b, c], [b, d, c]]
    return pos, orient_front(pos, tri)


def perspective(fov_y_deg, aspect, near, far) -> np.ndarray:
    """OpenGL projection matrix (camera looks down -z, clip = P @ eye)."""
    f = 1 / np.tan(np.radians(fov_y_deg) / 2)
    return np.array(
        [
            [f / aspect, 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )


def icosphere(subdivisions=1):
    """Unit icosphere: (V, 3) float64 vertices, (T, 3) outward counter-clockwise triangles."""
    t = (1 + 5**0.5) / 2
    v = [
        (-1, t, 0),
        (1, t, 0),
        (-1, -t, 0),
        (1, -t, 0),
        (0, -1, t),
        (0, 1, t),
        (0, -1, -t),
        (0, 1, -t),
        (t, 0, -1),
        (t, 0, 1),
        (-t, 0, -1),
        (-t, 0, 1),
    ]
    f = [
        (0, 11, 5),
        (0, 5, 1),
        (0, 1, 7),
        (0, 7, 10),
        (0, 10, 11),
        (1, 5, 9),
        (5, 11, 4),
        (11, 10, 2),
        (10, 7, 6),
        (7, 1, 8),
        (3, 9, 4),
        (3, 4, 2),
        (3, 2, 6),
        (3, 6, 8),
        (3, 8, 9),
        (4, 9, 5),
        (2, 4, 11),
        (6, 2, 10),
        (8, 6, 7),
        (9, 8, 1),
    ]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]

    def mid(cache, i, j):  # index of the (shared) midpoint of edge i-j, on the sphere
        key = (min(i, j), max(i, j))
        if key not in cache:
            m = verts[i] + verts[j]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    for _ in range(subdivisions):
        cache, faces = {}, []
        for a, b, c in f:
            ab, bc, ca = mid(cache, a, b), mid(cache, b, c), mid(cache, c, a)
            faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = faces
    return np.array(verts), np.array(f, np.int32)


def project(points, size, eye_z=3.0, fov_y=50.0, near=0.1, far=10.0, rotation=None):
    """(N, 3) object points -> (N, 4) float32 clip positions, camera on +z looking at the origin."""
    p = np.asarray(points, np.float64)
    if rotation is not None:
        p = p @ np.asarray(rotation).T
    eye = np.concatenate([p[:, :2], p[:, 2:] - eye_z, np.ones((len(p), 1))], 1)
    return (eye @ perspective(fov_y, size[0] / size[1], near, far).T).astype(np.float32)


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q
