"""``glsl/shading.glsl`` is the line-for-line mirror of ``furfit.render._shading`` (and of
the bend of ``furfit.model._bend``): evaluate every function on the GPU (llvmpipe) at random
inputs and compare with the JAX definition."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from furfit.model import BendCoefficients, bend_offset
from furfit.render import _shading as sh

SHADING_GLSL = Path(__file__).resolve().parent.parent / "furfit" / "render" / "glsl" / "shading.glsl"
SIDE = 16  # 256 random cases per function

VERTEX = """#version 330 core
void main() {
    vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}
"""

FRAGMENT = """#version 330 core
{shading}
uniform sampler2D input_a;  // T.xyz, h
uniform sampler2D input_b;  // L.xyz, d
uniform sampler2D input_c;  // V.xyz, unused
uniform LightingWeights weights;
uniform vec4 coefficients;
uniform int which;
out vec4 result;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 a = texelFetch(input_a, p, 0), b = texelFetch(input_b, p, 0), c = texelFetch(input_c, p, 0);
    vec3 T = a.xyz, L = b.xyz, V = c.xyz;
    float h = a.w, d = b.w;
    vec3 colour = vec3(1.0, 0.7, 0.4);
    vec3 H = half_vector(L, V);
    if (which == 0) result = vec4(fur_light(T, L, V, h, d, weights, colour, false), 0.0);
    else if (which == 1) result = vec4(fur_light(T, L, V, h, d, weights, colour, true), 0.0);
    else if (which == 2) result = vec4(skin_light(T, L, h, weights, colour), 0.0);
    else if (which == 3) result = vec4(kajiya_diffuse(T, L), kajiya_specular(T, H, weights.exponent), lambert_term(T, L), light_factor(T, L));
    else if (which == 4) result = vec4(fur_over_fur_shadow(h, d, light_factor(T, L), false), fur_over_fur_shadow(h, d, light_factor(T, L), true),
                                       object_over_fur_shadow(T, L, weights.shell_shadow_offset), existence_threshold(h, d));
    else if (which == 5) result = vec4(bent_hair_direction(T, L, h, 0.3 + d, 1.0 - d), 0.0);
    else if (which == 6) result = vec4(hair_tangent(V, L, cross(T, L), T), 0.0);
    else if (which == 7) result = vec4(decode_normal(V * 0.5 + 0.5), 0.0);
    else if (which == 8) result = vec4(bend_offset(T, 1.5 * L, h, 10.0 * d, coefficients), 0.0);
    else result = vec4(root_occlusion(2.0 * h - 0.5, d), root_occlusion(h, weights.occlusion), 0.0, 0.0);
}
"""


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(7)
    n = SIDE * SIDE
    T, L, V = _unit(rng, n), _unit(rng, n), _unit(rng, n)
    # Bias V and L towards T's side so that highlights (eq. 2.4) are not all ~0.
    V[: n // 2] = (V[: n // 2] + T[: n // 2]) / np.linalg.norm(V[: n // 2] + T[: n // 2], axis=-1, keepdims=True)
    h, d = rng.uniform(0.0, 1.0, n), rng.uniform(0.1, 1.0, n)
    return T.astype(np.float32), L.astype(np.float32), V.astype(np.float32), h.astype(np.float32), d.astype(np.float32)


WEIGHTS = sh.LightingWeights(ambient=0.15, diffuse=0.4, lambert=0.1, specular=0.3, exponent=12.0, shell_shadow_offset=0.45, fin_shadow_offset=0.65, pore_darkening=0.3, occlusion=0.35)
COEFFICIENTS = BendCoefficients(a=0.8, b=0.2, c=0.05, d=0.3)


def _evaluate_glsl(ctx, cases, which):
    T, L, V, h, d = cases
    prog = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT.replace("{shading}", SHADING_GLSL.read_text()))
    textures = []
    for unit, data in enumerate((np.c_[T, h], np.c_[L, d], np.c_[V, np.zeros_like(h)])):
        texture = ctx.texture((SIDE, SIDE), 4, np.ascontiguousarray(data, np.float32).tobytes(), dtype="f4")
        texture.filter = (0x2600, 0x2600)  # GL_NEAREST
        texture.use(unit)
        textures.append(texture)
    for unit, name in enumerate(("input_a", "input_b", "input_c")):
        prog[name].value = unit
    for field in ("ambient", "diffuse", "lambert", "specular", "exponent", "shell_shadow_offset", "fin_shadow_offset", "pore_darkening", "occlusion"):
        if f"weights.{field}" in prog:
            prog[f"weights.{field}"].value = float(getattr(WEIGHTS, field))
    if "coefficients" in prog:
        prog["coefficients"].value = COEFFICIENTS.as_tuple()
    prog["which"].value = which
    target = ctx.texture((SIDE, SIDE), 4, dtype="f4")
    fbo = ctx.framebuffer([target])
    vao = ctx.vertex_array(prog, [])
    try:
        fbo.use()
        fbo.clear()
        vao.render(vertices=3)
        return np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(-1, 4)
    finally:
        # Never leave a released framebuffer bound: moderngl would re-bind it later.
        ctx.detect_framebuffer(0).use()
        for resource in (vao, fbo, target, prog, *textures):
            resource.release()


def _reference(cases, which):
    T, L, V, h, d = (jnp.asarray(a) for a in cases)
    colour = jnp.array([1.0, 0.7, 0.4])
    H = sh.half_vector(L, V)
    F = sh.light_factor(T, L)
    if which == 0:
        return sh.fur_light(T, L, V, h, d, WEIGHTS, colour)
    if which == 1:
        return sh.fur_light(T, L, V, h, d, WEIGHTS, colour, fin=True)
    if which == 2:
        return sh.skin_light(T, L, h, WEIGHTS, colour)
    if which == 3:
        return jnp.stack([sh.kajiya_diffuse(T, L), sh.kajiya_specular(T, H, WEIGHTS.exponent), sh.lambert(T, L), F], -1)
    if which == 4:
        return jnp.stack([sh.fur_over_fur_shadow(h, d, F), sh.fur_over_fur_shadow(h, d, F, fin=True),
                          sh.object_over_fur_shadow(T, L, WEIGHTS.shell_shadow_offset), sh.existence_threshold(h, d)], -1)  # fmt: skip
    if which == 5:
        return sh.bent_hair_direction(T, L, h, 0.3 + d, 1.0 - d)
    if which == 6:
        return sh.hair_tangent(V, L, jnp.cross(T, L), T)
    if which == 7:
        return sh.decode_normal(V * 0.5 + 0.5)
    if which == 8:
        return bend_offset(T, 1.5 * L, h, 10.0 * d, COEFFICIENTS)
    return jnp.stack([sh.root_occlusion(2.0 * h - 0.5, d), sh.root_occlusion(h, WEIGHTS.occlusion)], -1)


NAMES = ["fur_light", "fur_light_fin", "skin_light", "kajiya_terms", "shadows_existence", "bent_hair_direction", "hair_tangent", "decode_normal", "bend_offset", "root_occlusion"]


@pytest.mark.parametrize("which", range(len(NAMES)), ids=NAMES)
def test_glsl_mirror_matches_jax(gl_ctx, cases, which):
    expected = np.asarray(_reference(cases, which))
    got = _evaluate_glsl(gl_ctx, cases, which)[:, : expected.shape[-1]]
    np.testing.assert_allclose(got, expected, rtol=2e-4, atol=2e-5)
    assert np.ptp(expected) > 0.05  # the cases exercise the function, not a constant
