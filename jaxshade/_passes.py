"""Multi-pass rendering and render to texture, all inside one `jax.jit`.

    shadow = js.Pass(depth_shader, mesh, light_camera, target="shadow_map", size=(512, 512))
    lit = js.Pass(lit_shader, mesh, camera)            # samples "shadow_map" / "shadow_map.depth"
    img = js.render_passes([shadow, lit], size=(256, 256))

Each `Pass` is one draw with its own render states. Passes run in descending `priority`
(Minko's order), ties in list order. A pass with `target="name"` draws into an
off-screen colour + depth target (cleared to `clear` on first use) that later passes
sample as the textures `"name"` (RGBA) and `"name.depth"` (window depth, in every
channel). Several passes may draw into the same target: they depth-test against it. A
pass without a target draws to the screen. Everything is differentiable across passes.
Consecutive passes of one shader, size and states into fresh buffers (a scene seen from
several cameras, each into its own target) are drawn as one batch: the draw compiles
once for all of them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _checks
from ._cache import ensure_default_cache
from ._camera import Camera
from ._raster import check_size
from ._render import (
    _check_textures,
    _Draw,
    _program,
    _xp,
    check_params,
    check_rgba,
    check_transform,
    draw_into,
    mesh_inputs,
    mesh_topology,
)
from ._states import make_states
from ._tiered import TieredJit


@dataclass
class Pass:
    """One draw of a multi-pass effect. See the module docstring.

    **Arguments:** `shader`, `mesh`, `camera` (default `Camera.look_at()`), `target`
    (texture name, or None for the screen), `size` (W, H) of the target (default the
    screen size), `params`, `blending` (preset or (src, dst) factors), `depth_test`,
    `depth_write`, `culling` (default the shader's), `color_mask`, `priority` (higher runs
    first), `transform` (4, 4) local-to-world, `clear` RGBA the target is cleared to,
    `antialias`, `max_layers` (bound on overlapping fragments of draws that are peeled:
    kill, depth writes with blending, or a blend that is not affine in dst),
    `max_fragments` (fragment budget of a one-pass blended draw, counted in 4x4 blocks;
    default 64 per pixel of the target), `name`.
    """

    shader: Any
    mesh: Any
    camera: Camera | None = None
    target: str | None = None
    size: tuple[int, int] | None = None
    params: Mapping[str, Any] | None = None
    blending: Any = "opaque"
    depth_test: str = "less"
    depth_write: bool = True
    culling: str | None = None
    color_mask: tuple[bool, bool, bool, bool] = (True, True, True, True)
    priority: float = 0.0
    transform: Any = None
    clear: Any = (0.0, 0.0, 0.0, 1.0)
    antialias: bool | str = True
    max_layers: int = 64
    max_fragments: int | None = None
    name: str | None = None
    _index: int = field(default=0, repr=False)

    @property
    def label(self) -> str:
        return self.name or f"pass {self._index} ({type(self.shader).__name__})"


def order_passes(passes: Sequence[Pass]) -> list[Pass]:
    """Passes sorted by descending priority (stable), each labelled with its index."""
    for i, p in enumerate(passes):
        if not isinstance(p, Pass):
            raise TypeError(f"passes[{i}] must be a jaxshade.Pass, got {type(p).__name__}")
        p._index = i
    return sorted(passes, key=lambda p: -float(p.priority))


def _texture_sources(ordered: list[Pass], user: Mapping[str, Any]) -> list[dict[str, str]]:
    """For each pass, texture name -> "user" or "target"; raise on missing or cycles."""
    written_by: dict[str, Pass] = {}
    for p in ordered:
        if p.target is not None:
            written_by.setdefault(p.target, p)
    out, done = [], set()
    for p in ordered:
        sources = {}
        for tex in _program(p.shader).textures:
            base = texture_target(tex)
            if base in done:
                sources[tex] = "target"
            elif tex in user:
                sources[tex] = "user"
            elif base in written_by:
                w = written_by[base]
                raise ValueError(
                    f"{p.label} samples texture {tex!r}, written by {w.label}, which does not "
                    "run before it (a cycle, or the wrong priorities): give the writing pass "
                    "a higher priority"
                )
            else:
                targets = ", ".join(sorted(written_by)) or "none"
                raise ValueError(
                    f"{p.label} samples texture {tex!r}, which no earlier pass writes (targets: "
                    f"{targets}) and `textures` does not give"
                )
        out.append(sources)
        if p.target is not None:
            done.add(p.target)
    return out


def render_passes(
    passes: Sequence[Pass],
    size: tuple[int, int] = (256, 256),
    background=(0.0, 0.0, 0.0, 1.0),
    textures: Mapping[str, Any] | None = None,
    *,
    time=0.0,
    return_targets: bool = False,
):
    """Render a list of passes (one jit) and return the screen image (H, W, 4) float32.

    With `return_targets=True`, also return {target name: (colour (h, w, 4), depth (h, w))}.
    """
    ensure_default_cache()
    w_img, h_img = check_size(size)
    statics, dyn = _pass_inputs(passes, (w_img, h_img), textures)
    bg = check_rgba(background, "`background`")
    key = (tuple(statics), (w_img, h_img))
    t = _xp(time).asarray(time, np.float32)
    screen, targets, flags = _passes_jit(*key, dyn, bg, t)
    screen, targets = _checks.raise_for(key, (screen, targets), flags, (dyn, bg, t))
    return (screen, targets) if return_targets else screen


def _pass_inputs(passes: Sequence[Pass], size: tuple[int, int], textures) -> tuple[list, list]:
    """The passes, validated and in drawing order, as (statics, dyn): per pass, its static
    (program, target size, states, target, texture sources) and its dynamic (params,
    attributes, triangles, camera, user textures, transform, clear colour, topology)."""
    ordered = order_passes(passes)
    user = dict(textures or {})
    sources = _texture_sources(ordered, user)
    statics, dyn = [], []
    for p, src in zip(ordered, sources, strict=True):
        prog = _program(p.shader)
        culling = p.culling or getattr(p.shader, "culling", "back")
        st = make_states(p.blending, p.depth_test, p.depth_write, culling, p.color_mask,
                         p.antialias, p.max_layers, p.max_fragments)  # fmt: skip
        tsize = check_size(p.size) if p.size is not None else size
        if p.target is None and tsize != size:
            raise ValueError(f"{p.label} draws to the screen, so its size must be {size}")
        user_tex = {k: user[k] for k, v in src.items() if v == "user"}
        tex = _check_textures(tuple(user_tex), user_tex)
        attrs, tri = mesh_inputs(prog, p.mesh)
        cam = Camera.look_at() if p.camera is None else p.camera
        xf = check_transform(p.transform)
        clear = check_rgba(p.clear, f"{p.label}: `clear`")
        statics.append((prog, tsize, st, p.target, tuple(sorted(src.items()))))
        nbr = mesh_topology(p.mesh) if st.antialias != "off" else None
        dyn.append((check_params(prog, p.params), attrs, tri, cam, tex, xf, clear, nbr))
    return statics, dyn


def _as_texture(depth: jax.Array) -> jax.Array:
    d = depth[..., None]
    return jnp.concatenate([d, d, d, jnp.ones_like(d)], axis=-1)


def _passes_impl(statics, size, dyn, bg, time):
    """(screen (H, W, 4), {target: (colour, depth)}, flags (k,) bool): the passes drawn,
    and their budget checks (`jaxshade._checks`: outputs, not host callbacks, so that the
    program can be persistently cached; `render_passes` raises them)."""
    key = (statics, size)
    (screen, targets), flags = _checks.outputs_of(key, _draw_passes, *key, dyn, bg, time)
    return screen, targets, flags


def _draw_passes(statics, size, dyn, bg, time):
    w_img, h_img = size
    # A depth of None is a cleared buffer (`draw_into`: the first draw into it needs no
    # depth gather per fragment test).
    screen = (jnp.broadcast_to(bg, (h_img, w_img, 4)), None)
    targets: dict[str, tuple[jax.Array, jax.Array]] = {}
    for group in _groups(statics, dyn):
        prog, tsize, st, _, src = statics[group[0]]
        # The targets they sample: the same for every pass of a run (`_groups`).
        sampled = {}
        for name, kind in src:
            if kind == "target":
                col, dep = targets[texture_target(name)]
                sampled[name] = _as_texture(dep) if name.endswith(".depth") else col

        def draw_one(own, color, depth, prog=prog, tsize=tsize, st=st, sampled=sampled):
            params, attrs, tri, cam, tex, xf, nbr = own
            tex = {**tex, **sampled}
            return draw_into(_Draw(prog, tsize, st, params, attrs, tri, cam, tex, time, xf, nbr),
                             color, depth)  # fmt: skip

        # Per pass: its own inputs (all but `clear`) and its destination.
        owns = [(*dyn[i][:6], dyn[i][7]) for i in group]
        dests = [statics[i][3] for i in group]
        if len(group) == 1:
            target, clear = dests[0], dyn[group[0]][6]
            if target is None:
                color, depth = screen
            elif target in targets:
                color, depth = targets[target]
            else:
                color, depth = jnp.broadcast_to(clear, (tsize[1], tsize[0], 4)), None
            outs = [(target, draw_one(owns[0], color, depth))]
        else:  # each into a fresh buffer of its base colour: the background or `clear`
            bases = [bg if t is None else dyn[i][6] for t, i in zip(dests, group, strict=True)]
            outs = _draw_group(draw_one, tsize, dests, owns, bases)
        for target, out in outs:
            if target is None:
                screen = out
            else:
                targets[target] = out
    return screen[0], targets


def _groups(statics, dyn) -> list[list[int]]:
    """The passes (indices, in drawing order) in runs, each run drawn as one batch.

    A run is consecutive passes of one shader, size, render states and texture sources,
    each drawing into a buffer no pass has drawn into before (the screen or a new
    target), with inputs of the same structure, shapes and dtypes: the portal's scene
    from two cameras, a cube map's six faces. The whole run is one copy of the draw in
    the program (`_draw_group`), where each pass compiled its own (about 2 s an opaque
    draw at 512²). The passes of a run sample the same targets, all written before it:
    a texture is a "target" source only for the passes after the one that writes it
    (`_texture_sources`), and those do not draw into a fresh buffer; where an earlier
    pass of the run would sample it, that pass reads the user's texture ("user"), and
    the sources differ. Passes that both read a user's texture of a name a later pass
    writes read it alike, in any order.
    """
    runs: list[list[int]] = []
    batchable = False  # whether the last run began with a pass into a fresh buffer
    used: set = set()  # the buffers drawn into so far (None: the screen)
    for i, (_, _, _, target, _) in enumerate(statics):
        fresh = target not in used
        used.add(target)
        if runs and batchable and fresh and _same_draw(statics, dyn, runs[-1][0], i):
            runs[-1].append(i)
        else:
            runs.append([i])
            batchable = fresh
    return runs


def texture_target(name: str) -> str:
    """The render target a sampled texture name reads: "t" for "t" and "t.depth"."""
    return name[: -len(".depth")] if name.endswith(".depth") else name


def _same_draw(statics, dyn, i: int, j: int) -> bool:
    """Passes i and j: the same shader, size, states and texture sources, and inputs of
    the same structure, shapes and dtypes (so that they stack)."""
    if statics[i][:3] != statics[j][:3] or statics[i][4] != statics[j][4]:
        return False
    a, ta = jax.tree_util.tree_flatten(dyn[i])
    b, tb = jax.tree_util.tree_flatten(dyn[j])
    sig = lambda xs: [(np.shape(x), jnp.result_type(x)) for x in xs]
    return ta == tb and sig(a) == sig(b)


def _draw_group(draw_one, size, dests, owns, bases):
    """[(target, (colour (h, w, 4), depth (h, w)))] of several passes of one draw, drawing
    into `dests` with their own inputs `owns`, each into a fresh buffer of `size` (w, h)
    filled with its base colour (`bases`, (4,) each; see `_groups`): one `lax.map` of
    `draw_one(own inputs, colour, None)` over the stacked inputs. The draw's checks are
    collected inside the loop's body and raised pass by pass, as for passes drawn in turn."""
    w, h = size
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *zip(owns, bases, strict=True))
    messages: list[tuple[str, ...]] = []

    def one(own_base):
        own, base = own_base
        with _checks.collecting() as found:  # this body's own checks (see `_checks`)
            out = draw_one(own, jnp.broadcast_to(base, (h, w, 4)), None)
        flags, msgs = _checks.as_outputs(found)
        messages.append(msgs)
        return out, flags

    (colors, depths), flags = jax.lax.map(one, stacked)
    for n in range(len(dests)):
        for k, msg in enumerate(messages[-1]):
            colors = _checks.error_if(colors, flags[n, k], msg)
    return [(t, (colors[n], depths[n])) for n, t in enumerate(dests)]


_passes_jit = TieredJit(_passes_impl, (0, 1), state=_checks.MESSAGES)  # see `jaxshade._tiered`
