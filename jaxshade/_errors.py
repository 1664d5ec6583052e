"""Error types and call-site capture shared by the whole library."""

from __future__ import annotations

import os
import sys


class JaxshadeError(Exception):
    """Base class of every error jaxshade raises on purpose."""


class ShaderGraphError(JaxshadeError, ValueError):
    """A shader graph is malformed: wrong component counts, wrong stage, bad operand.

    Raised while the graph is built (when `output_position` / `output_color` run), never
    while pixels are computed. The message starts with the user's ``file:line`` and ends
    with the fix.
    """


_CORE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep
_CLIENT_DIRS = ("effects" + os.sep, "fit" + os.sep)


def _is_core(path: str) -> bool:
    path = os.path.abspath(path)
    if not path.startswith(_CORE_DIR):
        return False
    return not path[len(_CORE_DIR) :].startswith(_CLIENT_DIRS)


def user_site() -> str:
    """``"file:line"`` of the innermost stack frame outside jaxshade's core modules.

    Each shader-graph node records it when created, so that a graph-build error can point
    at the line of the shader that made the node (effects count as user code).
    """
    frame = sys._getframe(1)
    while frame is not None and _is_core(frame.f_code.co_filename):
        frame = frame.f_back
    if frame is None:
        return "<unknown>"
    return f"{frame.f_code.co_filename}:{frame.f_lineno}"


def graph_error(site: str, what: str, fix: str) -> ShaderGraphError:
    """Build a `ShaderGraphError` reading ``"<site>: <what>; <fix>"``."""
    return ShaderGraphError(f"{site}: {what}; {fix}")
