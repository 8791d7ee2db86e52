#version 330 core
// Skin: skin_colour * skin texture * skin_light(N, L, root alpha) * exposure, the root
// alpha (pores, ch. 3.2.3) read from the lowest shell of each type present here.
#include "shading.glsl"
#ifdef SHADOW_MAP
#include "shadow.glsl"
#endif

uniform sampler2D roots;         // lowest-shell alpha of fur types 1, 2, 3 in R, G, B
uniform sampler2D skin_map;      // RGB skin texture over the colour coordinates
uniform vec3 skin_colour;
uniform vec3 light_colour;
uniform float exposure;
uniform LightingWeights weights;

in vec2 v_fur_uv;
in vec2 v_colour_uv;
in vec3 v_normal;
in vec3 v_to_light;
in vec3 v_existence;
in vec3 v_world;

out vec4 frag_colour;

void main() {
    float root = dot(v_existence, texture(roots, v_fur_uv).rgb);
#ifdef SHADOW_MAP
    vec3 lit = skin_light(safe_normalize(v_normal), safe_normalize(v_to_light), root, weights, light_colour * shadow_visibility(v_world));
#else
    vec3 lit = skin_light(safe_normalize(v_normal), safe_normalize(v_to_light), root, weights, light_colour);
#endif
    frag_colour = vec4(skin_colour * texture(skin_map, v_colour_uv).rgb * lit * exposure, 1.0);
}
