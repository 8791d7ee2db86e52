#version 330 core
// Fragment of a shell or fin. Alpha = map alpha * fade (a fin's eq. 3.2, a shell's edge-on
// fade) where eq. 3.5 lets the texel exist, else the fragment is discarded, or with
// ALPHA_BLENDS_OUT (the model's vertex-lit fur, drawn without depth writes) blended with
// alpha 0, the same image, which llvmpipe draws faster. Colour:
// * default (the appendix listing's fragment program): the vertex's lit colour * variance,
//   from one fetch of the packed (variance, dominance, alpha) shell map;
// * PER_PIXEL: colour map * fur_light(T_pixel) * variance * exposure, T_pixel from the
//   normal map (read only where the texel exists).
// With HAIR_COLOURS (a coat's type set, beyond the thesis) the colour layer's RGB takes the
// variance's place in either. HAIR_COLOURS and LOD_COVERAGE are compile-time choices, not
// uniform branches: llvmpipe runs both sides of a branch on every fragment group, so a
// skipped fetch or pow still costs (the draws that need them link the program with them).
#include "shading.glsl"

uniform sampler2DArray shell_maps;   // RGBA8 (variance, dominance, alpha, 1); layer S is the fin map
#ifdef LOD_COVERAGE
// Level of detail: this layer stands for s = 2^coverage_squarings layers, (1 - a)^s by squaring;
// in a level's transition (t = |coverage_blend|) a layer the next level keeps (blend > 0)
// thickens to 2s layers' coverage and one it drops (blend < 0) fades to none, both linearly
// in t (see lod_plan): no pow per fragment.
uniform int coverage_squarings;      // 0 .. 3
uniform float coverage_blend;        // in (-1, 1)
#endif
#ifdef HAIR_COLOURS
uniform sampler2DArray colour_layers; // RGBA8 hair colour of a coat (layer S: the fin's)
#endif
#ifdef PER_PIXEL
uniform sampler2DArray normal_maps;  // RGBA8 encoded tangent-space hair direction
uniform vec3 light_colour;
uniform float density;               // the type set's density, eq. 3.4
uniform float exposure;
uniform LightingWeights weights;
#endif

in vec4 v_fur;  // (u, v in the layer; existence e; fade), see fur.vert
#ifdef LAYER_A_DRAW
uniform int shells;         // S: the fin map is layer S
uniform int first_layer;    // the shell drawn (shells: its height is first_layer / S)
uniform int drawing_fins;   // 1 while the draw is fins (their height is v_fur.y)
#else
flat in vec2 v_layer;       // (texture-array layer; a shell's height, -1 on fins)
#endif
in vec3 v_colour;
#ifdef PER_PIXEL
in vec3 v_tangent_u;
in vec3 v_tangent_v;
in vec3 v_hair;
in vec3 v_to_light;
in vec3 v_to_eye;
#endif

out vec4 frag_colour;

void main() {
#ifdef LAYER_A_DRAW
    bool fin = drawing_fins != 0;
    vec3 tex = vec3(v_fur.xy, float(fin ? shells : first_layer));
    float h = fin ? v_fur.y : float(first_layer) / float(shells);
#else
    bool fin = v_layer.y < 0.0;
    vec3 tex = vec3(v_fur.xy, v_layer.x);
    float h = fin ? v_fur.y : v_layer.y;
#endif
    vec4 texel = texture(shell_maps, tex);
    float alpha = h <= existence_threshold(v_fur.z, texel.g) ? texel.b * v_fur.w : 0.0;
#ifndef ALPHA_BLENDS_OUT
    if (alpha <= 0.0) discard;
#endif
#ifdef LOD_COVERAGE
    float clear = 1.0 - min(alpha, 0.9999);
    clear = coverage_squarings > 0 ? clear * clear : clear;
    clear = coverage_squarings > 1 ? clear * clear : clear;
    clear = coverage_squarings > 2 ? clear * clear : clear;
    // kept: 1 - a' = clear (1 - t (1 - clear)), clear to clear^2; dropped: a' = (1 - t) (1 - clear), to 0
    alpha = (1.0 - clear) * (1.0 + coverage_blend * (coverage_blend >= 0.0 ? clear : 1.0));
#endif
#ifdef HAIR_COLOURS
    vec3 hair = texture(colour_layers, tex).rgb;
#else
    vec3 hair = vec3(texel.r);
#endif
#ifdef PER_PIXEL
    // hair_tangent normalises its result, so decode_normal's own normalisation would change nothing.
    vec3 n = (texture(normal_maps, tex).rgb - 0.5) * 2.0;
    vec3 T = hair_tangent(n, v_tangent_u, v_tangent_v, v_hair);
    vec3 lit = fur_light(T, v_to_light, v_to_eye, h, density, weights, light_colour, fin);
    frag_colour = vec4(v_colour * lit * hair * exposure, alpha);
#else
    frag_colour = vec4(v_colour * hair, alpha);
#endif
}
