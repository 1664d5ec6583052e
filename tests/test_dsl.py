"""The shader language and its compiler, tested without pixels."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxshade as js
from jaxshade import sl
from jaxshade._compile import eval_uniforms, eval_vertex


HERE = __file__


def build(pos_fn, col_fn):
    class S(js.Shader):
        def output_position(self):
            return pos_fn(self)

        def output_color(self):
            return col_fn(self)

    return S()


def basic_pos(s):
    return s.multiply4x4(s.vertex_position, s.local_to_screen_matrix)


def line_of(pattern: str) -> int:
    """1-based line number in this file of the first line matching `pattern`."""
    with open(HERE) as f:
        for i, line in enumerate(f, 1):
            if pattern in line and "line_of(" not in line:
                return i
    raise AssertionError(pattern)


# ---------------------------------------------------------------------------------------
# Vocabulary


def test_every_minko_operation_exists_as_function_and_method():
    names = (
        "add subtract multiply divide negate reciprocal fractional floor absolute sign "
        "saturate min max clamp power exp sqrt rsqrt sin cos tan dot_product3 dot_product4 "
        "cross_product normalize length reflect multiply4x4 multiply3x3 less_than "
        "greater_equal greater_than less_equal equal not_equal mix smoothstep float2 float3 "
        "float4 interpolate sample_texture kill get_named_parameter param "
        "get_vertex_attribute"
    ).split()
    for n in names:
        assert callable(getattr(sl, n)), n
        assert callable(getattr(js.Shader, n)), n
    for b in (
        "vertex_position vertex_normal vertex_uv vertex_rgb camera_local_position "
        "local_to_screen_matrix local_to_world_matrix world_to_screen_matrix viewport_size time"
    ).split():
        assert isinstance(getattr(sl, b), sl.Value), b


def test_sizes_of_results():
    v3 = sl.float3(1.0, 2.0, 3.0)
    assert sl.dot_product3(v3, v3).size == 1
    assert sl.cross_product(v3, v3).size == 3
    assert sl.multiply4x4(sl.vertex_position, sl.local_to_screen_matrix).size == 4
    assert sl.multiply3x3(v3, sl.local_to_world_matrix).size == 3
    assert sl.float4(v3, 1.0).size == 4
    assert sl.float4(sl.vertex_position, 1.0).size == 4  # truncated, as in Minko
    assert sl.float3(0.5).size == 3  # a scalar is replicated
    assert (v3 * 2.0 + 1.0).size == 3
    assert sl.vertex_position.xyz.size == 3 and sl.vertex_rgb.r.size == 1
    assert sl.vertex_position.xyzw.size == 4 and v3[1:].size == 2


def test_swizzle_write_and_in_place_methods_rebind():
    v = sl.float4(1.0, 2.0, 3.0, 4.0)
    before = v.node
    v.xy = sl.float2(5.0, 6.0)
    assert v.node is not before and v.node.op == "overwrite"
    n = sl.float3(3.0, 0.0, 4.0)
    same = n.normalize()
    assert same is n and n.node.op == "normalize"
    x = sl.param("x", 1.0)
    x.increment_by(2.0)
    x.scale_by(3.0)
    x.decrement_by(1.0)
    assert x.node.op == "subtract"


def test_builtins_are_fresh_values():
    a = sl.vertex_normal
    a.normalize()
    assert sl.vertex_normal.node.op == "attribute"  # the shared built-in is untouched


def test_parameters_defaults_and_kinds():
    def col(s):
        thick = s.get_named_parameter("thickness", 0.04)
        levels = s.param("levels", 6)
        ld = s.param("light direction", (1.0, -1.0, 0.0))
        arr = s.param("amplitude", np.array([0.1, 0.2, 0.3, 0.4, 0.5]))
        return s.float4(thick + levels + ld.x + arr[4], 0.0, 0.0, 1.0)

    shader = build(basic_pos, col)
    assert shader.parameters == {
        "thickness": 0.04,
        "levels": 6,
        "light_direction": (1.0, -1.0, 0.0),
        "amplitude": (0.1, 0.2, 0.3, 0.4, 0.5),
    }
    info = shader.parameter_info
    assert info["levels"].integer and not info["thickness"].integer
    assert info["amplitude"].size == 5


def test_vertex_attribute_components():
    assert sl.get_vertex_attribute("XY").size == 2
    assert sl.get_vertex_attribute("RGBA").size == 4
    assert sl.get_vertex_attribute("weights", size=3).size == 3
    comp = js.VertexComponent.create(["w1", "w2", "w3"], name="wire")
    assert sl.get_vertex_attribute(comp).size == 3


# ---------------------------------------------------------------------------------------
# Graph-build errors: raised while the graph is built, naming the user's line and the fix


def test_error_mismatched_components_names_line_and_fix():
    with pytest.raises(js.ShaderGraphError) as e:
        sl.float3(1.0, 2.0, 3.0) + sl.float2(1.0, 2.0)  # MISMATCH-LINE
    msg = str(e.value)
    assert f"test_dsl.py:{line_of('# MISMATCH-LINE')}" in msg
    assert "cannot add float3 and float2" in msg and "take .xy" in msg


def test_error_vertex_attribute_in_fragment_stage():
    def col(s):
        return s.float4(s.get_vertex_attribute("NORMAL"), 1.0)  # FRAG-ATTR-LINE

    with pytest.raises(js.ShaderGraphError, match="read in the fragment stage") as e:
        build(basic_pos, col).program
    assert f"test_dsl.py:{line_of('# FRAG-ATTR-LINE')}" in str(e.value)
    assert "interpolate" in str(e.value)


def test_error_vertex_value_used_in_fragment_without_interpolate():
    def col(s):
        return s.float4(s.vertex_normal * 0.5, 1.0)  # NO-INTERP-LINE

    with pytest.raises(js.ShaderGraphError, match="vertex-stage value") as e:
        build(basic_pos, col).program
    assert f"test_dsl.py:{line_of('# NO-INTERP-LINE')}" in str(e.value)


def test_error_returning_vertex_value_as_colour():
    class S(js.Shader):
        def output_position(self):
            self._c = self.get_vertex_attribute("RGB")
            return basic_pos(self)

        def output_color(self):
            return self._c

    with pytest.raises(js.ShaderGraphError, match="returned a vertex-stage value"):
        S().program


def test_error_sample_texture_and_kill_in_vertex_stage():
    def pos_tex(s):
        s.sample_texture("diffuse", s.vertex_uv)  # VS-TEX-LINE
        return basic_pos(s)

    with pytest.raises(js.ShaderGraphError, match="sample_texture.*vertex stage") as e:
        build(pos_tex, lambda s: s.float4(1.0)).program
    assert f"test_dsl.py:{line_of('# VS-TEX-LINE')}" in str(e.value)

    def pos_kill(s):
        s.kill(s.vertex_position.x)
        return basic_pos(s)

    with pytest.raises(js.ShaderGraphError, match="kill.*outside the fragment stage"):
        build(pos_kill, lambda s: s.float4(1.0)).program


def test_error_python_if_on_shader_value():
    def col(s):
        x = s.param("x", 0.5)
        if x > 0.2:  # IF-LINE
            return s.float4(1.0)
        return s.float4(0.0)

    with pytest.raises(js.ShaderGraphError, match="Python truth value") as e:
        build(basic_pos, col).program
    assert f"test_dsl.py:{line_of('# IF-LINE')}" in str(e.value)
    assert "mix(" in str(e.value)


def test_error_wrong_output_sizes():
    with pytest.raises(js.ShaderGraphError, match="output_position\\(\\) returned a float3"):
        build(lambda s: s.vertex_position.xyz, lambda s: s.float4(1.0)).program
    with pytest.raises(js.ShaderGraphError, match="output_color\\(\\) returned a float2"):
        build(basic_pos, lambda s: s.float2(1.0, 1.0)).program


def test_error_misc_messages():
    with pytest.raises(js.ShaderGraphError, match="float4\\(...\\) got 3 = 3 components"):
        sl.float4(sl.float3(1.0, 2.0, 3.0))
    with pytest.raises(js.ShaderGraphError, match="component 3 does not exist in a float3"):
        sl.float3(1.0, 2.0, 3.0).w
    with pytest.raises(js.ShaderGraphError, match="multiply4x4. needs the matrix"):
        sl.multiply4x4(sl.vertex_position, sl.float4(1.0))
    with pytest.raises(js.ShaderGraphError, match="custom vertex attribute 'w' needs"):
        sl.get_vertex_attribute("w")
    with pytest.raises(js.ShaderGraphError, match="`filter` 'cubic' is not one of"):
        sl.sample_texture("t", sl.float2(0.0, 0.0), filter="cubic")
    with pytest.raises(js.ShaderGraphError, match="cannot use str"):
        sl.float3(1.0, 2.0, 3.0) * "two"
    with pytest.raises(js.ShaderGraphError, match="cannot be iterated"):
        a, b = sl.float2(1.0, 2.0)
    with pytest.raises(js.ShaderGraphError, match="declared twice with different types"):
        build(basic_pos, lambda s: s.float4(s.param("k", 1.0) + s.param("k", (1.0, 2.0)).x)).program


class _TypoShader(js.Shader):
    def output_position(self):
        return self.float4(self.vertex_positon, 1.0)  # user-error: attribute typo

    def output_color(self):
        return self.float4(1.0, 0.0, 0.0, 1.0)


class _ModuleTypoShader(js.Shader):
    def output_position(self):
        return self.float4(self.vertex_position, 1.0)

    def output_color(self):
        return sl.float4(sl.vertex_xyz, 1.0)  # user-error: no such built-in of sl


class _DividingShader(js.Shader):
    def output_position(self):
        return self.float4(self.vertex_position, 1.0 / 0)  # user-error: zero division

    def output_color(self):
        return self.float4(1.0, 0.0, 0.0, 1.0)


class _FallbackShader(_TypoShader):
    """A subclass with its own `__getattr__`: Python asks it when a property raises
    AttributeError; it must not answer for the failed graph build."""

    settings = {"colour": (1.0, 0.0, 0.0, 1.0)}

    def __getattr__(self, name):
        try:
            return self.settings[name]
        except KeyError:
            raise AttributeError(f"no setting {name!r}") from None


_USER_ERRORS = [
    (_TypoShader, AttributeError, "'vertex_positon'", "attribute typo"),
    (_ModuleTypoShader, AttributeError, "jaxshade.sl has no attribute 'vertex_xyz'", "no such"),
    (_DividingShader, ZeroDivisionError, "division by zero", "zero division"),
    (_FallbackShader, AttributeError, "no setting 'vertex_positon'", "attribute typo"),
]
_USER_ERROR_ACCESS = {
    "render": lambda s: js.render(s, js.meshes.triangle(), size=(4, 4)),
    "program": lambda s: s.program,
    "parameters": lambda s: s.parameters,
    "parameter_info": lambda s: s.parameter_info,
    "fit": lambda s: js.fit.fit(s, js.meshes.triangle(), None, np.zeros((4, 4, 4)), []),
}


@pytest.mark.parametrize("access", sorted(_USER_ERROR_ACCESS))
@pytest.mark.parametrize("cls, exc, message, marker", _USER_ERRORS, ids=lambda x: None)
def test_errors_of_the_users_own_methods_reach_the_user_unchanged(
    cls, exc, message, marker, access
):
    """An exception raised by output_position / output_color (a typo is an
    AttributeError) is the user's own, with the user's line last in its traceback: never
    "`shader` must be a jaxshade.Shader instance", never hidden by a `__getattr__`."""
    import traceback

    shader = cls()
    with pytest.raises(exc) as info:
        _USER_ERROR_ACCESS[access](shader)
    assert type(info.value) is exc
    assert message in str(info.value)
    assert "must be a jaxshade.Shader" not in str(info.value)
    frames = traceback.extract_tb(info.value.__traceback__)
    user = line_of(f"# user-error: {marker}")
    # the user's line is last, or followed by the `__getattr__` hook that raised
    last = [(f.filename, f.lineno) for f in frames[-3:]]
    assert (HERE, user) in last, (user, frames)
    # the next access builds again and fails the same way (nothing half-cached)
    with pytest.raises(exc, match=re.escape(message)):
        shader.program


def test_a_shaders_own_getattr_still_answers_other_names():
    s = _FallbackShader()
    with pytest.raises(AttributeError, match="no setting 'vertex_positon'"):
        s.program
    assert s.colour == (1.0, 0.0, 0.0, 1.0)
    with pytest.raises(AttributeError, match="no setting 'anything'"):
        s.anything  # noqa: B018


def test_only_non_shaders_are_called_non_shaders():
    for bad in (_TypoShader, "cel-shading", object(), None):
        with pytest.raises(TypeError, match="must be a jaxshade.Shader instance"):
            js.render(bad, js.meshes.triangle(), size=(4, 4))  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------
# Compiler: CSE, folding, hoisting, listing


def test_common_subexpressions_are_merged():
    def col(s):
        n1 = s.normalize(s.interpolate(s.vertex_normal))
        n2 = s.normalize(s.interpolate(s.vertex_normal))  # the same expression again
        return s.float4(n1 + n2, 1.0)

    prog = build(basic_pos, col).program
    ops = [i.op for i in prog.instrs]
    assert ops.count("normalize") == 1 and ops.count("interpolate") == 1
    assert len(prog.varyings) == 1


def test_constants_are_folded():
    def col(s):
        k = s.sqrt(s.float1(16.0)) * 2.0 + 1.0  # all constant: folds to 9
        return s.float4(k, k, k, 1.0)

    prog = build(basic_pos, col).program
    consts = [i for i in prog.instrs if i.op == "const"]
    assert any(i.attrs == (9.0,) for i in consts)
    assert not any(i.op in ("sqrt", "multiply", "add") for i in prog.instrs)


def test_uniform_only_subexpressions_are_hoisted_to_once_per_draw():
    def col(s):
        light = s.normalize(s.param("light", (1.0, 2.0, 2.0)))  # uniform only
        n = s.normalize(s.interpolate(s.vertex_normal))
        return s.float4(s.dot_product3(light, n), 0.0, 0.0, 1.0)

    prog = build(basic_pos, col).program
    stage = {i.op: i.stage for i in prog.instrs}
    assert stage["param"] == "uniform"
    normalizes = [i for i in prog.instrs if i.op == "normalize"]
    assert sorted(i.stage for i in normalizes) == ["fragment", "uniform"]
    env = eval_uniforms(prog, {"light": jnp.array([1.0, 2.0, 2.0])}, _dummy_builtins())
    light_id = next(i.out for i in normalizes if i.stage == "uniform")
    np.testing.assert_allclose(env[light_id], [1 / 3, 2 / 3, 2 / 3], rtol=1e-6)


def _dummy_builtins():
    from jaxshade._ops import UNIFORM_BUILTINS

    return {k: jnp.zeros((n,), jnp.float32) for k, n in UNIFORM_BUILTINS.items()}


def test_same_graph_compiles_to_equal_programs():
    class A(js.Shader):
        def output_position(self):
            return basic_pos(self)

        def output_color(self):
            return self.float4(self.param("c", 0.5))

    assert A().program == A().program and hash(A().program) == hash(A().program)


def test_listing_shows_stages_and_names():
    from shaders import Lambert

    text = Lambert().listing()
    for part in (
        "uniform stage (once per draw)",
        "vertex stage (per vertex)",
        "fragment stage (per pixel)",
        "param 'light_direction'",
        "attribute NORMAL",
        "interpolate(%",
        "color    = %",
    ):
        assert part in text, part
    assert re.search(r"%\d+\s+float4\s+= multiply4x4", text)


def test_vertex_stage_evaluates_one_vertex():
    """The DSL's vertex function on plain arrays: Minko's multiply4x4 is v x M."""

    class S(js.Shader):
        def output_position(self):
            m = self.param("m", np.arange(16.0))
            return self.multiply4x4(self.vertex_position, m)

        def output_color(self):
            return self.float4(1.0)

    prog = S().program
    uni = eval_uniforms(prog, {"m": jnp.arange(16.0)}, _dummy_builtins())
    pos, _ = eval_vertex(prog, uni, {"XYZ": jnp.array([1.0, 2.0, 3.0])}, jnp.int32(0))
    expected = np.array([1.0, 2.0, 3.0, 1.0]) @ np.arange(16.0).reshape(4, 4)
    np.testing.assert_allclose(pos, expected)


def test_step_surrogate_forward_exact_and_derivative_box():
    from jaxshade import _lower

    x = jnp.linspace(-1.0, 1.0, 9)
    np.testing.assert_array_equal(_lower.step(x, 0.5), (np.asarray(x) > 0).astype(np.float32))
    d = jax.vmap(jax.grad(lambda v: _lower.step(v, jnp.float32(0.5))))(x)
    np.testing.assert_allclose(d, np.where(np.abs(np.asarray(x)) < 0.25, 2.0, 0.0))
    f = jax.vmap(jax.grad(lambda v: _lower.floor(v, jnp.float32(0.2))))(jnp.array([0.95, 1.5]))
    np.testing.assert_allclose(f, [5.0, 0.0])


def test_graph_first_built_inside_a_jit_trace():
    """Constant folding runs on the CPU even when the graph is built while tracing."""

    class S(js.Shader):
        def output_position(self):
            return self.float4(self.vertex_position.xyz, 1.0)

        def output_color(self):
            return self.float4(self.float2(0.5, 0.25) * 2.0, 0.0, 1.0)

    img = jax.jit(lambda t: js.render(S(), js.meshes.quad(2.0), size=(8, 8), time=t))(0.0)
    np.testing.assert_allclose(img[4, 4], [1.0, 0.5, 0.0, 1.0])
