"""The lab's graph: edits of a shader file's main graph, checked by the shader-file loader.

The page edits ``doc["shaders"][0]`` of a shader-file document (docs/shader-files.md):
nodes may come in any order and carry any distinct integer ``id`` (the page's own
numbering), ``inputs`` and ``outputs`` name those ids, ``null`` marks an unconnected
input, and ``"x-pos": [x, y]`` is the node's place on the canvas (``x-`` keys are
ignored by the loader, so a saved lab file is an ordinary shader file). `compile_graph`
sorts the nodes (inputs first), renumbers them to list positions, declares the
parameters the ``param`` nodes name (and drops declarations no node uses), and builds the
shader with `jaxshade._shaderfile.parse_shader`: the same op table, type rules and
messages as `jaxshade.load_shader`, so there is no second implementation of the ops. A
problem raises `GraphError` naming the page's node id.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Any

from .. import _ops, _shaderfile
from .._errors import JaxshadeError


__all__ = ["GraphError", "compile_graph", "preview_documents", "vocabulary"]

PREVIEW_MAX_INPUTS = 4
"""Input slots the page gives a variadic node (`construct` takes 1 to 16 in files)."""


class GraphError(JaxshadeError, ValueError):
    """An edited graph that does not build. `node` is the page's id of the node concerned
    (None when the problem is not one node's), `message` the loader's or DSL's words."""

    def __init__(self, message: str, node: int | None = None):
        super().__init__(message)
        self.message = message
        self.node = node


def vocabulary() -> dict:
    """Every op a graph may hold, read from the shader-file loader's op table (which
    is the compiler's: `jaxshade._shaderfile.OPS`), with its input count range and the
    fields a node of that op carries; and the built-in names and vertex components.

    Returns ``{"ops": [{"op", "inputs": [lo, hi], "fields": [...], "group"}],
    "builtins": {name: components}, "components": {name: size}}``.
    """
    ops = []
    for op in _shaderfile.OPS:
        lo, hi = _shaderfile._ARITY[op]
        fields = [k for k in _shaderfile._NODE_KEYS.get(op, ("inputs",)) if k != "inputs"]
        if op == "param":
            fields = ["name"]
        if op in ("const", "param", "attribute", "builtin"):
            group = "input"
        elif op in ("construct", "extract", "overwrite", "interpolate", "pack", "unpack"):
            group = "vector"
        elif op in _ops.STEP_OPS or op in ("equal", "not_equal", "logical_and", "logical_or",
                                           "logical_not", "ternary"):  # fmt: skip
            group = "compare"
        else:
            group = "math"
        ops.append({"op": op, "inputs": [lo, min(hi, PREVIEW_MAX_INPUTS)],
                    "fields": fields, "group": group})  # fmt: skip
    return {
        "ops": ops,
        "builtins": dict(_shaderfile._BUILTIN_SIZES),
        "components": dict(_ops.COMPONENT_SIZES),
        "outputs": ["position", "color"],
    }


_PATH = re.compile(r"shaders\[0\]\.nodes\[(\d+)\]")
_NODE_REF = re.compile(r"\bnode (\d+)\b")


def _int_id(v, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise GraphError(f"{what}: expected an integer node id, got {v!r}")
    return v


def _by_id(nodes: list) -> dict[int, dict]:
    """{page id: node} of the page's node list, in its order; a node without an id gets
    its position, written back into it so that every later step reads the same id."""
    by_id: dict[int, dict] = {}
    for k, nd in enumerate(nodes):
        if not isinstance(nd, dict):
            raise GraphError(f"nodes[{k}]: expected an object, got {type(nd).__name__}")
        i = _int_id(nd.get("id", k), f"nodes[{k}].id")
        if i in by_id:
            raise GraphError(f"node {i}: two nodes have this id", i)
        nd["id"] = i
        by_id[i] = nd
    return by_id


def _sorted_nodes(by_id: dict[int, dict]) -> tuple[list[dict], dict[int, int]]:
    """The nodes of `by_id` in an order where inputs come first (stable: the given order
    where it allows), and {page id: position}."""
    order: list[int] = []
    state: dict[int, int] = {}  # 1: on the stack, 2: placed
    for root in by_id:
        if state.get(root):
            continue
        stack = [(root, 0)]
        state[root] = 1
        while stack:
            i, j = stack[-1]
            ins = by_id[i].get("inputs") or []
            if not isinstance(ins, list):
                raise GraphError(f"node {i}: inputs must be a list", i)
            if j < len(ins):
                stack[-1] = (i, j + 1)
                a = ins[j]
                a = _int_id(a, f"node {i}: input {j + 1}")
                if a not in by_id:
                    raise GraphError(f"node {i}: input {j + 1} names node {a}, which does "
                                     "not exist", i)  # fmt: skip
                if state.get(a) == 1:
                    raise GraphError(f"node {i}: this connection makes a cycle (a node's "
                                     "value would depend on itself)", i)  # fmt: skip
                if not state.get(a):
                    state[a] = 1
                    stack.append((a, 0))
            else:
                state[i] = 2
                order.append(i)
                stack.pop()
    pos = {i: k for k, i in enumerate(order)}
    return [by_id[i] for i in order], pos


def _split_pending(ids: dict[int, dict]) -> tuple[dict[int, dict], list]:
    """({id: node} of the nodes whose inputs are all connected, through every node
    before them; the list of the rest)."""
    bad = {i for i, nd in ids.items() if None in (nd.get("inputs") or [])}
    changed = True
    while changed:
        changed = False
        for i, nd in ids.items():
            if i not in bad and any(a in bad for a in nd.get("inputs") or []):
                bad.add(i)
                changed = True
    return {i: nd for i, nd in ids.items() if i not in bad}, [
        nd for i, nd in ids.items() if i in bad
    ]


def compile_graph(doc: Any) -> tuple[dict, Any, dict[int, int]]:
    """Build the edited document `doc` (a dict, see the module docstring).

    Returns ``(file_doc, shader, ids)``: `file_doc` the document as a valid shader file
    (nodes in SSA order, ``id`` = position, parameters declared), `shader` the
    `LoadedShader` built from it by the loader, `ids` {position: the page's id}.

    Raises:
        GraphError: the graph does not build; `.node` names the page's node id when the
            problem is one node's (an unconnected input, a cycle, a component mismatch,
            a vertex value used in the fragment stage without ``interpolate``...).
    """
    if not isinstance(doc, dict) or not isinstance(doc.get("shaders"), list) or not doc["shaders"]:
        raise GraphError("the graph must be a shader-file document with a 'shaders' list")
    doc = copy.deepcopy(doc)
    sh = doc["shaders"][0]
    if not isinstance(sh, dict) or not isinstance(sh.get("nodes"), list) or not sh["nodes"]:
        raise GraphError("shaders[0] needs a non-empty 'nodes' list")
    complete, pending = _split_pending(_by_id(sh["nodes"] + list(sh.get("x-pending") or [])))
    nodes, pos = _sorted_nodes(complete)
    back = {k: i for i, k in pos.items()}
    for k, nd in enumerate(nodes):
        if "inputs" in nd:
            nd["inputs"] = [pos[a] for a in nd["inputs"]]
        nd["id"] = k
    # Nodes with an unconnected input (upstream) wait in "x-pending" (ignored by the
    # loader), numbered after the others; their inputs keep None where unconnected.
    for k, nd in enumerate(pending, start=len(nodes)):
        pos[nd["id"]] = k
        back[k] = nd["id"]
    for nd in pending:
        nd["inputs"] = [None if a is None else pos.get(a) for a in nd.get("inputs") or []]
        nd["id"] = pos[nd["id"]]
    sh.pop("x-pending", None)
    if pending:
        sh["x-pending"] = pending
    outs = sh.get("outputs")
    if not isinstance(outs, dict):
        raise GraphError("shaders[0] needs 'outputs'")
    for key in ("position", "color"):
        v = outs.get(key)
        if v is None:
            raise GraphError(f"the output {key!r} is not connected")
        v = _int_id(v, f"outputs.{key}")
        if v not in pos:
            raise GraphError(f"the output {key!r} names node {v}, which does not exist")
        if pos[v] >= len(nodes):
            raise GraphError(f"node {v} feeds the output {key!r} but has an unconnected input "
                             "(it or a node before it)", v)  # fmt: skip
        outs[key] = pos[v]
    outs["kills"] = [pos[_int_id(k, "outputs.kills")] for k in outs.get("kills") or []
                     if k is not None and pos.get(k, len(nodes)) < len(nodes)]  # fmt: skip
    # Parameters: keep the declarations of the names param nodes use (in their order),
    # declare new names from the node's "x-default" (else a scalar 0).
    declared = {p.get("name"): p for p in sh.get("parameters") or [] if isinstance(p, dict)}
    params: list[dict] = []
    seen: set = set()
    for nd in nodes:
        if nd.get("op") != "param":
            continue
        name = nd.get("name")
        if not isinstance(name, str) or not name.strip():
            raise GraphError(f"node {back[nd['id']]}: a parameter needs a name", back[nd["id"]])
        canon = _ops.canonical_name(name)
        nd["name"] = canon
        if canon in seen:
            continue
        seen.add(canon)
        if canon in declared:
            params.append(declared[canon])
        else:
            dflt = nd.get("x-default", [0.0])
            dflt = dflt if isinstance(dflt, list) else [dflt]
            shape = [] if len(dflt) == 1 else [len(dflt)]
            params.append({"name": canon, "default": dflt, "shape": shape, "integer": False,
                           "bounds": None})  # fmt: skip
    params.sort(key=lambda p: list(declared).index(p["name"]) if p["name"] in declared else 1e9)
    sh["parameters"] = params
    sh["nodes"] = nodes
    sh.pop("attributes", None)
    sh.pop("textures", None)
    names = {p["name"] for s in doc["shaders"] for p in (s.get("parameters") or [])}
    scene = doc.get("scene")
    if isinstance(scene, dict):
        if isinstance(scene.get("params"), dict):
            scene["params"] = {k: v for k, v in scene["params"].items() if k in names}
        for p in scene.get("passes") or []:
            if isinstance(p, dict) and isinstance(p.get("params"), dict):
                p["params"] = {k: v for k, v in p["params"].items() if k in names}
    try:
        shader = _shaderfile.parse_shader(json.dumps(doc))
    except _shaderfile.ShaderFileError as e:
        raise _located(str(e), back) from None
    prog = shader.program
    sh["attributes"] = [{"component": c, "size": s, "pad": float(p)} for c, s, p in prog.attributes]
    sh["textures"] = list(prog.textures)
    return doc, shader, back


def _located(msg: str, back: dict[int, int]) -> GraphError:
    """The loader's message with node positions turned back into the page's ids."""
    m = _PATH.search(msg)
    node = back.get(int(m.group(1))) if m else None
    text = _PATH.sub(lambda g: f"node {back.get(int(g.group(1)), g.group(1))}", msg)
    text = _NODE_REF.sub(lambda g: f"node {back.get(int(g.group(1)), g.group(1))}", text)
    text = text.replace("shaders[0].", "")
    return GraphError(text, node)


def node_info(shader) -> dict[int, dict]:
    """{position: {"size", "stage"}} of every node of `shader`'s program."""
    return {ins.out: {"size": ins.size, "stage": ins.stage} for ins in shader.program.instrs}


def _instrs(shader):
    prog = shader.program
    return getattr(prog, "instrs", None) or getattr(prog, "instructions", ())


def preview_documents(file_doc: dict, shader, nodes: list[int]) -> tuple[list[dict], list[int]]:
    """Shader documents that draw the values of nodes `nodes` (positions in `file_doc`)
    as their colour, and a last one drawing 1 wherever a fragment is kept (the coverage).

    A node of 1 to 4 components is drawn as float4 (value, then 0s, alpha 1 for fewer
    than 4); a vertex-stage node is interpolated first. Constants and matrices cannot be
    drawn (the page shows a constant's value as text); they are left out.

    Returns (documents, the nodes drawn, in order).
    """
    info = node_info(shader)
    out, kept = [], []
    base = copy.deepcopy(file_doc)
    base.pop("scene", None)
    base["shaders"] = [base["shaders"][0]]
    base["shaders"][0]["states"] = dict(base["shaders"][0].get("states") or {})
    base["shaders"][0]["states"]["blending"] = ["one", "zero"]
    for k in nodes:
        nf = info.get(k)
        if nf is None or nf["stage"] == "const" or not 1 <= nf["size"] <= 4:
            continue
        d = copy.deepcopy(base)
        sh = d["shaders"][0]
        ns = sh["nodes"]
        src = k
        if nf["stage"] == "vertex":
            ns.append({"id": len(ns), "op": "interpolate", "inputs": [src], "perspective": True})
            src = len(ns) - 1
        s = nf["size"]
        if s < 4:
            pad = {1: [1.0], 2: [0.0, 1.0], 3: [1.0]}[s]
            ns.append({"id": len(ns), "op": "const", "value": pad})
            comps = [0, 0, 0, 1] if s == 1 else [0, 1, 2, 3]
            ns.append({"id": len(ns), "op": "construct", "inputs": [src, len(ns) - 1],
                       "components": comps})  # fmt: skip
            src = len(ns) - 1
        sh["outputs"] = dict(sh["outputs"], color=src)
        sh.pop("attributes", None)
        out.append(d)
        kept.append(k)
    cov = copy.deepcopy(base)
    ns = cov["shaders"][0]["nodes"]
    ns.append({"id": len(ns), "op": "const", "value": [1.0, 1.0, 1.0, 1.0]})
    cov["shaders"][0]["outputs"] = dict(cov["shaders"][0]["outputs"], color=len(ns) - 1)
    out.append(cov)
    return out, kept


def live_key(prog) -> tuple:
    """A key of what `prog` draws: its instructions that reach an output (position,
    colour, kills), renumbered in order, so nodes feeding nothing do not change it."""
    live: set[int] = set()
    stack = [prog.position, prog.color, *prog.kills]
    by_out = {ins.out: ins for ins in prog.instrs}
    while stack:
        i = stack.pop()
        if i in live:
            continue
        live.add(i)
        stack.extend(by_out[i].args)
    order = [ins for ins in prog.instrs if ins.out in live]
    new = {ins.out: k for k, ins in enumerate(order)}
    body = tuple((ins.op, tuple(new[a] for a in ins.args), ins.attrs, ins.size, ins.stage)
                 for ins in order)  # fmt: skip
    outs = (new[prog.position], new[prog.color], tuple(new[k] for k in prog.kills))
    return body, outs, tuple((new[i], p) for i, p in prog.varyings if i in new)
