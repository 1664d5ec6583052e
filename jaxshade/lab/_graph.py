"""The lab's graph: edits of a shader file's main graph, checked by the shader-file loader.

The page edits ``doc["shaders"][0]`` of a shader-file document (docs/shader-files.md):
nodes may come in any order and carry any distinct integer ``id`` (the page's own
numbering), ``inputs`` and ``outputs`` name those ids, ``null`` marks an unconnected
input, and ``"x-pos": [x, y]`` is the node's place on the canvas (``x-`` keys are
ignored by the loader, so a saved lab file is an ordinary shader file). `compile_graph`
sorts the nodes (inputs first), renumbers them to list positions, declares the
parameters the ``param`` nodes name (and drops declarations no node uses), and builds the
shader with `jaxshade.parse_shader`: the same op table, type rules and
messages as `jaxshade.load_shader`, so there is no second implementation of the ops. A
problem raises `GraphError` naming the page's node id.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Any

import jaxshade as js


__all__ = [
    "GraphError",
    "compile_graph",
    "drawable",
    "preview_documents",
    "selector_document",
    "vocabulary",
]

PREVIEW_MAX_INPUTS = 4
"""Input slots the page gives a variadic node (`construct` takes 1 to 16 in files)."""


class GraphError(js.JaxshadeError, ValueError):
    """An edited graph that does not build. `node` is the page's id of the node concerned
    (None when the problem is not one node's), `message` the loader's or DSL's words."""

    def __init__(self, message: str, node: int | None = None):
        super().__init__(message)
        self.message = message
        self.node = node


def vocabulary() -> dict:
    """Every op a graph may hold, read from the shader-file loader's op table (which
    is the compiler's: `jaxshade.shader_file_format`), with its input count range and
    the fields a node of that op carries; and the built-in names and vertex components.

    Returns ``{"ops": [{"op", "inputs": [lo, hi], "fields": [...], "group"}],
    "builtins": {name: components}, "components": {name: size}}``.
    """
    fmt = js.shader_file_format()
    ops = []
    for op, spec in fmt["ops"].items():
        lo, hi = spec["inputs"]
        fields = list(spec["fields"])
        if op == "param":
            fields = ["name"]
        if op in ("const", "param", "attribute", "builtin"):
            group = "input"
        elif op in ("construct", "extract", "overwrite", "interpolate", "pack", "unpack"):
            group = "vector"
        elif spec["step"] or op in ("equal", "not_equal", "logical_and", "logical_or",
                                           "logical_not", "ternary"):  # fmt: skip
            group = "compare"
        else:
            group = "math"
        ops.append({"op": op, "inputs": [lo, min(hi, PREVIEW_MAX_INPUTS)],
                    "fields": fields, "group": group})  # fmt: skip
    return {
        "ops": ops,
        "builtins": fmt["builtins"],
        "components": fmt["components"],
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
        canon = js.parameter_name(name)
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
        shader = js.parse_shader(json.dumps(doc))
    except js.ShaderFileError as e:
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
    base = _preview_base(file_doc)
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
        src = _pad4(ns, src, nf["size"])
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


def _preview_base(file_doc: dict) -> dict:
    """A copy of `file_doc` whose main shader (``shaders[0]``, which the caller edits to
    draw a node's value) is drawn without blending, onto a transparent background.

    One draw: the main shader alone, no scene (the caller draws it with `render`). A
    multi-pass scene: the passes that draw the main shader on the screen keep it (no
    blending, no antialiasing); the passes before them that fill textures (a shadow map)
    are kept as they are, those drawing the main shader into a texture with an unedited
    copy of it (appended to ``shaders``); other passes drawing on the screen are dropped,
    so the picture is the main pass's alone (`LoadedShader.render_scene` draws it).
    """
    d = copy.deepcopy(file_doc)
    sc = d.get("scene")
    main = d["shaders"][0]
    main["states"] = dict(main.get("states") or {})
    main["states"]["blending"] = ["one", "zero"]
    if not (isinstance(sc, dict) and "passes" in sc):
        d.pop("scene", None)
        d["shaders"] = [main]
        return d
    original = copy.deepcopy(file_doc["shaders"][0])
    passes = []
    for p in sc["passes"]:
        on_screen = p.get("target") is None
        if p.get("shader", 0) == 0 and on_screen:
            p = dict(p, blending=["one", "zero"], antialias=False)
        elif p.get("shader", 0) == 0:
            p = dict(p, shader=len(d["shaders"]))
        elif on_screen:
            continue
        passes.append(p)
    if any(p.get("shader", 0) == len(d["shaders"]) for p in passes):
        d["shaders"].append(original)
    sc["passes"] = passes
    sc["background"] = [0.0, 0.0, 0.0, 0.0]
    return d


def drawable(shader) -> list[int]:
    """The nodes (positions, in order) of `shader` a preview can draw: 1 to 4 components,
    not a constant (its value is its title; matrices have no picture)."""
    info = node_info(shader)
    return [k for k in sorted(info) if info[k]["stage"] != "const" and 1 <= info[k]["size"] <= 4]


def _pad4(ns: list, src: int, size: int) -> int:
    """Append to `ns` the nodes making node `src` (1 to 4 components) a float4: a scalar
    as (v, v, v, 1), 2 components as (x, y, 0, 1), 3 as (x, y, z, 1); return its id."""
    if size == 4:
        return src
    pad = {1: [1.0], 2: [0.0, 1.0], 3: [1.0]}[size]
    ns.append({"id": len(ns), "op": "const", "value": pad})
    comps = [0, 0, 0, 1] if size == 1 else [0, 1, 2, 3]
    ns.append({"id": len(ns), "op": "construct", "inputs": [src, len(ns) - 1],
               "components": comps})  # fmt: skip
    return len(ns) - 1


def _sum(ns: list, terms: list[int]) -> int:
    """Append a balanced tree of ``add`` nodes over `terms` (ids); return the root's id."""
    while len(terms) > 1:
        nxt = []
        for a, b in zip(terms[0::2], terms[1::2], strict=False):
            ns.append({"id": len(ns), "op": "add", "inputs": [a, b]})
            nxt.append(len(ns) - 1)
        if len(terms) % 2:
            nxt.append(terms[-1])
        terms = nxt
    return terms[0]


def selector_document(file_doc: dict, shader, nodes: list[int] | None = None
                      ) -> tuple[dict, list[int], str]:  # fmt: skip
    """ONE shader document that draws the value of any drawable node of `file_doc` as its
    colour, chosen by a scalar parameter (so every node's preview is one call of one
    compiled function, never a compile per node).

    The colour is ``sum_k [index == k] * value_k`` over the drawable nodes (1 to 4
    components, not constants: each padded to float4 as `preview_documents` does), the
    vertex-stage ones summed in the vertex stage and interpolated once, plus
    ``[index == -1] * (1, 1, 1, 1)``: the coverage. Exactly the node's value (x * 1 and
    0 + x are exact) wherever every node is finite; a NaN or infinity of ANY node leaks
    into every node's sum (0 * NaN is NaN), which `_preview.Scene` detects and then
    draws those nodes one by one (`preview_documents`).

    Returns (the document, the drawable nodes in order, the index parameter's name).
    """
    info = node_info(shader)
    d = _preview_base(file_doc)
    sh = d["shaders"][0]
    sh.pop("attributes", None)
    sh.pop("x-pending", None)
    ns = sh["nodes"]
    taken = {p["name"] for p in sh.get("parameters") or []}
    name = "lab_preview_index"
    while name in taken:
        name += "_"
    sh["parameters"] = list(sh.get("parameters") or []) + [
        {"name": name, "default": [-1.0], "shape": [], "integer": False, "bounds": None}
    ]
    ns.append({"id": len(ns), "op": "param", "name": name})
    index = len(ns) - 1
    kept = [k for k in drawable(shader) if nodes is None or k in nodes]
    vert, frag = [], []
    for j, k in enumerate([*kept, -1]):
        ns.append({"id": len(ns), "op": "const", "value": [float(j if k >= 0 else -1)]})
        ns.append({"id": len(ns), "op": "equal", "inputs": [index, len(ns) - 1]})
        sel = len(ns) - 1
        if k < 0:
            ns.append({"id": len(ns), "op": "const", "value": [1.0, 1.0, 1.0, 1.0]})
            val, stage = len(ns) - 1, "uniform"
        else:
            src = k
            if info[k]["stage"] == "vertex":
                ns.append({"id": len(ns), "op": "interpolate", "inputs": [k], "perspective": True})
                src = len(ns) - 1
            val, stage = _pad4(ns, src, info[k]["size"]), "fragment"
        ns.append({"id": len(ns), "op": "multiply", "inputs": [sel, val]})
        (vert if stage == "vertex" else frag).append(len(ns) - 1)
    out = _sum(ns, frag)
    if vert:
        v = _sum(ns, vert)
        ns.append({"id": len(ns), "op": "interpolate", "inputs": [v], "perspective": True})
        ns.append({"id": len(ns), "op": "add", "inputs": [out, len(ns) - 1]})
        out = len(ns) - 1
    sh["outputs"] = dict(sh["outputs"], color=out)
    return d, kept, name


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
