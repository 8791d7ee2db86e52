#version 330 core
// Rogue hairs (whiskers, tufts; ch. 3.2.2): one instanced triangle strip per whisker, its
// 8 points at u = i/7 placed by the shells' bend (eqs. 3.14-3.16) under the root vertex's
// force, widened to `width` pixels across the screen, and lit per vertex with the
// Kajiya-Kay terms (eqs. 2.2/2.4, with the listing's Lambert and ambient) of shading.glsl.
#include "shading.glsl"

uniform mat4 view_projection;
uniform vec4 eye;        // w = 1: eye position; w = 0: unit direction to the eye
uniform vec4 light;      // w = 1: light position; w = 0: unit direction to the light
uniform vec3 light_colour;
uniform vec4 bend;
uniform vec2 viewport;   // pixels
uniform float exposure;
uniform sampler2D forces;
uniform LightingWeights weights;

in vec3 in_root;
in vec3 in_direction;
in float in_length;
in vec3 in_colour;
in float in_width;       // pixels
in int in_vertex;        // the root's model vertex, for its force

out vec3 v_colour;

const int POINTS = 8;

void main() {
    int width = textureSize(forces, 0).x;
    vec3 wind = texelFetch(forces, ivec2(in_vertex % width, in_vertex / width), 0).xyz;
    float u = float(gl_VertexID / 2) / float(POINTS - 1);
    float side = (gl_VertexID % 2 == 0) ? -0.5 : 0.5;
    vec3 p = in_root + bend_offset(in_direction, wind, u, in_length, bend);
    vec3 b; float f;
    local_bend(wind, in_direction, b, f);
    vec2 ends = bend_end_point(f, bend);
    vec3 T = bent_hair_direction(in_direction, b, u, ends.x, ends.y);

    vec4 clip = view_projection * vec4(p, 1.0);
    vec4 ahead = view_projection * vec4(p + T * max(in_length, 1e-6) * 0.05, 1.0);
    vec2 along = (ahead.xy / ahead.w - clip.xy / clip.w) * viewport;
    vec2 across = normalize(vec2(-along.y, along.x) + vec2(1e-9, 0.0));
    clip.xy += across * side * in_width / viewport * 2.0 * clip.w;
    gl_Position = clip;

    vec3 L = safe_normalize(light.w > 0.5 ? light.xyz - p : light.xyz);
    vec3 V = safe_normalize(eye.w > 0.5 ? eye.xyz - p : eye.xyz);
    // h = 1, density 0: no fur-over-fur shadow on a hair that stands out of the fur.
    v_colour = in_colour * fur_light(T, L, V, 1.0, 0.0, weights, light_colour, false) * exposure;
}
