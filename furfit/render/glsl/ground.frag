#version 330 core
// The floor: ground_colour * (ambient + direct * N.L * shadow), N = +y.
#include "shading.glsl"
#include "shadow.glsl"
uniform vec4 light;      // w = 1: position; w = 0: unit direction to the light
uniform vec3 light_colour;
uniform vec3 ground_colour;
uniform float exposure;
uniform LightingWeights weights;
in vec3 v_world;
out vec4 frag_colour;
void main() {
    vec3 L = safe_normalize(light.w > 0.5 ? light.xyz - v_world : light.xyz);
    float direct = (weights.diffuse + weights.lambert + weights.specular) * max(L.y, 0.0);
    vec3 lit = vec3(weights.ambient) + direct * light_colour * shadow_visibility(v_world);
    frag_colour = vec4(ground_colour * lit * exposure, 1.0);
}
