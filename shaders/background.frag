// Background: a quiet vertical gradient, darker at the bottom, so the head stands out.
#version 330 core
in float v_y;
uniform float u_alpha;  // 0 with the mouth mask (nothing of the background is mouth), else 1
out vec4 frag_color;
void main() {
  vec3 top = vec3(0.36, 0.40, 0.45);
  vec3 bottom = vec3(0.16, 0.17, 0.20);
  frag_color = vec4(mix(bottom, top, clamp(v_y, 0.0, 1.0)), u_alpha);
}
