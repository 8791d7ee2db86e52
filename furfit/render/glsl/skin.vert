#version 330 core
// The base mesh (skin), drawn first with depth writes on.
#include "shading.glsl"
#ifdef SKINNING
#include "skinning.glsl"
#endif

uniform mat4 view_projection;
uniform vec4 light;      // w = 1: position; w = 0: unit direction to the light

in vec3 in_position;
in vec3 in_normal;
in vec2 in_fur_uv;
in vec2 in_colour_uv;
in float in_type;        // 0 = bald, 1..3 = fur type

out vec2 v_fur_uv;
out vec2 v_colour_uv;
out vec3 v_normal;
out vec3 v_to_light;
out vec3 v_existence;    // per fur type 1..3, interpolated: which type's roots make pores here
out vec3 v_world;

void main() {
#ifdef SKINNING
    mat4 skin = skin_matrix();  // an animated model (issue 19)
    vec3 position = (skin * vec4(in_position, 1.0)).xyz;
    vec3 normal = skin_normal_matrix(skin) * in_normal;
#else
    vec3 position = in_position;
    vec3 normal = in_normal;
#endif
    gl_Position = view_projection * vec4(position, 1.0);
    v_world = position;
    v_fur_uv = in_fur_uv;
    v_colour_uv = in_colour_uv;
    v_normal = normal;
    v_to_light = light.w > 0.5 ? light.xyz - position : light.xyz;
    v_existence = vec3(equal(vec3(in_type), vec3(1.0, 2.0, 3.0)));
}
