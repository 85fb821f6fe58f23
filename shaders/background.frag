// Background: a quiet vertical gradient, darker at the bottom, so the head stands out. The colours
// are the renderer's (kBackgroundTop/Bottom), which fill_background() paints on the CPU.
#version 330 core
in float v_y;
uniform float u_alpha;  // 0 with the mouth mask (nothing of the background is mouth), else 1
uniform vec3 u_top;
uniform vec3 u_bottom;
out vec4 frag_color;
void main() {
  frag_color = vec4(mix(u_bottom, u_top, clamp(v_y, 0.0, 1.0)), u_alpha);
}
