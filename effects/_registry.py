"""The effect registry and the `Effect` base class shared by every effect.

An *effect* is a `jaxshade.Shader` subclass that also knows how to show itself: which
mesh and camera it looks good with, how a mesh must be prepared for it (the Minko
wireframe adds a vertex stream), and which `render` keywords it wants (background,
time). The command line (`jaxshade render EFFECT`, `jaxshade demo`) only uses this
protocol, so any effect registered with `register` works there::

    from jaxshade import effects

    shader = effects.get("cel-shading")
    mesh = shader.prepare_mesh(shader.default_mesh())
    img = js.render(shader, mesh, shader.default_camera(), size=(256, 256),
                    **shader.render_kwargs())
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

import jaxshade as js


__all__ = ["Effect", "get", "get_class", "names", "register"]

_PROTOCOL = ("default_mesh", "default_camera", "prepare_mesh", "render_kwargs", "description")


class Effect(js.Shader):
    """Base class of the registered effects: a `Shader` plus what the CLI needs to show it.

    Subclasses override `output_position` / `output_color` as for any shader and may
    override the four methods below and the `description` class attribute.
    """

    description: str = ""
    """One line shown by `jaxshade effects`."""

    if TYPE_CHECKING:  # the DSL ops and built-ins are attached to Shader at import time

        def __getattr__(self, name: str) -> Any: ...

    def default_mesh(self) -> js.Mesh:
        """The mesh the effect is demonstrated on (default: `meshes.icosphere(3)`)."""
        return js.meshes.icosphere(3)

    def default_camera(self, aspect: float = 1.0) -> js.Camera:
        """A camera framing `default_mesh()` (default: eye (0, 0, 3) looking at the origin)."""
        return js.Camera.look_at(eye=(0.0, 0.0, 3.0), aspect=aspect)

    def prepare_mesh(self, mesh: js.Mesh) -> js.Mesh:
        """Turn any mesh into one this effect can draw (default: unchanged)."""
        return mesh

    def render_kwargs(self) -> dict[str, Any]:
        """Extra keyword arguments for `jaxshade.render` (background, time...)."""
        return {}


_REGISTRY: dict[str, type] = {}


def register(name: str, cls: type) -> type:
    """Register the effect class `cls` under `name` (lower-case words joined by dashes).

    `cls` must be a `jaxshade.Shader` subclass providing the effect protocol
    (`default_mesh`, `default_camera`, `prepare_mesh`, `render_kwargs`, `description`);
    subclassing `jaxshade.effects.Effect` gives all of them. Registering the same class
    again under the same name is a no-op. Returns `cls`, so it works as a decorator
    helper: ``register("flag", Flag)``.

    Raises:
        ValueError: `name` is empty or already taken by another class.
        TypeError: `cls` is not a Shader subclass or lacks part of the protocol.
    """
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise ValueError(f"effect name must be a non-empty str without spaces, got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, js.Shader)):
        raise TypeError(f"effect {name!r}: expected a jaxshade.Shader subclass, got {cls!r}")
    missing = [attr for attr in _PROTOCOL if not hasattr(cls, attr)]
    if missing:
        raise TypeError(
            f"effect {name!r}: {cls.__name__} lacks {', '.join(missing)}; subclass "
            "jaxshade.effects.Effect to get the defaults"
        )
    old = _REGISTRY.get(name)
    if old is not None and old is not cls:
        raise ValueError(
            f"effect name {name!r} is already registered for {old.__module__}.{old.__qualname__}"
        )
    _REGISTRY[name] = cls
    return cls


def names() -> list[str]:
    """The registered effect names, sorted."""
    return sorted(_REGISTRY)


def get_class(name: str) -> type:
    """The effect class registered under `name`.

    Raises:
        ValueError: unknown name (the message lists the valid names).
    """
    cls = _REGISTRY.get(name)
    if cls is None:
        raise ValueError(f"unknown effect {name!r}; valid effects: {', '.join(names())}")
    return cls


def get(name: str, **options: Any) -> js.Shader:
    """A new instance of the effect `name` with the seed's default parameter values.

    `options` are the effect class's constructor options (e.g.
    ``get("wireframe", method="minko")``, ``get("waves", kinds=("circular",))``).

    Raises:
        ValueError: unknown name (the message lists the valid names), or an option the
            effect does not take (the message lists those it takes).
    """
    cls = get_class(name)
    try:
        inspect.signature(cls).bind(**options)
    except TypeError:
        params = [
            p.name
            for p in inspect.signature(cls).parameters.values()
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        ]
        bad = ", ".join(sorted(set(options) - set(params))) or ", ".join(options)
        valid = ", ".join(params) or "(none)"
        raise ValueError(
            f"effect {name!r} does not take option(s) {bad}; its options: {valid}"
        ) from None
    return cls(**options)


def canonical_params(params, valid) -> dict:
    """{canonical name: value} of `params` (a mapping or None); a name not in `valid`
    raises ValueError listing the valid ones."""
    from jaxshade._ops import canonical_name

    out = {}
    for raw, value in (params or {}).items():
        name = canonical_name(str(raw))
        if name not in valid:
            raise ValueError(
                f"unknown parameter {raw!r}; valid parameters: {', '.join(sorted(valid))}"
            )
        out[name] = value
    return out
