#version 330 core
// Shells and fins of one fur type, one layer (or, for the flat patch, every layer as
// instances) per draw: layer l = first_layer + gl_InstanceID. The model draws, layer by
// layer, the sub-fins below shell l (sorted far to near) and then shell l -- the thesis's
// per-layer order (ch. 5.2.3, fig. 5.7). A layer above the type set's last shell (or fin
// row) with hair, and the zero-height sub-fin of layer 0, is moved outside the clip
// volume: dropped before rasterisation, not drawn empty.
// Bend: eqs. 2.12, 3.14-3.16 through shading.glsl's bend_offset (coefficients a uniform).
// LAYER_A_DRAW (the model, one layer and one geometric shell a draw): the fragment program
// takes the layer and a shell's height from the draw's uniforms instead of a varying.
//
// Two lightings, chosen when the program is linked:
// * default, the appendix listing's: the light (eqs. 2.1-2.4, 3.3, 3.4, 5.1) is computed
//   here per vertex with T the bent hair direction, and fur.frag does one shell-map fetch,
//   the colour multiply and eq. 3.5's alpha test;
// * PER_PIXEL: T per fragment from the type set's normal map (what the thesis left
//   unfinished, ch. 5.3.1), the path the fitted patch (render_patch_gl) uses.
#include "shading.glsl"
// SHADOW_MAP: the key light's shadow map, read per vertex as the light is computed.
#if defined(SHADOW_MAP) && !defined(PER_PIXEL)
#include "shadow.glsl"
#endif
// SKINNING: an animated model, skin point, hair direction and tangents skinned (issue 19).
#ifdef SKINNING
#include "skinning.glsl"
#endif

uniform mat4 view_projection;
uniform vec4 eye;        // w = 1: eye position; w = 0: unit direction to an orthographic eye
uniform vec4 light;      // w = 1: light position; w = 0: unit direction to the light
uniform vec4 bend;       // (a, b, c, d): Wx = a f - b f^2, Hx = 1 - c f - d f^2
uniform int shells;      // S, the number of shell layers
uniform int first_layer; // layer of instance 0 (the model draws one layer per call, the patch all at once)
uniform int fin_span;    // level of detail: a sub-fin spans this many layers (0 or 1: one)
uniform int subshells;   // geometric shells per texture layer (beyond the thesis; unset = 1)
uniform int shell_layers; // shells 0 .. shell_layers - 1 have hair
uniform int fin_layers;   // sub-fins 1 .. fin_layers - 1 have hair
uniform float fur_type;  // the type drawn by this pass, 1..3
uniform sampler2D forces;  // RGBA32F, the force on model vertex i at texel (i % width, i / width);
                           // alpha: its shells' fade where it is seen edge-on (edge_fade)
uniform int edge_fade;     // 1: shells above the skin take the alpha of forces (the model's frame)
uniform float mesh_fade_out;  // 0..1: how far this draw's fur fades out (the model's and its coarse
                              // mesh's blend, ModelRenderer's level of detail; unset: 0, none)
uniform float depth_bias;  // clip-space nudge towards the eye, so shell 0 passes LEQUAL over the skin
uniform sampler2D colour_map;  // RGB fur colour over the colour coordinates
uniform vec3 fur_colour;
#ifndef PER_PIXEL
uniform vec3 light_colour;
uniform float density;   // the type set's density, eq. 3.4
uniform float exposure;
uniform LightingWeights weights;
#endif

in vec3 in_position;    // the skin point
in vec3 in_direction;   // T, the combed hair direction (unit)
in vec3 in_tangent_u;   // shells: world direction of fur u; fins: the edge direction
in vec3 in_tangent_v;   // shells: world direction of fur v; fins: the fin plane's normal
in vec2 in_fur_uv;      // shells: fur texture coordinates; fins: (x along the fin, unused)
in vec2 in_colour_uv;   // colour (skin/fur colour map) coordinates
in float in_length;     // fur length, world units
in float in_type;       // the model vertex's fur type, 0 = bald
in float in_kind;       // 0 shell vertex, 1 top of a sub-fin, 2 bottom of a sub-fin
in int in_vertex;       // model vertex index, for the force

// Few varyings: llvmpipe sets up and interpolates every one for each triangle and pixel block.
out vec4 v_fur;         // ((u, v) in the layer: shells fur uv, fins (x along the fin, height h); existence e;
                        //  fade: a fin's eq. 3.2, a shell's edge-on fade)
#ifndef LAYER_A_DRAW
flat out vec2 v_layer;  // (texture-array layer: shell l, or S the fin map; a shell's height h, -1 on fins)
#endif
out vec3 v_colour;      // per pixel: fur colour (colour map, read per vertex, ch. 3.2.3) * fur_colour;
                        // per vertex: that times the light and the exposure
#ifdef PER_PIXEL
out vec3 v_tangent_u;
out vec3 v_tangent_v;
out vec3 v_hair;        // bent hair direction at this height (eq. 3.16's derivative)
out vec3 v_to_light;    // unit, per vertex: over one triangle it turns by < 1/50 rad, so the
out vec3 v_to_eye;      // interpolated vector's length differs from 1 by < 1e-4
#endif

void main() {
#ifdef SKINNING
    mat4 skin = skin_matrix();
    vec3 root = (skin * vec4(in_position, 1.0)).xyz;
    vec3 direction = safe_normalize(mat3(skin) * in_direction);
#else
    vec3 root = in_position;
    vec3 direction = in_direction;
#endif
    int width = textureSize(forces, 0).x;
    vec4 force = texelFetch(forces, ivec2(in_vertex % width, in_vertex / width), 0);
    vec3 wind = force.xyz;
    bool fin = in_kind > 0.5;
    // Sub-shell k of m per layer: instance first_layer m + k is layer first_layer + k / m at
    // u = instance / (S m); fins once per layer.
    int m = max(subshells, 1);
    int instance = first_layer * m + gl_InstanceID;
    int layer = instance / m;
    // A sub-fin drawn with layer l spans [(l - span)/S, l/S]: the fin below shell l (ch. 3.4.3).
    int span = max(fin_span, 1);
    float u = fin ? max(float(layer - (in_kind > 1.5 ? span : 0)), 0.0) / float(shells) : float(instance) / float(shells * m);
    vec3 p = root + bend_offset(direction, wind, u, in_length, bend);
    gl_Position = view_projection * vec4(p, 1.0);
    gl_Position.z -= depth_bias * gl_Position.w;
    if (fin ? layer < 1 || layer - span >= fin_layers - 1 || instance % m != 0 : layer >= shell_layers)
        gl_Position = vec4(2.0, 2.0, 2.0, 1.0);  // every corner outside: the triangle is clipped away

    vec3 b; float f;
    local_bend(wind, direction, b, f);
    vec2 ends = bend_end_point(f, bend);
    vec3 hair = bent_hair_direction(direction, b, u, ends.x, ends.y);
    vec3 L = safe_normalize(light.w > 0.5 ? light.xyz - p : light.xyz);
    vec3 V = safe_normalize(eye.w > 0.5 ? eye.xyz - p : eye.xyz);
    // Fin alpha, the listing's form of eq. 3.2: 1 - |3 T.V|, zero well inside eq. 3.1's cut-off.
    // Shells above the skin fade out where the surface is seen edge-on (the fins cover there).
    float fade = fin ? clamp(1.0 - abs(3.0 * dot(direction, V)), 0.0, 1.0) : (edge_fade != 0 && layer >= 1 ? force.w : 1.0);
    fade *= 1.0 - mesh_fade_out;
    float existence = abs(in_type - fur_type) < 0.5 ? 1.0 : 0.0;
    v_fur = vec4(fin ? vec2(in_fur_uv.x, u) : in_fur_uv, existence, fade);
#ifndef LAYER_A_DRAW
    v_layer = vec2(fin ? float(shells) : float(layer), fin ? -1.0 : u);
#endif
    // Per vertex: fur colour maps are smooth (the thesis even dropped exact colour mapping,
    // ch. 3.2.3), and a per-fragment read would cost a texture fetch on every shell fragment.
    v_colour = fur_colour * textureLod(colour_map, in_colour_uv, 0.0).rgb;
#ifdef PER_PIXEL
    v_hair = hair;
#ifdef SKINNING
    v_tangent_u = safe_normalize(mat3(skin) * in_tangent_u);
    v_tangent_v = safe_normalize((fin ? skin_normal_matrix(skin) : mat3(skin)) * in_tangent_v);  // a fin's is its plane's normal
#else
    v_tangent_u = in_tangent_u;
    v_tangent_v = in_tangent_v;
#endif
    v_to_light = L;
    v_to_eye = V;
#else
#ifdef SHADOW_MAP
    v_colour *= fur_light(hair, L, V, u, density, weights, light_colour * shadow_visibility(p), fin) * exposure;
#else
    v_colour *= fur_light(hair, L, V, u, density, weights, light_colour, fin) * exposure;
#endif
#endif
}
