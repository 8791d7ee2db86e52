// furfit shading: the GLSL mirror of furfit/render/_shading.py and furfit/model/_bend.py.
// Keep the two in step function by function; tests compare them. Equation numbers refer
// to docs/equations.md. Included (prepended after #version) by the shell, fin and whisker shaders.

struct LightingWeights {
    float ambient;
    float diffuse;              // Kajiya-Kay, eq. 2.2
    float lambert;              // the listing's "ddiffuse"
    float specular;             // Kajiya-Kay, eq. 2.4
    float exponent;
    float shell_shadow_offset;  // eq. 5.1, shells
    float fin_shadow_offset;    // eq. 5.1, fins
    float pore_darkening;
    float occlusion;            // root-to-tip occlusion (beyond the thesis), root_occlusion
};

// v / sqrt(max(|v|^2, 1e-12)), written with inversesqrt: one multiply per component, not three divisions.
vec3 safe_normalize(vec3 v) { return v * inversesqrt(max(dot(v, v), 1e-12)); }

// Eq. 2.1
vec3 project_to_normal_plane(vec3 L, vec3 T) { return L - dot(T, L) * T; }
// Eq. 2.2
float kajiya_diffuse(vec3 T, vec3 L) { return max(dot(project_to_normal_plane(L, T), L), 0.0); }
// Eq. 2.3
vec3 half_vector(vec3 L, vec3 V) { return safe_normalize(L + V); }
// Eq. 2.4 (listing form)
float kajiya_specular(vec3 T, vec3 H, float n) {
    float base = max(dot(project_to_normal_plane(H, T), H), 0.0);
    return base > 0.0 ? exp(n * log(max(base, 1e-30))) : 0.0;
}
float lambert_term(vec3 T, vec3 L) { return max(dot(T, L), 0.0); }
// Eq. 3.3 (listing form)
float light_factor(vec3 T, vec3 L) { return 1.0 - max(dot(T, L), 0.0); }
// Eq. 3.4: clamp to [1 - d, 1] on shells, [0, 1] on fins
float fur_over_fur_shadow(float h, float density, float F, bool fin) {
    float raw = F > 1e-6 ? (4.0 * h / max(density, 1e-6) - 3.0 * F) / F : 1.0;
    return clamp(raw, fin ? 0.0 : 1.0 - density, 1.0);
}
// Eq. 2.5 (Banks): light from s_min at the root to 1 at the tip
float banks_shadow(float h, float s_min) { return h * (1.0 - s_min) + s_min; }
// The fur-over-fur term of fur_light: eq. 3.4, or with BANKS_SHADOW eq. 2.5 (Smin = 1 - d)
float self_shadow(float h, float density, vec3 T, vec3 L, bool fin) {
#ifdef BANKS_SHADOW
    return banks_shadow(h, 1.0 - density);
#else
    return fur_over_fur_shadow(h, density, light_factor(T, L), fin);
#endif
}
// Eq. 5.1 (listing form)
float object_over_fur_shadow(vec3 T, vec3 L, float offset) { return clamp(dot(L, T) + offset, 0.0, 1.0); }

// Root-to-tip occlusion (beyond the thesis): 1 - strength (1 - h); strength 0 gives exactly 1
float root_occlusion(float h, float strength) { return 1.0 - strength * (1.0 - clamp(h, 0.0, 1.0)); }

vec3 fur_light(vec3 T, vec3 L, vec3 V, float h, float density, LightingWeights w, vec3 light_colour, bool fin) {
    float D = kajiya_diffuse(T, L);
    float S = kajiya_specular(T, half_vector(L, V), w.exponent);
    float shadow = min(self_shadow(h, density, T, L, fin),
                       object_over_fur_shadow(T, L, fin ? w.fin_shadow_offset : w.shell_shadow_offset));
    float direct = w.diffuse * D + w.lambert * lambert_term(T, L) + w.specular * S;
    return (vec3(w.ambient) + direct * shadow * light_colour) * root_occlusion(h, w.occlusion);
}

vec3 skin_light(vec3 N, vec3 L, float root_alpha, LightingWeights w, vec3 light_colour) {
    float direct = (w.diffuse + w.lambert + w.specular) * max(dot(N, L), 0.0);
    return (vec3(w.ambient) + direct * light_colour) * (1.0 - w.pore_darkening * root_alpha);
}

// Eq. 3.5 (listing form)
float existence_threshold(float e, float dominance) { return max(2.0 - 2.0 * (1.0 - e) / max(dominance, 1e-6), 0.0); }

vec3 hair_tangent(vec3 n, vec3 tangent_u, vec3 tangent_v, vec3 hair_direction) {
    return safe_normalize(n.x * tangent_u + n.y * tangent_v + n.z * hair_direction);
}

vec3 bent_hair_direction(vec3 T, vec3 b, float u, float wind_factor, float hair_factor) {
    return safe_normalize(T * (2.0 * hair_factor * u + 1.0 - 2.0 * u) + b * (2.0 * wind_factor * u));
}

vec3 decode_normal(vec3 texel) { return safe_normalize((texel - 0.5) * 2.0); }

// Bend (eqs. 2.12, 3.14-3.16): coefficients (a, b, c, d) with Wx = a f - b f^2, Hx = 1 - c f - d f^2.
void local_bend(vec3 wind, vec3 T, out vec3 b, out float force) {
    b = wind - dot(T, wind) * T;
    float magnitude = sqrt(max(dot(b, b), 1e-24));
    b = b / magnitude;  // always unit (the listing only normalised when |b| > 1; see _bend.py)
    force = min(magnitude, 1.0);
}
vec2 bend_end_point(float f, vec4 coefficients) {  // (Wx, Hx)
    return vec2(coefficients.x * f - coefficients.y * f * f, 1.0 - coefficients.z * f - coefficients.w * f * f);
}
vec3 bend_offset(vec3 T, vec3 wind, float u, float len, vec4 coefficients) {
    vec3 b; float f;
    local_bend(wind, T, b, f);
    vec2 e = bend_end_point(f, coefficients);
    float wf = e.x * u * u;
    float hf = e.y * u * u + u * (1.0 - u);
    return T * hf * len + b * wf * len;
}
