// Head vertex shader: adds the active morph target deltas (fetched from a buffer texture), then
// places the vertex in the world with the node's transform (head rotation about the neck pivot),
// and passes its position in mouth coordinates for the mouth mask (see head.frag).
#version 330 core
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec4 a_color;

uniform mat4 u_model;
uniform mat3 u_normal_matrix;
uniform mat4 u_view_proj;
uniform samplerBuffer u_deltas;  // texel (target * vertex_count + vertex) * 2 + {0: dpos, 1: dnormal}
uniform int u_vertex_count;
uniform int u_active;            // number of non-zero weights below
uniform int u_target[32];        // target index within this primitive
uniform float u_weight[32];
uniform mat4 u_world_to_mouth;   // world_to_mouth() in frame_state.hpp

out vec3 v_world;
out vec3 v_normal;
out vec4 v_color;
out vec2 v_mouth;

void main() {
  vec3 p = a_position;
  vec3 n = a_normal;
  for (int i = 0; i < u_active; ++i) {
    int base = (u_target[i] * u_vertex_count + gl_VertexID) * 2;
    p += u_weight[i] * texelFetch(u_deltas, base).xyz;
    n += u_weight[i] * texelFetch(u_deltas, base + 1).xyz;
  }
  vec4 w = u_model * vec4(p, 1.0);
  v_world = w.xyz;
  v_normal = u_normal_matrix * n;
  v_color = a_color;
  v_mouth = (u_world_to_mouth * w).xy;
  gl_Position = u_view_proj * w;
}
