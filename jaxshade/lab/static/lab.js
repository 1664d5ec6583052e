// jaxshade lab: the page. The graph is the server's shader-file document; every edit posts
// the whole graph (POST /api/graph) and the server rebuilds it through jaxshade's shader-file
// loader, so there is no op logic here beyond the node shapes read from /api/vocabulary.
"use strict";
(function () {
  const S = {
    graph: null,        // the server's last answer: {version, doc, info, params, ...}
    base: null,         // a copy of graph.doc the page edits (parameters, scene)
    values: {},         // {param: [numbers]}: the panel's values
    history: [], hpos: -1,
    previews: new Set(),// page ids (= node positions) whose value is shown
    busy: 0, building: false, error: null, renders: 0, lastRender: null,
    vocab: null, fitTimer: null,
  };
  window.lab = S;
  const $ = (id) => document.getElementById(id);

  function status(msg, isError) {
    const el = $("status");
    el.textContent = msg || "";
    el.className = isError ? "error" : "";
  }

  async function call(method, url, body, raw) {
    S.busy++;
    try {
      const opt = { method, credentials: "same-origin", headers: {} };
      if (body !== undefined) {
        if (raw) opt.body = body;
        else { opt.body = JSON.stringify(body); opt.headers["content-type"] = "application/json"; }
      }
      const r = await fetch(url, opt);
      let data = null;
      try { data = await r.json(); } catch (e) { data = { error: "HTTP " + r.status }; }
      return { ok: r.ok, status: r.status, data };
    } finally { S.busy--; }
  }

  // -- node types, from the server's op table ----------------------------------------
  const DEFAULTS = {
    const: { value: "1" }, param: { name: "new_param" }, builtin: { name: "time" },
    attribute: { component: "UV", size: 2, pad: 0 }, interpolate: { perspective: true },
    sample_texture: { texture: "", filter: "linear", mip: "none", wrap: "repeat" },
    construct: { components: "0,1,2,3" }, extract: { components: "0" },
    overwrite: { components: "0" },
  };
  const COMBOS = {
    filter: ["nearest", "linear"], mip: ["none", "nearest", "linear"], wrap: ["repeat", "clamp"],
  };

  function fieldToText(op, k, v) {
    if (k === "value" || k === "components") return [].concat(v).join(", ");
    return v;
  }
  function textToField(op, k, v) {
    if (k === "value") return String(v).split(/[ ,]+/).filter(Boolean).map(Number);
    if (k === "components") return String(v).split(/[ ,]+/).filter(Boolean).map((x) => parseInt(x, 10));
    if (k === "size") return parseInt(v, 10);
    if (k === "pad") return Number(v);
    if (k === "perspective") return !!v;
    return v;
  }

  function onEdit() { if (!S.building) schedulePost(); }

  function registerTypes(vocab) {
    for (const spec of vocab.ops) {
      const op = spec.op;
      function N() {
        const [lo, hi] = spec.inputs;
        for (let j = 0; j < hi; j++) this.addInput(String.fromCharCode(97 + j), "");
        this.addOutput("out", "");
        this.properties = Object.assign({ op: op, jsid: null }, DEFAULTS[op] || {});
        for (const k of spec.fields) {
          const cb = (v) => this.setField(k, v);
          if (k === "name" && op === "builtin") this.addWidget("combo", k, this.properties.name, cb, { values: Object.keys(vocab.builtins) });
          else if (COMBOS[k]) this.addWidget("combo", k, this.properties[k], cb, { values: COMBOS[k] });
          else if (k === "perspective") this.addWidget("toggle", k, this.properties[k], cb);
          else this.addWidget("text", k, fieldToText(op, k, this.properties[k]), cb);
        }
        this.size = this.computeSize();
        this.size[0] = Math.max(this.size[0], 120);
      }
      N.title = op;
      N.prototype.setField = function (k, v) {
        if (op === "param" && k === "name") { renameParam(this, v); return; }
        this.properties[k] = v;
        if (op === "const") this.title = "const " + v;
        onEdit();
      };
      N.prototype.onConnectionsChange = function () { onEdit(); };
      N.prototype.onDrawBackground = drawThumb;
      N.prototype.onDrawForeground = drawError;
      N.prototype.onSelected = function () { if (this.preview) showBig(this); else browse(this); };
      LiteGraph.registerNodeType("jaxshade/" + op, N);
    }
    function Out() {
      this.addInput("position", ""); this.addInput("color", "");
      this.properties = { op: "output", kills: 0 };
      this.block_delete = true;
      this.color = "#335"; this.bgcolor = "#224";
    }
    Out.title = "output";
    Out.skip_list = true;  // one output node, made by the page: not in the search box
    Out.prototype.onConnectionsChange = function () { onEdit(); };
    Out.prototype.onDrawForeground = drawError;
    LiteGraph.registerNodeType("jaxshade_output/output", Out);
  }

  function drawThumb(ctx) {
    if (this.flags.collapsed) return;
    const p = this.preview;
    if (p && p.img && p.img.complete) {
      const w = Math.min(this.size[0] - 8, 64), y = this.size[1] - w - 4;
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(p.img, 4, y, w, w);
      ctx.fillStyle = "#bbb"; ctx.font = "10px sans-serif";
      if (p.range) ctx.fillText(fmt(p.range[0]) + ".." + fmt(p.range[1]), w + 8, y + 12);
      if (p.nonfinite) { ctx.fillStyle = "#f0f"; ctx.fillText(p.nonfinite + " NaN/inf", w + 8, y + 26); }
    }
  }
  function drawError(ctx) {
    if (!this.labError) return;
    ctx.fillStyle = "#f77"; ctx.font = "11px sans-serif";
    const words = this.labError.split(" "); let line = "", y = this.size[1] + 14;
    for (const w of words) {
      if ((line + w).length > 48) { ctx.fillText(line, 0, y); y += 13; line = ""; }
      line += w + " ";
    }
    ctx.fillText(line, 0, y);
  }
  function fmt(x) { return Math.abs(x) >= 100 || x === 0 ? String(+x.toPrecision(3)) : x.toPrecision(3); }

  // -- the canvas ---------------------------------------------------------------------
  let G, C, OUT;
  function byJs(id) { return G._nodes.find((n) => n.properties && n.properties.jsid === id) || null; }

  function layout(nodes) {
    const depth = {};
    for (const nd of nodes) {
      let d = 0;
      for (const a of nd.inputs || []) if (a !== null && depth[a] !== undefined) d = Math.max(d, depth[a] + 1);
      depth[nd.id] = d;
    }
    return depth;
  }

  function build() {
    S.building = true;
    try {
      const doc = S.graph.doc, sh = doc.shaders[0];
      const nodes = sh.nodes.concat(sh["x-pending"] || []);
      const auto = layout(nodes);
      G.clear();
      for (const nd of nodes) {
        const n = LiteGraph.createNode("jaxshade/" + nd.op);
        n.properties.jsid = nd.id;
        for (const k of Object.keys(n.properties)) {
          if (k in nd && k !== "op") n.properties[k] = nd[k];
        }
        if (nd.op === "param") n.properties.name = nd.name;
        for (const w of n.widgets || []) {
          if (w.name in nd) w.value = w.type === "text" ? fieldToText(nd.op, w.name, nd[w.name]) : nd[w.name];
        }
        if (nd.op === "const") n.title = "const " + fieldToText("const", "value", nd.value);
        if (nd.op === "param") n.title = "param " + nd.name;
        if (nd.op === "builtin") n.title = nd.name;
        if (nd.op === "attribute") n.title = "attribute " + nd.component;
        const info = S.graph.info[String(nd.id)];
        if (info) n.title += "  [" + info.size + " " + info.stage + "]";
        if (nd["x-pos"]) n.pos = nd["x-pos"];
        const prev = S.thumbs && S.thumbs[nd.id];
        if (S.previews.has(nd.id)) { n.size[1] += 72; if (prev) n.preview = prev; }
        G.add(n);
      }
      // nodes without a stored place: columns by depth, stacked by their sizes
      const colX = [], colY = {};
      for (const nd of nodes) {
        const n = byJs(nd.id), d = auto[nd.id];
        colX[d] = Math.max(colX[d] || 0, n.size[0] + 40);
      }
      for (const nd of nodes) {
        const n = byJs(nd.id);
        if (nd["x-pos"]) continue;
        const d = auto[nd.id];
        let x = 20;
        for (let k = 0; k < d; k++) x += colX[k] || 0;
        const y = colY[d] || 20;
        n.pos = [x, y];
        colY[d] = y + n.size[1] + 40;
      }
      for (const nd of nodes) {
        const n = byJs(nd.id);
        (nd.inputs || []).forEach(function (a, j) {
          if (a === null || a === undefined) return;
          const src = byJs(a);
          if (src) src.connect(0, n, j);
        });
      }
      OUT = LiteGraph.createNode("jaxshade_output/output");
      const kills = sh.outputs.kills || [];
      kills.forEach(function (_, j) { OUT.addInput("kill " + (j + 1), ""); });
      OUT.properties.kills = kills.length;
      let mx = 0, my = 0;
      for (const n of G._nodes) { mx = Math.max(mx, n.pos[0]); my = Math.max(my, n.pos[1]); }
      OUT.pos = sh["x-output-pos"] || [mx + 190, 20];
      G.add(OUT);
      const col = byJs(sh.outputs.color), pos = byJs(sh.outputs.position);
      if (pos) pos.connect(0, OUT, 0);
      if (col) col.connect(0, OUT, 1);
      kills.forEach(function (k, j) { const n = byJs(k); if (n) n.connect(0, OUT, 2 + j); });
      C.setDirty(true, true);
    } finally { S.building = false; }
  }

  function origin(node, slot) {
    const inp = node.inputs && node.inputs[slot];
    if (!inp || inp.link == null) return null;
    const link = G.links[inp.link];
    if (!link) return null;
    const src = G.getNodeById(link.origin_id);
    return src && src.properties.jsid !== undefined ? src.properties.jsid : null;
  }

  function serialize() {
    const doc = JSON.parse(JSON.stringify(S.base));
    const sh = doc.shaders[0];
    const spec0 = {};
    for (const o of S.vocab.ops) spec0[o.op] = o;
    let next = 0;
    for (const n of G._nodes) if (n.properties.jsid !== null && n.properties.jsid !== undefined) next = Math.max(next, n.properties.jsid + 1);
    const order = G._nodes.filter((n) => n !== OUT && spec0[n.properties.op]);
    for (const n of order) if (n.properties.jsid === null || n.properties.jsid === undefined) n.properties.jsid = next++;
    order.sort((a, b) => a.properties.jsid - b.properties.jsid);
    const spec = {};
    for (const o of S.vocab.ops) spec[o.op] = o;
    sh.nodes = order.map(function (n) {
      const op = n.properties.op, nd = { id: n.properties.jsid, op: op };
      if (spec[op].inputs[1] > 0) {
        let ins = n.inputs.map((_, j) => origin(n, j));
        if (spec[op].inputs[0] < spec[op].inputs[1]) {  // variadic: trailing empty slots dropped
          while (ins.length > spec[op].inputs[0] && ins[ins.length - 1] === null) ins.pop();
        }
        nd.inputs = ins;
      }
      for (const k of spec[op].fields) nd[k] = textToField(op, k, n.properties[k]);
      if (op === "param") {
        const known = (sh.parameters || []).some((p) => p.name === n.properties.name);
        if (!known) nd["x-default"] = [0.5];
      }
      nd["x-pos"] = [Math.round(n.pos[0]), Math.round(n.pos[1])];
      return nd;
    });
    delete sh["x-pending"];
    sh["x-output-pos"] = [Math.round(OUT.pos[0]), Math.round(OUT.pos[1])];
    sh.outputs = {
      position: origin(OUT, 0), color: origin(OUT, 1),
      kills: OUT.inputs.slice(2).map((_, j) => origin(OUT, 2 + j)).filter((k) => k !== null),
    };
    return doc;
  }

  function renameParam(node, name) {
    const old = node.properties.name;
    name = String(name).trim().replace(/[ -]/g, "_");
    if (!name || name === old) return;
    const sh = S.base.shaders[0];
    for (const p of sh.parameters || []) if (p.name === old) p.name = name;
    const sc = S.base.scene;
    if (sc && sc.params && old in sc.params) { sc.params[name] = sc.params[old]; delete sc.params[old]; }
    if (old in S.values) { S.values[name] = S.values[old]; delete S.values[old]; }
    for (const n of G._nodes) {
      if (n.properties.op === "param" && n.properties.name === old) {
        n.properties.name = name;
        for (const w of n.widgets || []) if (w.name === "name") w.value = name;
      }
    }
    onEdit();
  }

  // -- posting edits --------------------------------------------------------------------
  let postTimer = null;
  function schedulePost() {
    clearTimeout(postTimer);
    S.postPending = true;
    postTimer = setTimeout(function () { S.postPending = false; postGraph(serialize(), false); }, 40);
  }

  function clearErrors() {
    for (const n of G._nodes) {
      if (n.labError) { n.labError = null; n.color = n._color; n.bgcolor = n._bgcolor; }
    }
  }

  async function postGraph(doc, fromHistory) {
    const r = await call("POST", "api/graph", { version: S.graph.version, doc: doc });
    if (r.ok) {
      S.error = null;
      setGraph(r.data, !fromHistory);
      status("graph v" + r.data.version + ": compiled");
      return true;
    }
    if (r.status === 409) {
      status(r.data.error + " (reloaded)", true);
      await reload();
      return false;
    }
    S.error = r.data;
    clearErrors();
    const n = r.data.node !== null && r.data.node !== undefined ? byJs(r.data.node) : null;
    if (n) {
      n._color = n.color; n._bgcolor = n.bgcolor;
      n.labError = r.data.error; n.color = "#a33"; n.bgcolor = "#522";
    }
    status((n ? "node " + r.data.node + ": " : "") + r.data.error, true);
    C.setDirty(true, true);
    return false;
  }

  function setGraph(g, record) {
    const versionChanged = !S.graph || S.graph.version !== g.version;
    S.graph = g;
    S.base = JSON.parse(JSON.stringify(g.doc));
    for (const k in g.params) if (!(k in S.values) || S.values[k].length !== g.params[k].value.length) S.values[k] = g.params[k].value.slice();
    for (const k in S.values) if (!(k in g.params)) delete S.values[k];
    if (record) {
      S.history = S.history.slice(0, S.hpos + 1);
      S.history.push(JSON.parse(JSON.stringify(g.doc)));
      S.hpos = S.history.length - 1;
    }
    $("name").textContent = g.name;
    $("version").textContent = "v" + g.version;
    const known = new Set(Object.keys(g.info).map(Number));
    for (const id of Array.from(S.previews)) if (!known.has(id)) S.previews.delete(id);
    S.thumbs = {};
    build();
    buildParams();
    if (versionChanged) reloadGL();
    refresh();
  }

  async function reload() {
    const r = await call("GET", "api/graph");
    if (r.ok) setGraph(r.data, true);
  }

  // -- parameters -----------------------------------------------------------------------
  function buildParams() {
    const box = $("params");
    box.innerHTML = "";
    for (const name in S.graph.params) {
      const p = S.graph.params[name], v = S.values[name];
      const row = document.createElement("div");
      row.className = "param";
      const tick = document.createElement("input");
      tick.type = "checkbox"; tick.dataset.fit = name; tick.title = "fit this parameter";
      const label = document.createElement("div");
      label.className = "name"; label.textContent = name;
      row.appendChild(tick); row.appendChild(label);
      const ctl = document.createElement("div");
      ctl.className = "ctl";
      const isColor = /colou?r|tint/i.test(name) && (v.length === 3 || v.length === 4);
      if (p.integer) {
        const inp = document.createElement("input");
        inp.type = "number"; inp.step = "1"; inp.value = v[0]; inp.dataset.param = name; inp.dataset.comp = 0;
        if (p.bounds) { if (p.bounds[0] !== null) inp.min = p.bounds[0]; if (p.bounds[1] !== null) inp.max = p.bounds[1]; }
        inp.addEventListener("input", () => setValue(name, 0, Math.round(Number(inp.value))));
        ctl.appendChild(inp);
      } else if (isColor) {
        const inp = document.createElement("input");
        inp.type = "color"; inp.dataset.param = name; inp.dataset.comp = "rgb";
        inp.value = toHex(v);
        inp.addEventListener("input", function () {
          const h = inp.value;
          for (let c = 0; c < 3; c++) S.values[name][c] = parseInt(h.substr(1 + 2 * c, 2), 16) / 255;
          paramChanged(name);
        });
        ctl.appendChild(inp);
      } else if (v.length <= 4) {
        v.forEach(function (x, c) {
          const lo = p.bounds && p.bounds[0] !== null ? p.bounds[0] : Math.min(0, 2 * x, -1);
          let hi = p.bounds && p.bounds[1] !== null ? p.bounds[1] : Math.max(1, 2 * x, 2 * Math.abs(x));
          if (hi <= lo) hi = lo + 1;
          const inp = document.createElement("input");
          inp.type = "range"; inp.min = lo; inp.max = hi; inp.step = (hi - lo) / 1000;
          inp.value = x; inp.dataset.param = name; inp.dataset.comp = c;
          const out = document.createElement("span");
          out.className = "val"; out.textContent = fmt(x);
          inp.addEventListener("input", function () { out.textContent = fmt(Number(inp.value)); setValue(name, c, Number(inp.value)); });
          const wrap = document.createElement("div");
          wrap.className = "ctl"; wrap.appendChild(inp); wrap.appendChild(out);
          ctl.appendChild(wrap);
        });
        ctl.style.flexDirection = "column";
      } else {
        const inp = document.createElement("input");
        inp.value = v.join(", "); inp.dataset.param = name; inp.dataset.comp = "all";
        inp.addEventListener("change", function () {
          const nums = inp.value.split(/[ ,]+/).filter(Boolean).map(Number);
          if (nums.length === S.values[name].length && nums.every(isFinite)) { S.values[name] = nums; paramChanged(name); }
          else status(name + " takes " + S.values[name].length + " numbers", true);
        });
        ctl.appendChild(inp);
      }
      row.appendChild(ctl);
      box.appendChild(row);
    }
  }
  function toHex(v) {
    return "#" + v.slice(0, 3).map((x) => ("0" + Math.round(Math.max(0, Math.min(1, x)) * 255).toString(16)).slice(-2)).join("");
  }
  function setValue(name, c, x) { S.values[name][c] = x; paramChanged(name); }
  function syncControls() {
    for (const el of document.querySelectorAll("[data-param]")) {
      const v = S.values[el.dataset.param];
      if (!v) continue;
      if (el.dataset.comp === "rgb") el.value = toHex(v);
      else if (el.dataset.comp === "all") el.value = v.join(", ");
      else {
        el.value = v[+el.dataset.comp];
        const out = el.parentNode.querySelector(".val");
        if (out) out.textContent = fmt(v[+el.dataset.comp]);
      }
    }
  }

  function paramChanged(name) {
    const f = $("gl").contentWindow;
    try {
      if (f && f.jaxshade && f.jaxshade.setParam) {
        const v = S.values[name];
        f.jaxshade.setParam(name, v.length === 1 ? v[0] : v);
      }
    } catch (e) { /* the viewport is reloading */ }
    refresh();
  }

  // -- renders --------------------------------------------------------------------------
  let rendering = false, again = false;
  async function refresh() {
    if (rendering) { again = true; return; }
    rendering = true;
    try {
      do {
        again = false;
        const params = JSON.parse(JSON.stringify(S.values));
        const r = await call("POST", "api/render", { params: params });
        if (r.ok) {
          $("render").src = r.data.png;
          $("frametime").textContent = r.data.ms.toFixed(1) + " ms" + (r.data.compiled ? " (compiled)" : "");
          S.renders++; S.lastRender = { ms: r.data.ms, traces: r.data.traces, params: params };
        } else status("render: " + r.data.error, true);
        if (S.previews.size) await previews(params);
      } while (again);
    } finally { rendering = false; }
  }

  async function previews(params) {
    const r = await call("POST", "api/preview", { nodes: Array.from(S.previews), params: params });
    if (!r.ok) { status("preview: " + r.data.error, true); return; }
    S.previewTraces = r.data.traces;
    const loads = [];
    for (const id in r.data.previews) {
      const p = r.data.previews[id], img = new Image();
      loads.push(new Promise((res) => { img.onload = res; img.onerror = res; }));
      img.src = p.png;
      p.img = img;
      S.thumbs[id] = p;
      const n = byJs(Number(id));
      if (n) { n.preview = p; if (n.size[1] < 90) n.size[1] += 72; }
    }
    await Promise.all(loads);
    S.previewCount = (S.previewCount || 0) + 1;
    C.setDirty(true, true);
    const sel = Object.values(C.selected_nodes || {});
    if (sel.length) showBig(sel[sel.length - 1]);
  }

  // a selected node without a preview: fetch its value once (not kept up to date like the
  // Preview button's nodes); every node is one call of the same compiled function
  async function browse(node) {
    const id = node.properties.jsid;
    if (id === null || id === undefined || !S.graph || !S.graph.drawable.includes(id)) return;
    const r = await call("POST", "api/preview", { nodes: [id], params: JSON.parse(JSON.stringify(S.values)) });
    if (!r.ok) { status("preview: " + r.data.error, true); return; }
    S.previewTraces = r.data.traces;
    const p = r.data.previews[String(id)];
    if (!p) return;
    const img = new Image();
    await new Promise((res) => { img.onload = res; img.onerror = res; img.src = p.png; });
    p.img = img;
    const n = byJs(id);
    if (n) { n.preview = p; if (n.size[1] < 90) n.size[1] += 72; C.setDirty(true, true); showBig(n); }
    S.browsed = (S.browsed || 0) + 1;
  }

  function showBig(node) {
    const p = node && node.preview;
    if (!p) return;
    $("bigimg").src = p.png;
    $("bigtext").textContent = "node " + node.properties.jsid + " (" + node.properties.op + "), " + p.size +
      " component(s): range " + (p.range ? fmt(p.range[0]) + " .. " + fmt(p.range[1]) : "none") +
      (p.nonfinite ? ", " + p.nonfinite + " NaN/inf pixels (magenta)" : "");
  }

  function reloadGL() {
    const frame = $("gl");
    if (S.graph.multipass) { frame.hidden = true; return; }
    const t = (S.graph.doc.scene && S.graph.doc.scene.time) || 0;
    frame.onload = function () {
      try {
        const c = frame.contentDocument.getElementById("c");
        c.style.width = "100%"; c.style.height = "100%";
        c.style.imageRendering = "pixelated";
      } catch (e) { /* not loaded */ }
    };
    frame.src = "share?v=" + S.graph.version + "&params=" + encodeURIComponent(JSON.stringify(S.values)) + "#t=" + t;
  }

  // -- fit ------------------------------------------------------------------------------
  async function fitStart() {
    const file = $("target").files[0];
    if (!file) { status("choose a target image first", true); return; }
    const names = Array.from(document.querySelectorAll("[data-fit]:checked")).map((e) => e.dataset.fit);
    const form = new FormData();
    form.append("target", file);
    form.append("params", names.join(","));
    form.append("values", JSON.stringify(S.values));
    form.append("steps", $("steps").value);
    const r = await call("POST", "api/fit", form, true);
    if (!r.ok) { status("fit: " + r.data.error, true); return; }
    status("fitting " + names.join(", "));
    S.fitNames = names;
    clearInterval(S.fitTimer);
    S.fitTimer = setInterval(fitPoll, 250);
  }
  async function fitPoll() {
    const r = await call("GET", "api/fit");
    if (!r.ok) return;
    const j = r.data;
    S.fit = j;
    $("fitstate").textContent = j.state;
    $("fitsteps").textContent = j.steps;
    const last = j.losses.length ? j.losses[j.losses.length - 1] : undefined;
    const level = j.levels && j.levels.length ? j.levels[j.levels.length - 1] : null;
    $("fitloss").textContent = (last === undefined ? "–" : last === null ? "not finite" : last.toExponential(3)) +
      (level ? " at " + level.join("x") : "");
    drawLoss(j.losses);
    let moved = false;
    for (const k of S.fitNames || []) {
      if (j.params[k] && S.values[k] && j.params[k].join() !== S.values[k].join()) { S.values[k] = j.params[k].slice(); moved = true; }
    }
    if (moved) { syncControls(); for (const k of S.fitNames) paramChanged(k); }
    if (j.state !== "running") {
      clearInterval(S.fitTimer);
      status("fit " + j.state + (j.error ? ": " + j.error : ""), !!j.error);
    }
  }
  function drawLoss(ls) {
    const c = $("losscurve"), ctx = c.getContext("2d");
    ctx.clearRect(0, 0, c.width, c.height);
    if (ls.length < 1) return;
    ls = ls.map((x) => (x === null ? NaN : x));  // a non-finite loss comes as null
    const lg = ls.map((x) => Math.log10(Math.max(x, 1e-12))).filter(isFinite);
    if (!lg.length) return;
    const lo = Math.min(...lg), hi = Math.max(...lg) + 1e-9;
    ctx.strokeStyle = "#8c8"; ctx.beginPath();
    lg.forEach(function (y, i) {
      const X = lg.length === 1 ? 0 : i / (lg.length - 1) * (c.width - 4) + 2, Y = c.height - 4 - (y - lo) / (hi - lo) * (c.height - 8);
      if (i) ctx.lineTo(X, Y); else ctx.moveTo(X, Y);
    });
    ctx.stroke();
  }

  // -- wiring the page ------------------------------------------------------------------
  function addNode(op) {
    if (!LiteGraph.registered_node_types["jaxshade/" + op]) { status("no op " + JSON.stringify(op), true); return null; }
    const n = LiteGraph.createNode("jaxshade/" + op);
    const c = C.ds.convertCanvasToOffset([C.canvas.width / 2, C.canvas.height / 2]);
    n.pos = [c[0] + 20 * Math.random(), c[1] + 20 * Math.random()];
    G.add(n);  // onNodeAdded posts the graph
    return n;
  }

  async function init() {
    const v = await call("GET", "api/vocabulary");
    if (!v.ok) { status("the lab refused: " + v.data.error, true); return; }
    S.vocab = v.data;
    registerTypes(v.data);
    const dl = $("ops");
    for (const o of v.data.ops) { const opt = document.createElement("option"); opt.value = o.op; dl.appendChild(opt); }
    G = new LGraph();
    C = new LGraphCanvas("#graph", G);
    S.lg = G; S.canvas = C; S.byJs = byJs; S.addNode = addNode;
    S.output = () => OUT; S.serialize = serialize; S.post = () => postGraph(serialize(), false);
    G.onNodeAdded = function () { onEdit(); };
    G.onNodeRemoved = function () { onEdit(); };
    function fit() {
      const pane = $("graph-pane");
      C.resize(pane.clientWidth, pane.clientHeight);
    }
    window.addEventListener("resize", fit);
    fit();
    C.ds.scale = 0.7;
    $("add").onclick = () => addNode($("addop").value.trim());
    $("addop").addEventListener("keydown", (e) => { if (e.key === "Enter") addNode($("addop").value.trim()); });
    $("undo").onclick = undo; $("redo").onclick = redo;
    document.addEventListener("keydown", function (e) {
      if (!(e.ctrlKey || e.metaKey) || e.target.tagName === "INPUT") return;
      if (e.key === "z") { e.preventDefault(); undo(); }
      if (e.key === "y") { e.preventDefault(); redo(); }
    });
    $("preview").onclick = function (e) {
      const ids = e.shiftKey ? Object.keys(S.graph.info).map(Number) : Object.values(C.selected_nodes || {}).map((n) => n.properties.jsid);
      for (const id of ids) if (id !== undefined && id !== null) S.previews.add(id);
      if (S.previews.size > 64) {  // the server draws at most 64 per compiled evaluation
        S.previews = new Set(Array.from(S.previews).slice(0, 64));
        status("previewing 64 nodes (the most per request); select fewer to choose", true);
      }
      refresh();
    };
    $("save").onclick = async function () {
      const r = await call("POST", "api/save", { path: $("path").value, params: S.values });
      status(r.ok ? "saved " + r.data.saved : "save: " + r.data.error, !r.ok);
      listFiles();
    };
    $("load").onclick = async function () {
      const r = await call("POST", "api/load", { path: $("path").value });
      if (r.ok) { S.values = {}; S.previews.clear(); setGraph(r.data, true); status("loaded " + $("path").value); }
      else status("load: " + r.data.error, true);
    };
    $("share").onclick = async function () {
      const r = await call("GET", "api/share?params=" + encodeURIComponent(JSON.stringify(S.values)));
      if (!r.ok) { status("share: " + r.data.error, true); return; }
      const url = URL.createObjectURL(new Blob([r.data.html], { type: "text/html" }));
      $("sharelink").href = url; $("snippet").value = r.data.snippet; $("sharebox").hidden = false;
      status("share page ready: download page.html and embed it with the snippet");
    };
    $("fitgo").onclick = fitStart;
    $("fitcancel").onclick = async function () { await call("POST", "api/fit/cancel"); fitPoll(); };
    await reload();
    listFiles();
    S.ready = true;
  }
  async function listFiles() {
    const r = await call("GET", "api/files");
    if (!r.ok) return;
    const dl = $("files"); dl.innerHTML = "";
    for (const f of r.data.files) { const o = document.createElement("option"); o.value = f; dl.appendChild(o); }
  }
  async function undo() {
    if (S.error) {  // the canvas holds a refused edit: back to the last good graph
      S.error = null; build(); status("graph v" + S.graph.version + ": the refused edit was undone");
      return;
    }
    if (S.hpos <= 0) return;
    S.hpos--;
    await postGraph(JSON.parse(JSON.stringify(S.history[S.hpos])), true);
  }
  async function redo() {
    if (S.hpos >= S.history.length - 1) return;
    S.hpos++;
    await postGraph(JSON.parse(JSON.stringify(S.history[S.hpos])), true);
  }
  S.undo = undo; S.redo = redo;
  S.idle = () => !!S.ready && S.busy === 0 && !rendering && !S.postPending;
  window.addEventListener("load", init);
})();
