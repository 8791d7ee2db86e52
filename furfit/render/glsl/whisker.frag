#version 330 core
// Whiskers are lit per vertex (the thesis had no whisker fragment program).
in vec3 v_colour;
out vec4 frag_colour;
void main() { frag_colour = vec4(v_colour, 1.0); }
