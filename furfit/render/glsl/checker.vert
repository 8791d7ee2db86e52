#version 330 core
// furfit inspect --sheet: the base mesh with its fur coordinates drawn as a checkerboard
// (the thesis's texture-allocation test, ch. 4.3.4, fig. 4.12).

uniform mat4 view_projection;

in vec3 in_position;
in vec3 in_normal;
in vec2 in_fur_uv;
in float in_type;        // 0 = bald, 1..3 = fur type

out vec3 v_normal;
out vec2 v_fur_uv;
flat out float v_type;  // one type per triangle (its provoking vertex)

void main() {
    gl_Position = view_projection * vec4(in_position, 1.0);
    v_normal = in_normal;
    v_fur_uv = in_fur_uv;
    v_type = in_type;
}
