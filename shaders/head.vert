// Head vertex shader: places the morphed vertex (the renderer adds the active morph targets on the
// CPU) in the world with the node's transform (head rotation about the neck pivot), passes its
// position in mouth coordinates for the mouth mask (see head.frag) and the half vectors of the two
// lights with a highlight, which vary too slowly across a triangle to be worth normalising per pixel.
#version 330 core
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec4 a_color;

uniform mat4 u_model;
uniform mat3 u_normal_matrix;
uniform mat4 u_view_proj;
uniform vec3 u_eye;
uniform mat4 u_world_to_mouth;  // world_to_mouth() in frame_state.hpp

out vec3 v_normal;
out vec4 v_color;
out vec2 v_mouth;
out vec3 v_half_key;  // normalize(l_key + view direction)
out vec3 v_half_rim;

const vec3 l_key = normalize(vec3(-0.55, 0.65, 0.75));  // as in head.frag
const vec3 l_rim = normalize(vec3(0.3, 0.5, -0.9));

void main() {
  vec4 w = u_model * vec4(a_position, 1.0);
  vec3 v = normalize(u_eye - w.xyz);
  v_half_key = normalize(l_key + v);
  v_half_rim = normalize(l_rim + v);
  v_normal = u_normal_matrix * a_normal;
  v_color = a_color;
  v_mouth = (u_world_to_mouth * w).xy;
  gl_Position = u_view_proj * w;
}
