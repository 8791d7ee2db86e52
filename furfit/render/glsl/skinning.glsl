// Linear blend skinning (issue 19), the mirror of furfit/model/_skin.py's skin_vertices:
// p' = sum_k w_k K_{j_k} p with K_j = G_j IBM_j, at most four joints a vertex; vectors are
// turned by the blended matrix's linear part (and renormalised by the caller).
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
