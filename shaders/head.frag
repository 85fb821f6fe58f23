// Head fragment shader: a warm key light from the upper left, a cool fill and a rim light, with
// wrapped diffuse for skin; the key light's grazing angle on the brow ridge makes brow motion read.
// With u_mouth_mask, alpha is the mouth mask: 1 inside the blurred region around the mouth (in the
// head's frame, extruded along its depth), 0 outside, so that the export blurs only what is there
// (not a nose tip in front of it); without, alpha is 1 (the viewer shows the texture as it is).
#version 330 core
in vec3 v_normal;
in vec4 v_color;
in vec2 v_mouth;
in vec3 v_half_key;
in vec3 v_half_rim;

uniform float u_shininess_32;  // per primitive: the Blinn-Phong exponent from its roughness / 32
uniform float u_spec;
uniform bool u_mouth_mask;

out vec4 frag_color;

// c^(1/2.2) (linear to display) for c in [0, 1] as a polynomial in t = c^(1/4): two square roots
// and five multiply-adds instead of pow's log2 and exp2 per channel, the largest single cost of
// this shader on llvmpipe. Least-squares fit on [0, 1]: at most 0.16 of an 8-bit step from pow,
// 0.26 % of the 8-bit output values differ by one step (docs/rendering.md, "Speed").
vec3 to_display(vec3 c) {
  vec3 t = sqrt(sqrt(c));
  return t * (0.037873 + t * (1.240892 + t * (-0.488317 + t * (0.285388 + t * -0.075859))));
}

// Wrapped diffuse term of one light.
float diffuse(vec3 n, vec3 l, float wrap) { return max((dot(n, l) + wrap) / (1.0 + wrap), 0.0); }
// Blinn-Phong highlight pow(n.h, s) of a light, only on the side it faces, without pow's log2 and
// exp2: pow(x, s) = exp(-a) with a = -s ln x = s (y + y^2/2 + y^3/3 + ...), y = 1 - x, and
// exp(-a) ~ (1 - a/32)^32 (five squarings). Within 0.9 of an 8-bit step of pow for every
// exponent the renderer uses (4..256), at a quarter of the instructions on llvmpipe.
float highlight(vec3 n, vec3 h, vec3 l) {
  float y = 1.0 - max(dot(n, h), 0.0);
  float t = max(1.0 - u_shininess_32 * y * (1.0 + y * (0.5 + y * (1.0 / 3.0))), 0.0);
  t *= t;
  t *= t;
  t *= t;
  t *= t;
  t *= t;
  return (dot(n, l) > 0.0) ? t * u_spec : 0.0;
}

void main() {
  vec3 n = normalize(v_normal);
  if (!gl_FrontFacing) n = -n;
  vec3 albedo = v_color.rgb;
  const vec3 l_key = normalize(vec3(-0.55, 0.65, 0.75)), l_fill = normalize(vec3(0.80, 0.05, 0.55));
  const vec3 l_rim = normalize(vec3(0.3, 0.5, -0.9));
  vec3 key = vec3(1.00, 0.95, 0.88) * 1.55 * (diffuse(n, l_key, 0.25) + highlight(n, v_half_key, l_key));
  vec3 fill = vec3(0.55, 0.62, 0.75) * 0.45 * diffuse(n, l_fill, 0.4);  // no highlight
  vec3 rim = vec3(0.9, 0.9, 1.0) * 0.55 * (diffuse(n, l_rim, 0.0) + highlight(n, v_half_rim, l_rim));
  vec3 ambient = mix(vec3(0.20, 0.17, 0.16), vec3(0.30, 0.33, 0.38), n.y * 0.5 + 0.5) * 0.55;
  vec3 c = albedo * (key + fill + ambient) + rim * 0.35 * albedo;
  c = c / (1.0 + 0.15 * c);  // gentle highlight roll-off
  // A soft rim (the outer tenth of the radius) so that the mask's edge on the skin does not show.
  float mask = u_mouth_mask ? 1.0 - smoothstep(0.9, 1.0, length(v_mouth)) : 1.0;
  // Blue at least 1 of 255: no head pixel is 0 in all four channels, the background's cleared value
  // when the renderer leaves it to fill_background().
  frag_color = vec4(max(to_display(clamp(c, 0.0, 1.0)), vec3(0.0, 0.0, 1.0 / 255.0)), mask);
}
