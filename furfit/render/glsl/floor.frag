#version 330 core
// The fill-rate floor of `furfit bench viewer`: the same geometry, blending and overdraw
// as the fur and skin programs with the cheapest possible fragment work.
out vec4 frag_colour;
void main() { frag_colour = vec4(0.5, 0.4, 0.3, 0.5); }
