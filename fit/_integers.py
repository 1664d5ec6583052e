"""Integer parameters: searched discretely, then frozen for the continuous solve.

An integer parameter (`ParamInfo.integer`, e.g. cel shading's `levels`) is a float
uniform to the shader, so a solver can treat it as continuous ("relaxed"); its image is
only meaningful at integral values. With `integer_search="auto"`, `fit` runs
`_integer_phase`:

1. a relaxed solve, each integer a continuous value in its bounds, solved with the
   others (the step-like ops it feeds have surrogate derivatives). With a pyramid, on
   its coarse levels only, every one ending as a coarse level does (a relaxed solution
   only has to bring the integer search near); without one, at full size;
2. a local search (`_search_integer` with `near`) at the last level of the relaxed
   solve: each integer in turn (`_freeze_integers`) is set to the candidates within
   `_WINDOW` = 2 of its rounded relaxed value, the window widened by 2 towards the best
   while the best lies on its edge (past `_MAX_CANDIDATES` = 64 candidates, searched
   globally), scored on that level's filtered images; the best is frozen;
3. the continuous solve at full size with the integers frozen, then a scan there of
   every candidate in the bounds (coarse to fine beyond 64 candidates), and, if it
   moves an integer, one more solve;
4. only when that fit converged above its success floor (`fit._result`; stuck in a
   local minimum: 12 cel bands for 4, the light direction traded against them): the
   retries of `_retry_integers`, each integer at a half, a third and its neighbours
   (`_retry_values`), the continuous values solved again through the pyramid; the
   best kept (BENCHMARKS.md, "Defaults that work": a scan at the stuck solution does
   not point at the right count, since the continuous values are wrong for it), then,
   still above the floor, polished (`polish`: one more full-size solve from fresh
   damping, which every fit still above its floor gets, with or without integers).

The local search only picks where the full-size solve starts; the last scan, at the
solved values, is the global one. Cost: one render per candidate scored (up to 5 at
first, more if the window widens; then every candidate) and up to three solves, and
for a stuck fit up to `RETRIES` solves through the pyramid per integer. The
result's integers are always integral. The search is global in the integers at the
solved values but local in the continuous values. Measurements behind these choices:
BENCHMARKS.md, "Fits side by side".

Frozen integers live in the bounds `Transform` (`Transform.freeze`): their components
of z stay in the vector (and in the Jacobian, as zero columns), fixed at the value.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from ._params import Transform


if TYPE_CHECKING:
    from ._solve import _Session, _Start


_MAX_CANDIDATES = 64  # above this many, an integer is scanned coarse to fine
_WINDOW = 2  # the local integer search: the rounded relaxed value +- this, widened by it


def _candidates(lo: float, hi: float) -> np.ndarray:
    return np.arange(math.ceil(lo), math.floor(hi) + 1, dtype=np.float64)


def _search_integer(sess: _Session, z, tf, name, lo, hi, size=None, near=None) -> float:
    """The best integer value of `name` in [lo, hi] at z. Global (`near` None): every
    candidate, or coarse to fine (64 spread candidates, then the neighbourhood of the
    best) when there are more; ties: the smallest. Local (`near`, a value in [lo, hi]):
    the candidates within `_WINDOW` of `near` rounded (c), the window then widened by
    `_WINDOW` towards the best while the best lies on its edge (inside the bounds), and
    searched globally once it holds more than `_MAX_CANDIDATES`; ties: the nearest to
    c, then the smallest. No candidate is rendered twice."""
    losses: dict[float, float] = {}
    cand = _candidates(lo, hi)
    first, last = cand[0], cand[-1]
    c = first if near is None else float(np.clip(np.round(near), first, last))

    def score(values: np.ndarray) -> float:
        """Render the `values` not scored yet; the best of all scored so far."""
        new = np.array([v for v in values if v not in losses])
        scored = _finite(sess.scan(z, tf, name, new, size))
        losses.update(zip(new.tolist(), scored.tolist(), strict=True))
        return min(losses, key=lambda v: (losses[v], abs(v - c), v))

    if near is not None:
        a, b = max(first, c - _WINDOW), min(last, c + _WINDOW)
        best = score(cand[(cand >= a) & (cand <= b)])
        while (best == a and a > first) or (best == b and b < last):
            a, b = (max(first, a - _WINDOW), b) if best == a else (a, min(last, b + _WINDOW))
            if b - a + 1 > _MAX_CANDIDATES:
                near = None  # a long walk: the global search costs less
                break
            best = score(cand[(cand >= a) & (cand <= b)])
    if near is None:
        if len(cand) > _MAX_CANDIDATES:
            stride = math.ceil(len(cand) / _MAX_CANDIDATES)
            best = score(cand[::stride])
            cand = cand[(cand >= best - stride) & (cand <= best + stride)]
        best = score(cand)
    if math.isfinite(losses[best]):  # a point of the fit: in the history
        sess.log(losses[best], size, z, tf, f"integer search ({name})", frozen=(name, best))
    return best


def _finite(x: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(x), x, np.inf)


def _integer_phase(sess: _Session, z, tf, ints, bnds, sizes, start: _Start | None = None):
    """Relaxed solve, scans, final solve (steps 1-3 of the module docstring).
    Returns (z, tf, solved)."""
    # With a pyramid, on the coarse levels only, each ending early; else at full size.
    rough = len(sizes) > 1
    rsizes = sizes[:-1] if rough else sizes
    relaxed = sess.solve(z, tf, rsizes, "relaxed integers, ", rough=rough, start=start)
    if relaxed.nonfinite:
        return relaxed.z, tf, relaxed
    z = relaxed.z
    # Scored where the relaxed values were solved: at full size, band edges a little out
    # of place favour finer quantisations (more, closer edges) over the right one. Near
    # the relaxed values: this only picks the start of the next solve; the scan after it,
    # over every candidate, is the global one.
    tf = _freeze_integers(sess, z, tf, ints, bnds, rsizes[-1], local=True)
    solved = sess.solve(z, tf, [sess.full], "integers fixed, ")
    if solved.nonfinite:
        return solved.z, tf, solved
    tf2 = _freeze_integers(sess, solved.z, tf, ints, bnds)
    if not np.array_equal(np.asarray(tf2.value), np.asarray(tf.value)):
        solved = sess.solve(solved.z, tf2, [sess.full], "after an integer rescan, ")
        tf = tf2
    if solved.ok and _full_loss(sess, solved, tf) > sess.floor:
        return _retry_integers(sess, solved, tf, ints, bnds, sizes)
    return solved.z, tf, solved


RETRIES = 6
"""A fit stuck above its success floor retries each integer at up to this many other
values (`_retry_values`)."""


def _full_loss(sess: _Session, solved, tf) -> float:
    """The loss at `solved.z` at full size (`_Session.full_loss`, when the solve did not
    know it; then `solved.loss` holds it, so the end check reuses it)."""
    if solved.loss is None:
        solved.loss = sess.full_loss(solved.z, tf)
    return solved.loss


def polish(sess: _Session, solved, tf):
    """`solved`, or one more solve at full size from it, started afresh (for
    Levenberg-Marquardt: its damping reset), when `solved` converged above the success
    floor and that solve lowers its loss.

    Why: near the answer the exact image's loss moves in pixel flips, and a solver that
    stalled there (the right band count, thickness 0.2% off, 1.3-1.5x the floor) can
    take the step again from fresh damping; it then reaches the floor. Without this
    step such a fit is reported stuck or not depending on round-off (which pixels
    flip first). A fit at the floor gets no extra solve; the full-size loss compared
    is the one `fit`'s end check reads (`_full_loss` keeps it in `solved.loss`)."""
    if not solved.ok or _full_loss(sess, solved, tf) <= sess.floor:
        return solved
    again = sess.solve(solved.z, tf, [sess.full], "polishing, ")
    if again.ok and _full_loss(sess, again, tf) < _full_loss(sess, solved, tf):
        return again
    return solved


def _retry_values(current: float, lo: float, hi: float) -> list[float]:
    """The values a stuck integer retries, in order: a half and a third of `current`
    (a count of repeating structure, such as cel bands, found at a multiple of the right
    one fits its edges with the continuous values traded against them: 12 bands for 4),
    then its neighbours 1 and 2 away; rounded, within [lo, hi], without `current` or
    repeats."""
    out: list[float] = []
    for v in (current / 2, current / 3, current - 1, current + 1, current - 2, current + 2):
        v = float(np.round(v))
        if math.ceil(lo) <= v <= math.floor(hi) and v != current and v not in out:
            out.append(v)
    return out


def _retry_integers(sess: _Session, solved, tf, ints, bnds, sizes):
    """Step 4, only for a fit that converged above `sess.floor` (stuck: a band count that
    fits with the light direction traded against it): for each integer in turn, the
    values `_retry_values` gives (up to `RETRIES`), each frozen and the continuous
    values solved again from the solved ones through the pyramid `sizes` (coarse levels
    let them move far); the solution of least full-size loss is kept (the first one at
    the floor ends the retries) and, still above the floor, solved once more at full
    size from there; then every integer is scanned again at it and, if that moves one,
    solved once more. When none reaches the floor, the kept solve's status
    lists the values tried. Returns (z, tf, solved)."""
    best_loss, best = _full_loss(sess, solved, tf), (solved.z, tf, solved)
    slices = sess.packing.slices()
    tried: list[str] = []
    for n in ints:
        z0, tf0 = best[0], best[1]
        current = float(np.asarray(tf0.value)[slices[n]][0])
        for c in _retry_values(current, *bnds[n])[:RETRIES]:
            tried.append(f"{n}={c:g}")
            tf_c = tf0.freeze(slices[n], float(c))
            s = sess.solve(z0, tf_c, sizes, f"retrying {n}={c:g}, ")
            if s.nonfinite or not s.ok:
                continue
            loss = _full_loss(sess, s, tf_c)
            if loss < best_loss:
                best_loss, best = loss, (s.z, tf_c, s)
            if best_loss <= sess.floor:
                break
        if best_loss <= sess.floor:
            break
    z, tf, solved = best
    solved = polish(sess, solved, tf)
    z, best_loss = solved.z, _full_loss(sess, solved, tf)
    tf2 = _freeze_integers(sess, z, tf, ints, bnds)
    if not np.array_equal(np.asarray(tf2.value), np.asarray(tf.value)):
        again = sess.solve(z, tf2, [sess.full], "after an integer rescan, ")
        if again.ok and _full_loss(sess, again, tf2) < best_loss:
            z, tf, solved, best_loss = again.z, tf2, again, _full_loss(sess, again, tf2)
    if best_loss > sess.floor and tried:
        solved.status += f"; retried {', '.join(tried)}: none reached the floor"
    return z, tf, solved


def _freeze_integers(
    sess: _Session, z, tf, ints, bnds, size=None, local: bool = False
) -> Transform:
    """Search each integer in turn at z (others frozen at their current rounding), at
    pyramid level `size` (full size: None): over every candidate, or (`local`) near its
    current value (`_search_integer`)."""
    slices = sess.packing.slices()
    current = sess.packing.from_z(jnp.asarray(z), tf)
    near = {}
    for n in ints:  # start from the current values rounded to the integers in the bounds
        lo, hi = bnds[n]
        near[n] = float(np.clip(np.round(np.asarray(current[n])[0]), math.ceil(lo), math.floor(hi)))
        tf = tf.freeze(slices[n], near[n])
    for n in ints:
        at = near[n] if local else None
        tf = tf.freeze(slices[n], _search_integer(sess, z, tf, n, *bnds[n], size=size, near=at))
    return tf
