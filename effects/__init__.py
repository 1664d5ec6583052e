"""jaxshade's effects: the seed's shaders, ported line by line, behind a small registry.

    from jaxshade import effects

    effects.names()                        # ['cel-shading', 'vertex-color', 'waves', ...]
    shader = effects.get("cel-shading")    # a Shader instance with the seed's defaults
    shader.parameters                      # {'thickness': 0.04, 'levels': 6, ...}
    effects.get("wireframe", method="minko")

Every effect is a `jaxshade.Shader` subclass of `Effect`, which adds `default_mesh()`,
`default_camera(aspect)`, `prepare_mesh(mesh)`, `render_kwargs()` and a one-line
`description` (used by the `jaxshade render` and `jaxshade demo` commands). New effects
join with `register(name, cls)`.
"""

from ._cel import CelShading as CelShading
from ._registry import (
    Effect as Effect,
    get as get,
    get_class as get_class,
    names as names,
    register as register,
)
from ._vertex_color import VertexColor as VertexColor, rgb_triangle as rgb_triangle
from ._waves import Waves as Waves
from ._wireframe import (
    Wireframe as Wireframe,
    minko_wireframe_mesh as minko_wireframe_mesh,
    wireframe_weights as wireframe_weights,
)


register("vertex-color", VertexColor)
register("cel-shading", CelShading)
register("wireframe", Wireframe)
register("waves", Waves)

__all__ = [
    "CelShading",
    "Effect",
    "VertexColor",
    "Waves",
    "Wireframe",
    "get",
    "get_class",
    "minko_wireframe_mesh",
    "names",
    "register",
    "rgb_triangle",
    "wireframe_weights",
]

# Flag, sprites, particles and the multi-pass effects (each module registers its effects).
from ._flag import Flag as Flag  # noqa: E402
from ._portal import Portal as Portal  # noqa: E402
from ._rtt import RenderToTexture as RenderToTexture  # noqa: E402
from ._shadows import ShadowMapping as ShadowMapping  # noqa: E402
from ._sprites import (  # noqa: E402
    Explosion as Explosion,
    Fog as Fog,
    Particles as Particles,
    Spritesheet as Spritesheet,
)


__all__ += ["Explosion", "Flag", "Fog", "Particles", "Portal", "RenderToTexture"]
__all__ += ["ShadowMapping", "Spritesheet"]
