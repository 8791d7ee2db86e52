"""``glsl/shading.glsl`` against its definition ``furfit.render._shading`` (and the bend of
``furfit.model._bend``): each GLSL function evaluated by transform feedback on random inputs."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from furfit.model import THESIS_BEND, BendCoefficients, bend_offset
from furfit.model._bend import local_bend
from furfit.render import _shading as sh
from furfit.render._gl import glsl_source

N = 512
WEIGHTS = sh.LightingWeights(ambient=0.15, diffuse=0.4, lambert=0.1, specular=0.3, exponent=20.0,
                             shell_shadow_offset=0.45, fin_shadow_offset=0.65, pore_darkening=0.3)  # fmt: skip
BEND = BendCoefficients(a=0.8, b=0.2, c=0.1, d=0.3)

VERTEX = """#version 330 core
#include "shading.glsl"
uniform LightingWeights weights;
uniform vec4 bend;
in vec3 T; in vec3 L; in vec3 V; in vec3 wind; in vec4 s;  // s = (h, density, e, dominance)
out vec3 shell_light; out vec3 fin_light; out vec3 skin; out float exist; out vec3 offset; out vec3 bent;
out vec3 tangent; out vec3 decoded;
void main() {
    shell_light = fur_light(T, L, V, s.x, s.y, weights, vec3(1.0, 0.9, 0.8), false);
    fin_light = fur_light(T, L, V, s.x, s.y, weights, vec3(1.0), true);
    skin = skin_light(T, L, s.x, weights, vec3(0.7, 0.8, 0.9));
    exist = existence_threshold(s.z, s.w);
    offset = bend_offset(T, wind, s.x, 3.0 * s.y, bend);
    vec3 b; float f; local_bend(wind, T, b, f);
    vec2 ends = bend_end_point(f, bend);
    bent = bent_hair_direction(T, b, s.x, ends.x, ends.y);
    tangent = hair_tangent(V, vec3(1.0, 0.0, 0.0), vec3(0.0, 1.0, 0.0), T);
    decoded = decode_normal(wind * 0.5 + 0.5);
    gl_Position = vec4(0.0);
}
"""
OUTPUTS = ("shell_light", "fin_light", "skin", "exist", "offset", "bent", "tangent", "decoded")
WIDTHS = (3, 3, 3, 1, 3, 3, 3, 3)


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(3)
    T, L, V = _unit(rng, N), _unit(rng, N), _unit(rng, N)
    L[: N // 4] = T[: N // 4]  # light along the hair: F = 0, the shadow's guarded branch
    wind = rng.normal(scale=0.8, size=(N, 3))
    s = np.stack([rng.uniform(0, 1, N), rng.uniform(0.05, 1, N), rng.uniform(0, 1, N), rng.uniform(0.05, 1, N)], axis=1)
    return {k: v.astype(np.float32) for k, v in dict(T=T, L=L, V=V, wind=wind, s=s).items()}


@pytest.fixture(scope="module")
def glsl(_gl_context, inputs):
    ctx = _gl_context
    source = VERTEX.replace('#include "shading.glsl"', glsl_source("shading.glsl"))
    prog = ctx.program(vertex_shader=source, varyings=OUTPUTS)
    for field in ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset", "fin_shadow_offset", "pore_darkening"):
        prog[f"weights.{field}"].value = float(getattr(WEIGHTS, field))
    prog["bend"].value = BEND.as_tuple()
    data = np.concatenate([inputs[k] for k in ("T", "L", "V", "wind", "s")], axis=1)
    vbo = ctx.buffer(np.ascontiguousarray(data).tobytes())
    out = ctx.buffer(reserve=N * sum(WIDTHS) * 4)
    vao = ctx.vertex_array(prog, [(vbo, "3f 3f 3f 3f 4f", "T", "L", "V", "wind", "s")])
    fbo = ctx.simple_framebuffer((1, 1))  # a complete framebuffer bound while transforming
    fbo.use()
    vao.transform(out, vertices=N)
    result = np.frombuffer(out.read(), dtype=np.float32).reshape(N, sum(WIDTHS))
    ctx.detect_framebuffer(0).use()
    for thing in (vao, out, vbo, prog, fbo):
        thing.release()
    assert ctx.error == "GL_NO_ERROR"
    return dict(zip(OUTPUTS, np.split(result, np.cumsum(WIDTHS)[:-1], axis=1)))


def _j(x):
    return jnp.asarray(x, dtype=jnp.float32)


def test_fur_light_shell_and_fin(glsl, inputs):
    T, L, V, s = (_j(inputs[k]) for k in ("T", "L", "V", "s"))
    shell = sh.fur_light(T, L, V, s[:, 0], s[:, 1], WEIGHTS, jnp.array([1.0, 0.9, 0.8]))
    fin = sh.fur_light(T, L, V, s[:, 0], s[:, 1], WEIGHTS, jnp.ones(3), fin=True)
    np.testing.assert_allclose(glsl["shell_light"], shell, atol=2e-5)
    np.testing.assert_allclose(glsl["fin_light"], fin, atol=2e-5)
    assert np.ptp(glsl["shell_light"]) > 0.3  # the inputs exercise the formula


def test_skin_light_and_existence(glsl, inputs):
    T, L, s = (_j(inputs[k]) for k in ("T", "L", "s"))
    np.testing.assert_allclose(glsl["skin"], sh.skin_light(T, L, s[:, 0], WEIGHTS, jnp.array([0.7, 0.8, 0.9])), atol=2e-5)
    np.testing.assert_allclose(glsl["exist"][:, 0], sh.existence_threshold(s[:, 2], s[:, 3]), rtol=1e-5, atol=1e-4)


def test_bend_mirrors_model_bend(glsl, inputs):
    T, wind, s = (_j(inputs[k]) for k in ("T", "wind", "s"))
    np.testing.assert_allclose(glsl["offset"], bend_offset(T, wind, s[:, 0], 3.0 * s[:, 1], BEND), atol=2e-5)
    b, force = local_bend(wind, T)
    wind_end, hair_end = BEND.end_point(force)
    np.testing.assert_allclose(glsl["bent"], sh.bent_hair_direction(T, b, s[:, 0], wind_end, hair_end), atol=2e-5)
    assert BEND.as_tuple() != THESIS_BEND.as_tuple()  # the uniform, not the printed constants, is used


def test_tangent_and_decode(glsl, inputs):
    T, V, wind = (_j(inputs[k]) for k in ("T", "V", "wind"))
    np.testing.assert_allclose(glsl["tangent"], sh.hair_tangent(V, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]), T), atol=2e-5)
    np.testing.assert_allclose(glsl["decoded"], sh.decode_normal(wind * 0.5 + 0.5), atol=2e-5)
