"""The shader compiler: a graph of nodes -> three JAX functions.

`compile_graph` freezes the graph into an SSA list (common subexpressions merged by
structural key, constants folded), then splits it by stage:

* uniform instructions depend only on parameters and built-in uniforms: computed once
  per draw (Minko's "resolve parametrized computation"), not per vertex or pixel;
* vertex instructions compute the clip position and the varyings, for ONE vertex;
* fragment instructions compute the colour and the kill tests, for ONE pixel.

The `Program` is static and hashable (its `key` is the structure); parameter values are
inputs, so a new value never retraces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from . import _lower
from ._dsl import CONST, FRAGMENT, UNIFORM, VERTEX, Node, _type_name
from ._errors import graph_error


@dataclass(frozen=True)
class Instr:
    """One SSA instruction: `out = op(args...)` with static `attrs`."""

    out: int
    op: str
    args: tuple[int, ...]
    attrs: tuple
    size: int
    stage: str  # "const" | "uniform" | "vertex" | "fragment"
    site: str = field(compare=False, default="")
    serial: int = field(compare=False, default=0)


@dataclass(frozen=True)
class ParamInfo:
    """A named parameter: default (flat float32 array), shape, integer flag, bounds."""

    name: str
    default: tuple[float, ...]
    shape: tuple[int, ...]
    integer: bool
    bounds: tuple | None

    @property
    def size(self) -> int:
        return len(self.default)

    def default_value(self):
        """The default as a Python float/int (size 1) or a tuple of floats."""
        if self.size == 1:
            return int(self.default[0]) if self.integer else float(self.default[0])
        return tuple(self.default)


@dataclass(frozen=True)
class Program:
    """A compiled shader graph. Hashable; equal programs share compiled JAX code."""

    instrs: tuple[Instr, ...]
    position: int
    color: int
    kills: tuple[int, ...]
    varyings: tuple[tuple[int, bool], ...]  # (vertex node id, perspective)
    params: tuple[ParamInfo, ...]
    attributes: tuple[tuple[str, int, float], ...]  # (component, size, pad)
    textures: tuple[str, ...]
    builtins: tuple[str, ...]

    @property
    def key(self) -> tuple:
        return (self.instrs, self.position, self.color, self.kills, self.varyings)

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other) -> bool:
        return isinstance(other, Program) and self.key == other.key

    @property
    def varying_size(self) -> int:
        return sum(self.instrs[i].size for i, _ in self.varyings)

    def stage_instrs(self, stage: str) -> list[Instr]:
        return [ins for ins in self.instrs if ins.stage == stage]

    def listing(self) -> str:
        """A readable listing of the compiled graph, stage by stage (for debugging)."""
        return format_listing(self)


# --------------------------------------------------------------------------------------
# Freezing: CSE, constant folding, stage assignment


_STAGE_OF = {CONST: "const", UNIFORM: "uniform", VERTEX: "vertex", FRAGMENT: "fragment"}


def _fold(node: Node, args: list[Node]) -> Node | None:
    """Evaluate `node` on the CPU when every argument is a constant."""
    if node.op in ("param", "attribute", "builtin", "sample_texture", "interpolate", "const"):
        return None
    if not args or any(a.op != "const" for a in args):
        return None
    # Evaluated eagerly even when the graph is first built inside a jax.jit trace.
    with jax.ensure_compile_time_eval():
        vals = [jnp.asarray(np.array(a.attrs, np.float32)) for a in args]
        out = _apply(node.op, vals, node.attrs, tau=jnp.float32(_lower.VERTEX_TAU))
        out = np.asarray(out, np.float32).reshape(-1)
    if not np.all(np.isfinite(out)):
        return None
    return Node("const", (), out.size, CONST, tuple(float(x) for x in out), node.site)


def _apply(op: str, vals, attrs, tau):
    if op in _lower.SIMPLE:
        return _lower.SIMPLE[op](*vals)
    if op in _lower.STEPS:
        return _lower.STEPS[op](*vals, tau)
    if op == "construct":
        return _lower._construct(vals, attrs)
    if op == "overwrite":
        return _lower._overwrite(vals, attrs)
    if op == "extract":
        return _lower.extract(vals[0], attrs[0])
    raise ValueError(f"no lowering for {op!r}")  # pragma: no cover - a jaxshade bug


def compile_graph(position: Node, color: Node, kills: tuple[Node, ...] = ()) -> Program:
    """Freeze the graph reachable from the outputs into a `Program`."""
    ids: dict[tuple, int] = {}
    instrs: list[Instr] = []
    memo: dict[int, tuple[int, Node]] = {}

    def visit(node: Node) -> tuple[int, Node]:
        hit = memo.get(id(node))
        if hit is not None:
            return hit
        arg_res = [visit(a) for a in node.args]
        canon = node
        if arg_res:
            canon = Node(node.op, tuple(n for _, n in arg_res), node.size, node.kind,
                         node.attrs, node.site)  # fmt: skip
        folded = _fold(canon, [n for _, n in arg_res])
        if folded is not None:
            canon = folded
        key = canon.key()
        if key not in ids:
            ids[key] = len(instrs)
            args = () if canon.op == "const" else tuple(i for i, _ in arg_res)
            instrs.append(
                Instr(
                    len(instrs),
                    canon.op,
                    args,
                    canon.attrs,
                    canon.size,
                    _STAGE_OF[canon.kind],
                    canon.site,
                    node.serial,
                )
            )
        res = (ids[key], canon)
        memo[id(node)] = res
        return res

    pos_id, _ = visit(position)
    col_id, _ = visit(color)
    kill_ids = tuple(visit(k)[0] for k in kills)
    return _finish(instrs, pos_id, col_id, kill_ids)


def _finish(instrs: list[Instr], pos_id: int, col_id: int, kill_ids: tuple[int, ...]):
    params: dict[str, ParamInfo] = {}
    attributes: dict[tuple, None] = {}
    textures: dict[str, None] = {}
    builtins: dict[str, None] = {}
    varyings: dict[int, bool] = {}
    # Parameters in declaration order (creation serial), everything else in SSA order.
    order = sorted(instrs, key=lambda i: (0, i.serial) if i.op == "param" else (1, i.out))
    for ins in order:
        if ins.op == "param":
            name, default, shape, integer, bounds = ins.attrs
            info = ParamInfo(name, default, shape, integer, bounds)
            old = params.get(name)
            if old is not None and (old.size != info.size or old.integer != info.integer):
                raise graph_error(
                    ins.site,
                    f"parameter {name!r} is declared twice with different types "
                    f"({_type_name(old.size)} and {_type_name(info.size)})",
                    "use one declaration",
                )
            params.setdefault(name, info)
        elif ins.op == "attribute":
            attributes[ins.attrs] = None
        elif ins.op == "sample_texture":
            textures[ins.attrs[0]] = None
        elif ins.op == "builtin":
            builtins[ins.attrs[0]] = None
        elif ins.op == "interpolate":
            varyings.setdefault(ins.args[0], ins.attrs[0])
    return Program(
        instrs=tuple(instrs),
        position=pos_id,
        color=col_id,
        kills=kill_ids,
        varyings=tuple(varyings.items()),
        params=tuple(params.values()),
        attributes=tuple(attributes),
        textures=tuple(textures),
        builtins=tuple(builtins),
    )


# --------------------------------------------------------------------------------------
# Evaluation


def _const(ins: Instr) -> jax.Array:
    return jnp.asarray(np.array(ins.attrs, np.float32))


def eval_uniforms(prog: Program, params: dict, builtins: dict) -> dict[int, jax.Array]:
    """Compute every constant and uniform instruction once (per draw).

    `params`: name -> flat (size,) float32 array; `builtins`: name -> flat array.
    Returns node id -> value.
    """
    env: dict[int, jax.Array] = {}
    for ins in prog.instrs:
        if ins.stage == "const":
            env[ins.out] = _const(ins)
        elif ins.stage == "uniform":
            if ins.op == "param":
                env[ins.out] = params[ins.attrs[0]]
            elif ins.op == "builtin":
                env[ins.out] = builtins[ins.attrs[0]]
            else:
                args = [env[a] for a in ins.args]
                env[ins.out] = _apply(ins.op, args, ins.attrs, jnp.float32(_lower.VERTEX_TAU))
    return env


def dependencies(prog: Program, roots, stage: str | None = None) -> list[int]:
    """Sorted indices of the instructions `roots` depend on, not looking through an
    `interpolate` into the vertex stage; with `stage`, only (and only through) that
    stage's instructions."""
    need: set[int] = set()
    stack = list(roots)
    while stack:
        i = stack.pop()
        if i in need:
            continue
        ins = prog.instrs[i]
        if stage is not None and ins.stage != stage:
            continue
        need.add(i)
        if ins.op != "interpolate":
            stack.extend(ins.args)
    return sorted(need)


def _needed(prog: Program, roots: tuple[int, ...], stage: str) -> list[Instr]:
    """Instructions of `stage` that `roots` depend on, in order."""
    return [prog.instrs[i] for i in dependencies(prog, roots, stage)]


def eval_vertex(prog: Program, uni: dict, attrs: dict, vertex_index: jax.Array):
    """Run the vertex stage for ONE vertex.

    `attrs`: component name -> (k,) float32 of this vertex; `vertex_index`: () int32.
    Returns (clip position (4,), varyings (sum of varying sizes,)) float32.
    """
    env = dict(uni)
    roots = (prog.position, *(i for i, _ in prog.varyings))
    for ins in _needed(prog, roots, "vertex"):
        if ins.op == "attribute":
            name, size, pad = ins.attrs
            a = attrs[name]
            if a.shape[0] < size:
                a = jnp.concatenate([a, jnp.full((size - a.shape[0],), pad, a.dtype)])
            env[ins.out] = a[:size]
        elif ins.op == "builtin":  # vertex_index
            env[ins.out] = vertex_index.astype(jnp.float32)[None]
        else:
            args = [env[a] for a in ins.args]
            env[ins.out] = _apply(ins.op, args, ins.attrs, jnp.float32(_lower.VERTEX_TAU))
    pos = _as4(env[prog.position])
    vary = [jnp.reshape(env[i], (-1,)) for i, _ in prog.varyings]
    vary = jnp.concatenate(vary) if vary else jnp.zeros((0,), jnp.float32)
    return pos, vary


def _as4(v: jax.Array) -> jax.Array:
    return jnp.broadcast_to(v, (4,)) if v.shape[0] == 1 else v


class FragmentContext:
    """Per-pixel inputs of the fragment stage, all functions of the pixel position `p`.

    Making every fragment input a function of `p` (NDC, (2,)) lets the evaluator take
    exact screen-space derivatives with forward-mode AD: mip selection and the width of
    the step surrogates use them.
    """

    def __init__(self, prog, uni, tri_clip, tri_vary, size, textures, hooks):
        self.prog, self.uni, self.tri_clip, self.tri_vary = prog, uni, tri_clip, tri_vary
        self.size, self.textures, self.hooks = size, textures, hooks
        offs, o = {}, 0
        for i, persp in prog.varyings:
            n = prog.instrs[i].size
            offs[i] = (o, n, persp)
            o += n
        self.offsets = offs
        w, h = size
        # d(NDC)/d(window pixel): X right, Y down.
        self.ndc_per_pixel = jnp.array([2.0 / w, -2.0 / h], jnp.float32)


_INF = float("inf")  # tau of the screen-derivative pass: a step op's exact derivative, 0


class _FragmentEval:
    """One pixel's fragment graph: values (`run`) and their screen derivatives (`dscreen`).

    The screen derivatives are forward-mode tangents of every value with respect to the
    window pixel position (two directions, X and Y), computed node by node from those of
    the node's arguments, once per node: the step surrogates' widths (fwidth of their
    argument) and the mip levels (the texture coordinates' footprint) read them. They are
    the derivatives of the exact graph, so a step op contributes its exact derivative
    (zero almost everywhere), not its surrogate's, as a GPU's dFdx sees a step.
    """

    def __init__(self, ctx: FragmentContext, p: jax.Array):
        self.ctx, self.p = ctx, p
        self.env = dict(ctx.uni)
        self._bary = None
        self._interp = None
        self._dbary = None
        self._d: dict[int, jax.Array] = {}

    def bary(self):
        if self._bary is None:
            self._bary = self.ctx.hooks["bary"](self.p, self.ctx.tri_clip)
        return self._bary

    def interpolated(self):
        """((K,), (K,)): every varying interpolated with the perspective-correct and with
        the window-linear barycentrics. Why all at once: the reverse pass then forms the
        varyings' cotangent (3, K) as one outer product per fragment, not one padded
        partial sum per varying and vertex (see `jaxshade._render._bary_jvp`)."""
        if self._interp is None:
            tv = self.ctx.tri_vary  # (3, K)
            # Left to right, as written (a reduction's order may differ between programs).
            self._interp = tuple(b[0] * tv[0] + b[1] * tv[1] + b[2] * tv[2] for b in self.bary())
        return self._interp

    def dbary(self):
        """((3, 2), (3, 2)): d(barycentrics)/d(window pixel), perspective and linear."""
        if self._dbary is None:
            ctx = self.ctx
            jac = jax.jacfwd(lambda q: ctx.hooks["bary"](q, ctx.tri_clip))(self.p)
            self._dbary = tuple(j * ctx.ndc_per_pixel for j in jac)
        return self._dbary

    def run(self, roots: tuple[int, ...]) -> dict[int, jax.Array]:
        ctx = self.ctx
        for ins in _needed(ctx.prog, roots, "fragment"):
            self.env[ins.out] = self._one(ins)
        return self.env

    def _one(self, ins: Instr) -> jax.Array:
        ctx = self.ctx
        if ins.op == "interpolate":
            o, n, persp = ctx.offsets[ins.args[0]]
            return self.interpolated()[0 if persp else 1][o : o + n]
        if ins.op == "builtin":
            return ctx.hooks[ins.attrs[0]](self.p, ctx.tri_clip, self.bary())
        if ins.op == "sample_texture":
            return self._texture(ins, self.env[ins.args[0]])
        args = [self.env[a] for a in ins.args]
        tau = jnp.float32(_lower.VERTEX_TAU)
        if ins.op in _lower.STEPS:  # fwidth of the step argument (stop-gradient)
            t = self._tangents(lambda *a: _lower.step_argument(ins.op, a), ins.args)
            tau = jax.lax.stop_gradient(jnp.abs(t[..., 0]) + jnp.abs(t[..., 1]))
        return _apply(ins.op, args, ins.attrs, tau)

    def _texture(self, ins: Instr, uv: jax.Array) -> jax.Array:
        name, filt, mip, wrap = ins.attrs
        uv_da = None
        if mip != "none":
            jac = self.dscreen(ins.args[0])  # (2, 2): [u, v] x [X, Y]
            uv_da = jnp.stack([jac[0, 0], jac[1, 0], jac[0, 1], jac[1, 1]])
        return self.ctx.hooks["texture"](name, uv, uv_da, filt, mip, wrap)

    def _tangents(self, f, nodes) -> jax.Array:
        """(out size, 2): the screen derivative of f(*values of `nodes`), pushed forward
        from the nodes' own screen derivatives (one jvp per direction)."""
        vals = tuple(self.env[a] for a in nodes)
        ds = tuple(self.dscreen(a) for a in nodes)
        cols = [jax.jvp(f, vals, tuple(d[..., k] for d in ds))[1] for k in range(2)]
        return jnp.stack(cols, axis=-1)

    def dscreen(self, node: int) -> jax.Array:
        """(size, 2) derivative of node `node` w.r.t. window pixels (X right, Y down)."""
        if node in self._d:
            return self._d[node]
        ctx = self.ctx
        ins = ctx.prog.instrs[node]
        if node in ctx.uni or ins.stage != "fragment":  # constant over the triangle
            d = jnp.zeros((ins.size, 2), jnp.float32)
        elif ins.op == "interpolate":
            o, n, persp = ctx.offsets[ins.args[0]]
            db = self.dbary()[0 if persp else 1]  # (3, 2)
            tv = ctx.tri_vary[:, o : o + n]  # (3, n)
            d = sum(tv[i][:, None] * db[i][None, :] for i in range(3))
        elif ins.op == "builtin":
            hook = ctx.hooks[ins.attrs[0]]
            bary = ctx.hooks["bary"]
            tc = ctx.tri_clip
            d = jax.jacfwd(lambda q: hook(q, tc, bary(q, tc)))(self.p) * ctx.ndc_per_pixel
        elif ins.op == "sample_texture":
            d = self._tangents(lambda uv: self._texture(ins, uv), ins.args)
        else:
            d = self._tangents(lambda *a: _apply(ins.op, list(a), ins.attrs, _INF), ins.args)
        d = jnp.reshape(d, (ins.size, 2))
        self._d[node] = d
        return d


def _cmin(v: jax.Array) -> jax.Array:
    out = v[0]
    for i in range(1, v.shape[0]):
        out = jnp.minimum(out, v[i])
    return out


def eval_fragment(ctx: FragmentContext, p: jax.Array):
    """Run the fragment stage for ONE pixel at NDC position `p` (2,).

    Returns (rgba (4,), alive () float32: 1 kept / 0 killed, with the step surrogate's
    derivative).
    """
    prog = ctx.prog
    ev = _FragmentEval(ctx, p)
    env = ev.run((prog.color, *prog.kills))
    col = env[prog.color]
    if col.shape[0] == 3:
        col = jnp.concatenate([col, jnp.ones((1,), col.dtype)])
    col = _as4(col)
    alive = jnp.float32(1.0)
    for k in prog.kills:
        t = ev._tangents(_cmin, (k,))  # (1, 2) or (2,): fwidth of the kill argument
        tau = jax.lax.stop_gradient(jnp.sum(jnp.abs(t)))
        alive = alive * _lower.step_ge(_cmin(env[k]), tau)
    return col, alive


# --------------------------------------------------------------------------------------
# Listing


def _fmt_instr(ins: Instr) -> str:
    t = _type_name(ins.size)
    if ins.op == "const":
        vals = ", ".join(f"{v:g}" for v in ins.attrs[:8]) + (", ..." if ins.size > 8 else "")
        rhs = f"const({vals})"
    elif ins.op == "param":
        name, default, _, integer, _ = ins.attrs
        kind = "int " if integer else ""
        d = ", ".join(f"{v:g}" for v in default[:6]) + (", ..." if len(default) > 6 else "")
        rhs = f"param {kind}{name!r} (default {d})"
    elif ins.op == "attribute":
        rhs = f"attribute {ins.attrs[0]}"
    elif ins.op == "builtin":
        rhs = f"builtin {ins.attrs[0]}"
    elif ins.op == "interpolate":
        rhs = f"interpolate(%{ins.args[0]}{'' if ins.attrs[0] else ', perspective=False'})"
    else:
        extra = ""
        if ins.op in ("extract", "overwrite", "construct"):
            extra = ", " + "".join("xyzw"[i] if i < 4 else f"[{i}]" for i in ins.attrs[0])
        elif ins.op == "sample_texture":
            extra = ", " + ", ".join(repr(a) for a in ins.attrs)
        rhs = f"{ins.op}({', '.join(f'%{a}' for a in ins.args)}{extra})"
    return f"  %{ins.out:<3} {t:<9} = {rhs}"


def format_listing(prog: Program) -> str:
    out = []
    titles = {
        "const": "constants (folded at compile time)",
        "uniform": "uniform stage (once per draw)",
        "vertex": "vertex stage (per vertex)",
        "fragment": "fragment stage (per pixel)",
    }
    for stage in ("const", "uniform", "vertex", "fragment"):
        lines = [_fmt_instr(i) for i in prog.instrs if i.stage == stage]
        out.append(f"{titles[stage]}: {len(lines)} instruction(s)")
        out.extend(lines)
    out.append("outputs:")
    out.append(f"  position = %{prog.position}")
    for i, persp in prog.varyings:
        out.append(f"  varying  = %{i}{'' if persp else ' (window-linear)'}")
    out.append(f"  color    = %{prog.color}")
    for k in prog.kills:
        out.append(f"  kill if  %{k} < 0")
    return "\n".join(out)
