#version 330 core
// A floor under the model that receives the key light's shadow (shown with shadows on).
uniform mat4 view_projection;
in vec3 in_position;
out vec3 v_world;
void main() {
    v_world = in_position;
    gl_Position = view_projection * vec4(in_position, 1.0);
}
