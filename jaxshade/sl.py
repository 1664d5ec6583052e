"""The shader language: Minko's operations in snake_case, and the built-in inputs.

Every operation is a function here and a method of `jaxshade.Shader`. Built-in inputs
(`vertex_position`, `local_to_screen_matrix`, `time`, ...) are module attributes; each
access gives a fresh value, so in-place methods never change a shared built-in.
"""

from ._dsl import Value as Value, constant as constant
from ._ops import (
    BUILTIN_NODES as _BUILTIN_NODES,
    OPERATIONS as OPERATIONS,
    absolute as absolute,
    acos as acos,
    add as add,
    asin as asin,
    atan as atan,
    atan2 as atan2,
    builtin as _builtin,
    ceil as ceil,
    clamp as clamp,
    cos as cos,
    cross_product as cross_product,
    divide as divide,
    dot_product2 as dot_product2,
    dot_product3 as dot_product3,
    dot_product4 as dot_product4,
    equal as equal,
    exp as exp,
    exp2 as exp2,
    float1 as float1,
    float2 as float2,
    float3 as float3,
    float4 as float4,
    floor as floor,
    fractional as fractional,
    get_named_parameter as get_named_parameter,
    get_vertex_attribute as get_vertex_attribute,
    greater_equal as greater_equal,
    greater_than as greater_than,
    interpolate as interpolate,
    kill as kill,
    length as length,
    less_equal as less_equal,
    less_than as less_than,
    linstep as linstep,
    log as log,
    log2 as log2,
    logical_and as logical_and,
    logical_not as logical_not,
    logical_or as logical_or,
    max as max,
    min as min,
    mix as mix,
    modulo as modulo,
    multiply as multiply,
    multiply3x3 as multiply3x3,
    multiply4x4 as multiply4x4,
    negate as negate,
    normalize as normalize,
    not_equal as not_equal,
    pack as pack,
    param as param,
    power as power,
    reciprocal as reciprocal,
    reflect as reflect,
    rsqrt as rsqrt,
    sample_texture as sample_texture,
    saturate as saturate,
    sign as sign,
    sin as sin,
    smoothstep as smoothstep,
    sqrt as sqrt,
    subtract as subtract,
    tan as tan,
    ternary as ternary,
    unpack as unpack,
)


BUILTINS = tuple(_BUILTIN_NODES)


def __getattr__(name: str):
    if name in _BUILTIN_NODES:
        return _builtin(name)
    raise AttributeError(f"jaxshade.sl has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_BUILTIN_NODES))
