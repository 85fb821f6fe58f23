// Head fragment shader: a warm key light from the upper left, a cool fill and a rim light, with
// wrapped diffuse for skin; the key light's grazing angle on the brow ridge makes brow motion read.
// With u_mouth_mask, alpha is the mouth mask: 1 inside the blurred region around the mouth (in the
// head's frame, extruded along its depth), 0 outside, so that the export blurs only what is there
// (not a nose tip in front of it); without, alpha is 1 (the viewer shows the texture as it is).
#version 330 core
in vec3 v_world;
in vec3 v_normal;
in vec4 v_color;
in vec2 v_mouth;

uniform vec3 u_eye;
uniform float u_roughness;
uniform bool u_mouth_mask;

out vec4 frag_color;

vec3 light(vec3 n, vec3 v, vec3 l, vec3 colour, float wrap, float shininess, float spec) {
  float d = max((dot(n, l) + wrap) / (1.0 + wrap), 0.0);
  vec3 h = normalize(l + v);
  float s = (dot(n, l) > 0.0) ? pow(max(dot(n, h), 0.0), shininess) * spec : 0.0;
  return colour * d + colour * s;
}

void main() {
  vec3 n = normalize(v_normal);
  if (!gl_FrontFacing) n = -n;
  vec3 v = normalize(u_eye - v_world);
  vec3 albedo = v_color.rgb;
  float r = clamp(u_roughness, 0.05, 1.0);
  float shininess = clamp(2.0 / (r * r * r * r) - 2.0, 4.0, 256.0);
  float spec = 0.35 * (1.0 - r);
  vec3 key = light(n, v, normalize(vec3(-0.55, 0.65, 0.75)), vec3(1.00, 0.95, 0.88) * 1.55, 0.25, shininess, spec);
  vec3 fill = light(n, v, normalize(vec3(0.80, 0.05, 0.55)), vec3(0.55, 0.62, 0.75) * 0.45, 0.4, shininess, 0.0);
  vec3 rim = light(n, v, normalize(vec3(0.3, 0.5, -0.9)), vec3(0.9, 0.9, 1.0) * 0.55, 0.0, shininess, spec);
  vec3 ambient = mix(vec3(0.20, 0.17, 0.16), vec3(0.30, 0.33, 0.38), n.y * 0.5 + 0.5) * 0.55;
  vec3 c = albedo * (key + fill + ambient) + rim * 0.35 * albedo + key * 0.0;
  c = c / (1.0 + 0.15 * c);                  // gentle highlight roll-off
  // A soft rim (the outer tenth of the radius) so that the mask's edge on the skin does not show.
  float mask = u_mouth_mask ? 1.0 - smoothstep(0.9, 1.0, length(v_mouth)) : 1.0;
  frag_color = vec4(pow(clamp(c, 0.0, 1.0), vec3(1.0 / 2.2)), mask);  // linear to display
}
