"""jaxshade: a differentiable shader executor in JAX.

Shaders are written in Python as graphs, in the manner of Minko's ActionScript shaders;
jaxshade compiles each graph into JAX functions evaluated per vertex and per pixel by a
binned, jit-compiled triangle rasterizer, so every image is differentiable with respect to
every named parameter.
"""

import os as _os

from . import _heap, _xlaflags


_xlaflags.apply()  # before anything starts JAX's backends (see jaxshade._xlaflags)
_heap.apply()  # before XLA's threads allocate (see jaxshade._heap)

# In a source checkout, `effects/` and `fit/` sit beside this package; an installed wheel
# has them inside it. Either way they import as `jaxshade.effects` and `jaxshade.fit`.
_root = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
if not _os.path.isdir(_os.path.join(__path__[0], "effects")) and _os.path.isfile(
    _os.path.join(_root, "effects", "__init__.py")
):
    __path__.append(_root)

from . import meshes as meshes, sl as sl  # noqa: E402
from ._animate import animate as animate  # noqa: E402
from ._antialias import antialias as antialias  # noqa: E402
from ._batch import render_batch as render_batch  # noqa: E402
from ._cache import enable_compilation_cache as enable_compilation_cache  # noqa: E402
from ._camera import Camera as Camera  # noqa: E402
from ._compile import Program as Program  # noqa: E402
from ._errors import JaxshadeError as JaxshadeError, ShaderGraphError as ShaderGraphError  # noqa: E402
from ._glsl import (  # noqa: E402
    GLSLExportError as GLSLExportError,
    GLSLProgram as GLSLProgram,
    glsl_mesh as glsl_mesh,
    to_glsl as to_glsl,
)
from ._image import load_image as load_image, save_gif as save_gif, save_image as save_image  # noqa: E402
from ._mesh import Mesh as Mesh  # noqa: E402
from ._meshio import load_mesh as load_mesh  # noqa: E402
from ._obj import load_obj as load_obj  # noqa: E402
from ._ops import parameter_name as parameter_name  # noqa: E402
from ._passes import Pass as Pass, render_passes as render_passes  # noqa: E402
from ._raster import Rast as Rast, barycentrics as barycentrics, rasterize as rasterize  # noqa: E402
from ._render import evaluate_vertices as evaluate_vertices, render as render  # noqa: E402
from ._shader import Shader as Shader  # noqa: E402
from ._shaderfile import (  # noqa: E402
    LoadedShader as LoadedShader,
    ShaderFileError as ShaderFileError,
    effect_scene as effect_scene,
    load_shader as load_shader,
    parse_shader as parse_shader,
    save_shader as save_shader,
    shader_document as shader_document,
    shader_file_format as shader_file_format,
)
from ._shard import distributed_init as distributed_init  # noqa: E402
from ._share import iframe_snippet as iframe_snippet, share_page as share_page  # noqa: E402
from ._texture import construct_mip as construct_mip, texture as texture  # noqa: E402
from ._vertex import (  # noqa: E402
    VertexComponent as VertexComponent,
    VertexFormat as VertexFormat,
    VertexIterator as VertexIterator,
    VertexStream as VertexStream,
)


__version__ = "0.1.0"  # the only place of the version: pyproject reads it (hatch)


def __getattr__(name: str):
    # `jaxshade.effects` and `jaxshade.fit` load lazily: the core never imports them.
    if name in ("effects", "fit"):
        import importlib

        return importlib.import_module(f"jaxshade.{name}")
    raise AttributeError(f"module 'jaxshade' has no attribute {name!r}")
