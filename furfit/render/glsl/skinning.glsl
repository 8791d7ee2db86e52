// Linear blend skinning (issue 19), the mirror of furfit/model/_skin.py's skin_vertices:
// p' = sum_k w_k K_{j_k} p with K_j = G_j IBM_j, at most four joints a vertex; directions
// (hair, tangents) are turned by the blended matrix's linear part A, normals by its cofactor
// matrix det(A) A^-T (skin_normal_matrix), and renormalised by the caller.
// Included, under SKINNING, by skin.vert and fur.vert.
uniform sampler2D joint_matrices;  // RGBA32F, 4 x J: texel (c, j) is column c of joint j's K_j
in ivec4 in_joints;                // the GL vertex's model vertex's joints (0-based)
in vec4 in_weights;                // their weights, summing to 1

mat4 joint_matrix(int j) {
    return mat4(texelFetch(joint_matrices, ivec2(0, j), 0), texelFetch(joint_matrices, ivec2(1, j), 0),
                texelFetch(joint_matrices, ivec2(2, j), 0), texelFetch(joint_matrices, ivec2(3, j), 0));
}

mat4 skin_matrix() {
    return in_weights.x * joint_matrix(in_joints.x) + in_weights.y * joint_matrix(in_joints.y)
         + in_weights.z * joint_matrix(in_joints.z) + in_weights.w * joint_matrix(in_joints.w);
}

// The cofactor matrix of the skin matrix's linear part: normals stay perpendicular to the
// surface under a non-uniform scale (the hop's squash), where A itself would tilt them.
mat3 skin_normal_matrix(mat4 skin) {
    vec3 a0 = skin[0].xyz, a1 = skin[1].xyz, a2 = skin[2].xyz;
    vec3 c0 = cross(a1, a2);
    return (dot(a0, c0) < 0.0 ? -1.0 : 1.0) * mat3(c0, cross(a2, a0), cross(a0, a1));  // det < 0: a mirror
}
