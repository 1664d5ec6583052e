"""The lab's web server: a Starlette app served by uvicorn on 127.0.0.1, one session token.

Every request needs the session token: ``?token=...`` once (the URL `serve` prints and
opens), after which a cookie carries it, as Jupyter does; anything else gets 403. The
JSON API (all under ``/api``):

| method, path | body | answer |
|---|---|---|
| GET `/api/graph` | | ``{"version", "doc", "info", "params", "name", "drawable", ...}`` |
| POST `/api/graph` | ``{"version", "doc"}`` | the graph; 422 ``{"error", "node"}``; 409: stale |
| GET `/api/vocabulary` | | the op table (`_graph.vocabulary`) |
| POST `/api/render` | ``{"params"}`` | ``{"png", "ms", "traces"}`` |
| POST `/api/preview` | ``{"nodes", "params"}`` | ``{"previews": {id: {"png", "range", ...}}}`` |
| GET `/api/files` | | the ``*.jss.json`` files of the working folder |
| POST `/api/save`, `/api/load` | ``{"path"}`` | a path inside the working folder only |
| GET `/api/share` | | ``{"html", "snippet"}`` (part 1's page), GET `/share` the page itself |
| POST `/api/fit` | multipart: ``target`` (an image), ``params``, ``values`` | ``{"job"}`` |
| GET `/api/fit` ; POST `/api/fit/cancel` | | ``{"state", "steps", "losses", "levels", "loss",
"params", "error"}`` |

A failing render or fit answers with an error JSON (4xx/5xx) the page shows; the server
keeps serving. Bodies are capped (`BODY_LIMIT`, `UPLOAD_LIMIT`; 413 beyond).
"""

from __future__ import annotations

import copy
import hmac
import io
import json
import os
import secrets
import threading
import traceback
from typing import Any

import numpy as np

import jaxshade as js

from . import _graph, _preview


try:
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse
    from starlette.routing import Mount, Route
    from starlette.staticfiles import StaticFiles
except ImportError as e:  # pragma: no cover - the extra is missing
    raise js.JaxshadeError(
        f"jaxshade lab needs the 'lab' extra ({e.name} is missing): pip install 'jaxshade[lab]'"
    ) from None

__all__ = ["BODY_LIMIT", "UPLOAD_LIMIT", "Lab", "create_app", "serve"]

BODY_LIMIT = 8 * 1024 * 1024
"""Bytes of a JSON request body."""
UPLOAD_LIMIT = 16 * 1024 * 1024
"""Bytes of a fit target upload."""
COOKIE = "jaxshade_lab_token"
STATIC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "static")
_FORMAT = js.shader_file_format()
SUFFIX = _FORMAT["suffix"]
FILE_BYTES = _FORMAT["limits"]["file_bytes"]


def _atomic_write(path: str, text: str) -> None:
    """Write `text` to `path` through a temporary file in its folder and a rename, so a
    reader never sees half a file."""
    import tempfile

    folder = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


class _Refused(Exception):
    def __init__(self, status: int, message: str, node: int | None = None):
        super().__init__(message)
        self.status, self.message, self.node = status, message, node


def _source_document(source: str, size: tuple[int, int]) -> dict:
    """The shader-file document of an effect name or a shader file path."""
    if source.endswith(".json") or os.sep in source:
        with open(source, "rb") as f:
            data = f.read(FILE_BYTES + 1)
        js.parse_shader(data)  # validates (never executes anything)
        return json.loads(data)
    from jaxshade import effects

    if source not in effects.names():
        raise ValueError(f"unknown effect {source!r}; valid effects: {', '.join(effects.names())}")
    fx = effects.get(source)
    scene = js.effect_scene(fx, size)
    return js.shader_document(fx, scene=scene, name=source)


class Lab:
    """The lab's state: the graph (a shader-file document and its version), its compiled
    scene, the working folder and the fit job. Thread-safe (one lock)."""

    def __init__(self, source: str = "cel-shading", folder: str = ".", size=(128, 128),
                 token: str | None = None):  # fmt: skip
        self.folder = os.path.realpath(folder)
        if not os.path.isdir(self.folder):
            raise ValueError(f"`folder` {folder!r} is not a directory")
        self.size = (int(size[0]), int(size[1]))
        self.token = token or secrets.token_urlsafe(24)
        self.lock = threading.RLock()
        self.version = 0
        self.name = os.path.basename(source)
        self.fit_job: dict[str, Any] | None = None
        self._scenes: dict[tuple, _preview.Scene] = {}
        self._set(_source_document(source, self.size))

    # -- the graph ----------------------------------------------------------------------
    def _set(self, doc: Any) -> None:
        try:
            file_doc, shader, _ids = _graph.compile_graph(doc)
        except _graph.GraphError as e:
            raise _Refused(422, e.message, e.node) from None
        # Compiled draws are kept per (program, render states, other shaders, scene): an
        # edit that changes none of them (a new node still unconnected, an undo back to
        # an earlier graph) reuses them instead of compiling again.
        st = tuple(getattr(shader, k) for k in ("culling", "blending", "depth_test",
                                                "depth_write", "color_mask"))  # fmt: skip
        # The scene's parameter values are not part of the key (every render passes all
        # values), nor are nodes that reach no output (they change no image).
        sc = {k: v for k, v in (file_doc.get("scene") or {}).items() if k != "params"}
        rest = json.dumps([file_doc["shaders"][1:], sc], sort_keys=True)
        key = (_graph.live_key(shader.program), st, rest)
        scene = self._scenes.pop(key, None)
        if scene is None:
            scene = _preview.Scene(file_doc, shader, self.size)
        elif scene.doc != file_doc:
            scene.rebind(file_doc, shader)
        self._scenes[key] = scene
        while len(self._scenes) > 8:
            self._scenes.pop(next(iter(self._scenes)))
        with self.lock:
            self.doc, self.scene = file_doc, scene
            self.version += 1

    def graph(self) -> dict:
        with self.lock:
            sc = self.scene
            infos = sc.infos
            params = {
                n: {"value": v, "shape": list(infos[n].shape), "integer": bool(infos[n].integer),
                    "bounds": None if infos[n].bounds is None else list(infos[n].bounds)}
                for n, v in sc.defaults().items()
            }  # fmt: skip
            return {"version": self.version, "doc": self.doc, "name": self.name,
                    "info": {str(k): v for k, v in _graph.node_info(sc.shader).items()},
                    "params": params, "multipass": sc.multipass, "drawable": sc.drawable(),
                    "size": list(self.size)}  # fmt: skip

    def edit(self, body: dict) -> dict:
        with self.lock:
            if body.get("version") != self.version:
                raise _Refused(409, f"the graph changed (version {self.version}, the edit was "
                               f"made on {body.get('version')}); reload it")  # fmt: skip
            self._set(body.get("doc"))
            return self.graph()

    # -- files ----------------------------------------------------------------------------
    def path(self, rel: Any, must_exist: bool) -> str:
        """`rel` resolved inside the working folder, or _Refused(400/404)."""
        if not isinstance(rel, str) or not rel.strip():
            raise _Refused(400, "`path` must be a file name inside the lab's folder")
        if os.path.isabs(rel) or rel.startswith(("/", "\\")) or ":" in rel:
            raise _Refused(400, f"`path` {rel!r} is absolute; give a name inside the lab's folder")
        parts = rel.replace("\\", "/").split("/")
        if ".." in parts:
            raise _Refused(400, f"`path` {rel!r} leaves the lab's folder ('..')")
        if not rel.endswith(SUFFIX):
            raise _Refused(400, f"`path` {rel!r} must end with {SUFFIX}")
        full = os.path.realpath(os.path.join(self.folder, rel))
        if os.path.commonpath([full, self.folder]) != self.folder:
            raise _Refused(400, f"`path` {rel!r} leads outside the lab's folder (a link)")
        if must_exist and not os.path.isfile(full):
            raise _Refused(404, f"no file {rel!r} in the lab's folder")
        return full

    def files(self) -> list[str]:
        out = []
        for seen, (root, dirs, names) in enumerate(os.walk(self.folder)):
            if seen >= 512 or len(out) >= 1000:  # a lab started in a big tree: enough
                break
            dirs[:] = [d for d in dirs if not d.startswith(".")][:64]
            for n in names:
                if n.endswith(SUFFIX):
                    full = os.path.join(root, n)
                    if os.path.realpath(full).startswith(self.folder + os.sep):
                        out.append(os.path.relpath(full, self.folder).replace(os.sep, "/"))
        return sorted(out)[:1000]

    def save(self, rel: Any, params: dict | None = None) -> dict:
        """Write the graph to `rel` in the working folder; `params` (the sliders' values)
        become the scene's values, so the file renders what the lab shows."""
        full = self.path(rel, must_exist=False)
        with self.lock:
            doc = copy.deepcopy(self.doc)
            sc = doc.get("scene")
            if params and isinstance(sc, dict) and "passes" not in sc:
                vals = {k: np.asarray(v).reshape(-1).tolist()
                        for k, v in self.scene.arrays(params).items()}  # fmt: skip
                sc["params"] = {k: (v[0] if len(v) == 1 and not self.scene.infos[k].shape else v)
                                for k, v in vals.items()}  # fmt: skip
            text = json.dumps(doc, indent=1)
        os.makedirs(os.path.dirname(full), exist_ok=True)
        _atomic_write(full, text)
        return {"saved": rel}

    def load(self, rel: Any) -> dict:
        full = self.path(rel, must_exist=True)
        if os.path.getsize(full) > FILE_BYTES:
            raise _Refused(413, f"{rel!r} is larger than the shader-file limit")
        with open(full, "rb") as f:
            data = f.read()
        try:
            js.parse_shader(data)
        except js.ShaderFileError as e:
            raise _Refused(422, f"{rel}: {e}") from None
        with self.lock:
            self._set(json.loads(data))
            self.name = os.path.basename(rel)
            return self.graph()

    # -- share --------------------------------------------------------------------------
    def share(self, params: dict | None = None) -> dict:
        with self.lock:
            sc = self.scene
        if sc.multipass:
            raise _Refused(422, "a multi-pass scene cannot be shared as a WebGL page yet")
        p = {k: np.asarray(v) for k, v in sc.arrays(params).items()}
        page = js.share_page(sc.shader, self.size, params=p, title=self.name)
        return {"html": page, "snippet": js.iframe_snippet("page.html", self.size, self.name)}

    # -- fit ------------------------------------------------------------------------------
    def fit_start(self, target: np.ndarray, names: list[str], values: dict, steps: int) -> dict:
        from jaxshade import fit as _fit

        with self.lock:
            if self.fit_job and self.fit_job["state"] == "running":
                raise _Refused(409, "a fit is running; cancel it first")
            sc = self.scene
            if sc.multipass:
                raise _Refused(422, "fitting a multi-pass scene is not supported in the lab")
            for n in names:
                if n not in sc.infos:
                    raise _Refused(400, f"unknown parameter {n!r}; valid: "
                                   f"{', '.join(sorted(sc.infos))}")  # fmt: skip
            if not names:
                raise _Refused(400, "tick at least one parameter to fit")
            start = {k: np.asarray(v) for k, v in sc.arrays(values).items()}
            job: dict[str, Any] = {"state": "running", "steps": 0, "losses": [], "levels": [],
                                   "loss": None, "error": None,
                                   "params": {k: np.asarray(v).reshape(-1).tolist()
                                              for k, v in start.items()},
                                   "cancel": threading.Event(),
                                   "version": self.version}  # fmt: skip
            self.fit_job = job
        sh = sc.shader
        scene = sh.scene or {}
        mesh = sh.default_mesh()
        cam = sh.default_camera(aspect=self.size[0] / self.size[1])
        kw = {k: v for k, v in sh.render_kwargs().items()}
        for k in ("transform", "culling"):
            if scene.get(k) is not None:
                kw[k] = scene[k]
        if "antialias" in scene:
            kw["antialias"] = scene["antialias"]

        def progress(p) -> bool:
            # fit's callback, after every entry of its history (every solver step of
            # every pyramid level): the page polls what it sets; True stops the fit
            with self.lock:
                job["steps"] = int(p.step)
                loss = float(p.loss)  # JSON has no NaN: a non-finite loss is null
                job["losses"].append(loss if np.isfinite(loss) else None)
                job["levels"].append(list(p.level))
                job["params"].update({k: np.asarray(v, np.float64).reshape(-1).tolist()
                                      for k, v in p.params.items() if k in names})  # fmt: skip
            return job["cancel"].is_set()

        def run() -> None:
            try:
                res = _fit.fit(sh, mesh, cam, target, params=names, init=dict(start),
                               size=self.size, max_steps=steps, progress=False,
                               callback=progress, **kw)  # fmt: skip
                with self.lock:  # the result: the best point (a cancelled fit's too)
                    job["steps"] = int(res.steps)
                    job["params"].update({k: np.asarray(v, np.float64).reshape(-1).tolist()
                                          for k, v in res.params.items()})  # fmt: skip
                    job["loss"] = float(res.loss)
                    job["state"] = "cancelled" if job["cancel"].is_set() else "done"
            except Exception as e:  # the page shows it; the server keeps serving
                job["state"], job["error"] = "failed", f"{type(e).__name__}: {e}"

        threading.Thread(target=run, name="jaxshade-lab-fit", daemon=True).start()
        return self.fit_status()

    def fit_status(self) -> dict:
        with self.lock:
            job = self.fit_job
            if job is None:
                return {
                    "state": "idle",
                    "steps": 0,
                    "losses": [],
                    "levels": [],
                    "loss": None,
                    "params": {},
                    "error": None,
                }
            return _json_safe({k: copy.deepcopy(v) for k, v in job.items() if k != "cancel"})

    def fit_cancel(self) -> dict:
        with self.lock:
            if self.fit_job is not None:
                self.fit_job["cancel"].set()
        return self.fit_status()


def _json_safe(x: Any) -> Any:
    """`x` with NaN and infinities as None (JSON has neither)."""
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


# -- the ASGI app -------------------------------------------------------------------------


class _TokenGate:
    """ASGI middleware: 403 without the session token (query ``token`` or the cookie);
    a request with a right ``?token=`` sets the cookie."""

    def __init__(self, app, token: str):
        self.app, self.token = app, token

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        req = Request(scope)
        given = req.query_params.get("token")
        ok_query = given is not None and hmac.compare_digest(given, self.token)
        cookie = req.cookies.get(COOKIE)
        ok_cookie = cookie is not None and hmac.compare_digest(cookie, self.token)
        if not (ok_query or ok_cookie):
            resp = JSONResponse({"error": "this lab needs its session token: open the URL "
                                 "`jaxshade lab` printed"}, status_code=403)  # fmt: skip
            return await resp(scope, receive, send)
        if ok_query and not ok_cookie:

            async def send_cookie(message):
                if message["type"] == "http.response.start":
                    headers = list(message.get("headers", []))
                    c = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                    headers.append((b"set-cookie", c.encode("latin-1")))
                    message = dict(message, headers=headers)
                await send(message)

            return await self.app(scope, receive, send_cookie)
        return await self.app(scope, receive, send)


async def _read(request: Request, limit: int) -> bytes:
    n = request.headers.get("content-length")
    if n is not None and n.isdigit() and int(n) > limit:
        raise _Refused(413, f"the request body has {n} bytes, more than the limit {limit}")
    chunks, total = [], 0
    async for c in request.stream():
        total += len(c)
        if total > limit:
            raise _Refused(413, f"the request body is larger than the limit {limit} bytes")
        chunks.append(c)
    return b"".join(chunks)


async def _json(request: Request) -> dict:
    raw = await _read(request, BODY_LIMIT)
    try:
        body = json.loads(raw or b"{}")
    except ValueError as e:
        raise _Refused(400, f"the body is not JSON: {e}") from None
    if not isinstance(body, dict):
        raise _Refused(400, "the body must be a JSON object")
    return body


def _error(e: Exception) -> JSONResponse:
    if isinstance(e, _Refused):
        return JSONResponse({"error": e.message, "node": e.node}, status_code=e.status)
    if isinstance(e, _graph.GraphError):
        return JSONResponse({"error": e.message, "node": e.node}, status_code=422)
    if isinstance(e, ValueError | TypeError):
        return JSONResponse({"error": f"{e}", "node": None}, status_code=422)
    traceback.print_exc()
    return JSONResponse({"error": f"{type(e).__name__}: {e}", "node": None}, status_code=500)


def create_app(lab: Lab) -> Starlette:
    """The Starlette app of `lab` (token-gated; see the module docstring)."""
    from starlette.concurrency import run_in_threadpool

    def api(fn):
        async def endpoint(request: Request):
            try:
                return JSONResponse(await fn(request))
            except Exception as e:
                return _error(e)

        return endpoint

    async def get_graph(request):
        return lab.graph()

    async def post_graph(request):
        body = await _json(request)
        return await run_in_threadpool(lab.edit, body)

    async def vocabulary(request):
        return _graph.vocabulary()

    async def render(request):
        body = await _json(request)

        def work():
            with lab.lock:
                sc, version = lab.scene, lab.version
            before = sc.traces
            img, ms = sc.image(body.get("params"))
            return {"png": _preview.png_data_url(img), "ms": ms, "traces": sc.traces,
                    "compiled": sc.traces > before, "version": version}  # fmt: skip

        return await run_in_threadpool(work)

    async def preview(request):
        body = await _json(request)
        nodes = body.get("nodes") or []
        if not isinstance(nodes, list) or not all(isinstance(n, int) for n in nodes):
            raise _Refused(400, "`nodes` must be a list of node ids")
        if len(nodes) > 64:
            raise _Refused(400, "at most 64 nodes per preview request")

        def work():
            with lab.lock:
                sc, version = lab.scene, lab.version
            vals = sc.values(nodes, body.get("params"))
            return {"previews": {str(k): v for k, v in vals.items()}, "version": version,
                    "traces": sc.value_traces}  # fmt: skip

        return await run_in_threadpool(work)

    async def files(request):
        return {"files": lab.files(), "folder": lab.folder}

    async def save(request):
        body = await _json(request)
        return await run_in_threadpool(lab.save, body.get("path"), body.get("params"))

    async def load(request):
        body = await _json(request)
        return await run_in_threadpool(lab.load, body.get("path"))

    async def share(request):
        return await run_in_threadpool(lab.share, _query_params(request))

    async def share_html(request):
        try:
            out = await run_in_threadpool(lab.share, _query_params(request))
        except Exception as e:
            return _error(e)
        return HTMLResponse(out["html"])

    async def fit_start(request):
        raw = await _read(request, UPLOAD_LIMIT)

        async def again():
            return {"type": "http.request", "body": raw, "more_body": False}

        form = await Request(request.scope, again).form(max_files=1, max_fields=8)
        up = form.get("target")
        if up is None or isinstance(up, str):
            raise _Refused(400, "upload the target image as the form field `target`")
        data = await up.read()
        names = [n for n in str(form.get("params") or "").split(",") if n.strip()]
        try:
            values = json.loads(str(form.get("values") or "{}"))
            steps = int(str(form.get("steps") or "20"))
        except ValueError as e:
            raise _Refused(400, f"`values`/`steps`: {e}") from None
        target = _target_image(data, lab.size)
        return await run_in_threadpool(lab.fit_start, target, names, values, min(steps, 500))

    async def fit_status(request):
        return lab.fit_status()

    async def fit_cancel(request):
        return lab.fit_cancel()

    async def index(request):
        with open(os.path.join(STATIC, "index.html"), encoding="utf-8") as f:
            return HTMLResponse(f.read())

    routes = [
        Route("/", index),
        Route("/share", share_html),
        Route("/api/graph", api(get_graph), methods=["GET"]),
        Route("/api/graph", api(post_graph), methods=["POST"]),
        Route("/api/vocabulary", api(vocabulary)),
        Route("/api/render", api(render), methods=["POST"]),
        Route("/api/preview", api(preview), methods=["POST"]),
        Route("/api/files", api(files)),
        Route("/api/save", api(save), methods=["POST"]),
        Route("/api/load", api(load), methods=["POST"]),
        Route("/api/share", api(share)),
        Route("/api/fit", api(fit_status), methods=["GET"]),
        Route("/api/fit", api(fit_start), methods=["POST"]),
        Route("/api/fit/cancel", api(fit_cancel), methods=["POST"]),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes)
    return _TokenGate(app, lab.token)  # type: ignore[return-value]


def _query_params(request: Request) -> dict | None:
    raw = request.query_params.get("params")
    if not raw:
        return None
    try:
        p = json.loads(raw)
    except ValueError as e:
        raise _Refused(400, f"`params` is not JSON: {e}") from None
    return p if isinstance(p, dict) else None


def _target_image(data: bytes, size: tuple[int, int]) -> np.ndarray:
    """The uploaded image as (H, W, 4) float32 in [0, 1], resized to the lab's size."""
    from PIL import Image, UnidentifiedImageError

    try:
        im = Image.open(io.BytesIO(data))
        if im.width * im.height > 4096 * 4096:
            raise _Refused(413, f"the target has {im.width}x{im.height} pixels, too many")
        im = im.convert("RGBA")
    except (UnidentifiedImageError, OSError) as e:
        raise _Refused(400, f"the target is not an image Pillow reads: {e}") from None
    if im.size != tuple(size):
        im = im.resize((int(size[0]), int(size[1])), Image.Resampling.BOX)
    return np.asarray(im, np.float32) / 255.0


def serve(source: str = "cel-shading", *, folder: str = ".", port: int = 0,
          size=(128, 128), open_browser: bool = True, host: str = "127.0.0.1") -> int:  # fmt: skip
    """Start the lab on `host`:`port` (0: a free port), print its URL (with the session
    token) and open it in the browser; return 0 after Ctrl-C."""
    import socket

    import uvicorn

    lab = Lab(source, folder, size)
    app = create_app(lab)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    port = sock.getsockname()[1]
    url = f"http://{host}:{port}/?token={lab.token}"
    print(f"jaxshade lab: {source} in {lab.folder}\n  {url}\n(Ctrl-C stops it)", flush=True)
    config = uvicorn.Config(app, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)
    if open_browser:
        import webbrowser

        threading.Timer(0.5, lambda: webbrowser.open(url)).start()
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # pragma: no cover - uvicorn handles SIGINT itself
        pass
    finally:
        sock.close()
    print("jaxshade lab: stopped", flush=True)
    return 0
