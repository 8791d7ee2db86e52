// The key light's shadow map (issue 19): depth of the skin and the fur's shells seen from
// the light, orthographic. Included, under SHADOW_MAP, by the skin, fur and ground programs.
uniform sampler2DShadow shadow_map;  // depth compare <=, bilinear: 2x2 percentage-closer filter
uniform mat4 shadow_matrix;          // world -> the light's clip space
uniform float shadow_bias;           // depth (0..1) a receiver is moved towards the light

// 1 lit, 0 in shadow; points outside the map are lit.
float shadow_visibility(vec3 p) {
    vec4 q = shadow_matrix * vec4(p, 1.0);
    vec3 c = q.xyz / q.w * 0.5 + 0.5;
    if (any(lessThan(c, vec3(0.0))) || any(greaterThan(c, vec3(1.0)))) return 1.0;
    return textureLod(shadow_map, vec3(c.xy, c.z - shadow_bias), 0.0);
}
