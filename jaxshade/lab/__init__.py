"""`jaxshade lab`: the visual ShaderLab, a local web app over a shader file's graph.

    jaxshade lab waves                 # or a FILE.jss.json; --port, --no-browser, --folder
    python -m jaxshade lab cel-shading

The page draws the graph with litegraph.js (vendored in ``static/vendor/litegraph``),
previews any node's value (rendered by jaxshade: one compiled function for every node
of a graph, the main pass's nodes of a multi-pass scene), builds sliders from the named
parameters, renders through JAX and through part 1's WebGL2 page side by side, fits
parameters to an uploaded image with `jaxshade.fit`, and saves shader files in its
working folder. See docs/lab.md. The server needs the ``lab`` extra
(``pip install "jaxshade[lab]"``: starlette, uvicorn, python-multipart).

- `serve(source, folder=, port=, size=, open_browser=)`: run the lab until Ctrl-C.
- `Lab(source, folder, size, token=None)`: the lab's state; `create_app(lab)`: its
  token-gated ASGI app (what tests drive with Starlette's TestClient).
- `compile_graph(doc)`, `vocabulary()`, `GraphError`: the graph edits (`_graph`), no
  web dependency.
"""

from ._graph import (
    GraphError as GraphError,
    compile_graph as compile_graph,
    vocabulary as vocabulary,
)


def __getattr__(name: str):
    # The server needs starlette and uvicorn (the `lab` extra): imported on first use, so
    # a missing extra raises a JaxshadeError naming it.
    if name in ("Lab", "create_app", "serve"):
        from . import _server

        return getattr(_server, name)
    raise AttributeError(f"module 'jaxshade.lab' has no attribute {name!r}")


__all__ = ["GraphError", "compile_graph", "vocabulary"]  # and, lazily: Lab, create_app, serve
