#version 330 core
// Checkerboard of the fur coordinates: `checks` squares per fur-map repeat along u and v,
// tinted by fur type (bald red, type 1 grey, 2 blue, 3 green), lit by the shared Lambert
// term of shading.glsl (both sides of a face, so holes and flipped faces stay visible).
#include "shading.glsl"

uniform vec3 to_light;   // unit, world
uniform float checks;
uniform float ambient;

in vec3 v_normal;
in vec2 v_fur_uv;
flat in float v_type;

out vec4 colour;

void main() {
    vec3 N = safe_normalize(gl_FrontFacing ? v_normal : -v_normal);
    vec2 cell = floor(v_fur_uv * checks);
    float odd = mod(cell.x + cell.y, 2.0);
    int type = int(v_type + 0.5);
    vec3 tint = type == 0 ? vec3(1.0, 0.45, 0.4) : type == 2 ? vec3(0.55, 0.7, 1.0) : type == 3 ? vec3(0.6, 1.0, 0.6) : vec3(1.0);
    vec3 base = mix(vec3(0.15), vec3(0.95), odd) * tint;
    colour = vec4(base * (ambient + (1.0 - ambient) * lambert_term(N, to_light)), 1.0);
}
