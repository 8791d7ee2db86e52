#version 330 core
// Fragment of a shell or fin: colour = colourMap * fur_light(T_pixel) * variance * exposure,
// alpha = map alpha * fin fade where eq. 3.5 lets the texel exist. Fragments with alpha 0
// are discarded before the normal map is read or the light computed (the fill-rate cost).
#include "shading.glsl"

uniform sampler2DArray shell_maps;   // RGBA8 (variance, dominance, alpha, 1); layer S is the fin map
uniform sampler2DArray normal_maps;  // RGBA8 encoded tangent-space hair direction
uniform vec3 light_colour;
uniform float density;               // the type set's density, eq. 3.4
uniform float exposure;
uniform LightingWeights weights;

in vec3 v_tex;
in vec3 v_tangent_u;
in vec3 v_tangent_v;
in vec3 v_hair;
in vec3 v_to_light;
in vec3 v_to_eye;
in vec3 v_state;
in vec3 v_colour;
flat in float v_fin;

out vec4 frag_colour;

void main() {
    // Eq. 3.5 cannot pass for any dominance d <= 1 above u = 2e: skip the texture read.
    if (v_state.y > 2.0 * v_state.x) discard;
    vec4 texel = texture(shell_maps, v_tex);
    float alpha = v_state.y <= existence_threshold(v_state.x, texel.g) ? texel.b * v_state.z : 0.0;
    if (alpha <= 0.0) discard;
    // hair_tangent normalises its result, so decode_normal's own normalisation would change nothing.
    vec3 n = (texture(normal_maps, v_tex).rgb - 0.5) * 2.0;
    vec3 T = hair_tangent(n, v_tangent_u, v_tangent_v, v_hair);
    vec3 lit = fur_light(T, v_to_light, v_to_eye, v_state.y, density, weights, light_colour, v_fin > 0.5);
    frag_colour = vec4(v_colour * lit * texel.r * exposure, alpha);
}
