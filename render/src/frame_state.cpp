// Frame state: curve sampling, AU-to-weight mapping, idle blinks, camera and head transforms.
#include "upperface/render/frame_state.hpp"

#include <algorithm>
#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

namespace upperface::render {

namespace {
constexpr float kMouthHeight = 0.36f;  // ScreenEllipse::ay / ax: the lips and a margin
}  // namespace

glm::mat4 Camera::view() const { return glm::lookAt(eye, target, up); }
glm::mat4 Camera::projection(float near_plane, float far_plane) const {
  return glm::perspective(glm::radians(fov_y_deg), aspect, near_plane, far_plane);
}

Camera default_camera(const Head& head, float aspect) {
  const Bounds& b = head.head_bounds;
  Camera c;
  c.aspect = aspect > 0 ? aspect : 1.0f;
  const glm::vec3 size = b.size();
  c.target = glm::vec3(b.centre().x, b.centre().y - 0.07f * size.y, b.centre().z);
  const float tan_half = std::tan(glm::radians(c.fov_y_deg) * 0.5f);
  const float d_h = 0.5f * 1.22f * size.y / tan_half;               // head plus some neck
  const float d_w = 0.5f * 1.35f * size.x / (tan_half * c.aspect);  // narrow viewports
  const float d = std::max(d_h, d_w) + 0.35f * size.z;
  c.eye = c.target + glm::vec3(0, 0.06f * d, d);  // a little above eye level, as a camera on a desk
  return c;
}

glm::mat4 node_transform(const Head& head, const MeshNode& node, const FrameState& s) {
  if (!node.follows_head) return node.world;
  const glm::mat3 R = openface_rotation_to_gltf(s.rotation.x, s.rotation.y, s.rotation.z);
  glm::mat4 m = glm::translate(glm::mat4(1.0f), head.pivot) * glm::mat4(R) *
                glm::translate(glm::mat4(1.0f), -head.pivot);
  return m * node.world;
}

std::array<float, kNumChannels> sample_curves(const Curves& c, double t) {
  std::array<float, kNumChannels> v{};
  const long n = c.frames();
  if (n <= 0 || !(c.fps > 0)) return v;
  const double x = std::clamp(t * c.fps, 0.0, double(n - 1));
  const long k = std::min(long(std::floor(x)), n - 1);
  const long k1 = std::min(k + 1, n - 1);
  const float a = float(x - double(k));
  for (int ch = 0; ch < kNumChannels; ++ch) v[size_t(ch)] = (1 - a) * c.values(k, ch) + a * c.values(k1, ch);
  return v;
}

FrameBuilder::FrameBuilder(const Head& head, ResolvedMapping mapping, FrameOptions opt)
    : head_(head), mapping_(std::move(mapping)), opt_(opt) {
  blink_l_ = head.find_blendshape("eyeBlink_L");
  blink_r_ = head.find_blendshape("eyeBlink_R");
}

float FrameBuilder::blink_weight(double t) const {
  // One blink per 4 s slot, at a seeded position in the slot (intervals 1.3-6.7 s, mean 4 s).
  const double slot_len = 4.0;
  const long slot = long(std::floor(t / slot_len));
  for (long s = slot - 1; s <= slot; ++s) {
    uint32_t h = uint32_t(s) * 2654435761u ^ (opt_.blink_seed * 40503u + 0x9e3779b9u);
    h ^= h >> 15;
    h *= 2246822519u;
    h ^= h >> 13;
    const double u = double(h % 10000u) / 10000.0;
    const double start = double(s) * slot_len + 0.3 + 2.7 * u;
    const double d = t - start;  // close 70 ms, hold 30 ms, open 110 ms
    if (d >= 0 && d < 0.07) return float(d / 0.07);
    if (d >= 0.07 && d < 0.10) return 1.0f;
    if (d >= 0.10 && d < 0.21) return float(1.0 - (d - 0.10) / 0.11);
  }
  return 0.0f;
}

FrameState FrameBuilder::from_values(const float* values, double t, const Camera& camera) const {
  FrameState s;
  s.time_s = t;
  s.camera = camera;
  s.weights.assign(head_.blendshapes.size(), 0.0f);
  const auto& m = mapping_.mapping;
  for (int a = 0; a < kNumAUs; ++a) {
    const float x = values[a] / m.au_full_scale;
    for (const auto& [bi, w] : mapping_.per_au[size_t(a)]) s.weights[size_t(bi)] += w * x;
  }
  if (opt_.idle_blinks && (blink_l_ >= 0 || blink_r_ >= 0)) {
    const float b = blink_weight(t);
    if (b > 0) {
      s.idle_blink = true;
      if (blink_l_ >= 0) s.weights[size_t(blink_l_)] += b;
      if (blink_r_ >= 0) s.weights[size_t(blink_r_)] += b;
    }
  }
  for (auto& w : s.weights) w = std::clamp(w, 0.0f, 1.0f);
  s.rotation = glm::vec3(values[index(Channel::RX)] * m.rotation_gain[0],
                         values[index(Channel::RY)] * m.rotation_gain[1],
                         values[index(Channel::RZ)] * m.rotation_gain[2]);
  return s;
}

FrameState FrameBuilder::at(const Curves& curves, double t, const Camera& camera) const {
  const auto v = sample_curves(curves, t);
  return from_values(v.data(), t, camera);
}

glm::mat4 world_to_mouth(const Head& head, const FrameState& s) {
  // Undo the head's rotation about the pivot, move the mouth to the origin, scale the blurred
  // ellipse's semi-axes to 1.
  const glm::mat3 R = openface_rotation_to_gltf(s.rotation.x, s.rotation.y, s.rotation.z);
  const float r = std::max(head.mouth_radius, 1e-6f);
  const glm::mat4 unrotate = glm::translate(glm::mat4(1.0f), head.pivot) * glm::mat4(glm::transpose(R)) *
                             glm::translate(glm::mat4(1.0f), -head.pivot);
  const glm::mat4 scale = glm::scale(
      glm::mat4(1.0f),
      glm::vec3(1.0f / (kMouthBlurWidth * r), 1.0f / (kMouthBlurHeight * kMouthHeight * r), 1.0f / r));
  return scale * glm::translate(glm::mat4(1.0f), -head.mouth_centre) * unrotate;
}

std::optional<ScreenEllipse> mouth_on_screen(const Head& head, const FrameState& s, int width, int height) {
  if (head.mouth_radius <= 0 || width <= 0 || height <= 0) return std::nullopt;
  const glm::mat3 R = openface_rotation_to_gltf(s.rotation.x, s.rotation.y, s.rotation.z);
  const glm::vec3 c = head.pivot + R * (head.mouth_centre - head.pivot);
  const glm::mat4 vp = s.camera.projection(0.01f, 100.0f) * s.camera.view();
  auto px = [&](glm::vec3 p) -> std::optional<glm::vec2> {
    glm::vec4 q = vp * glm::vec4(p, 1.0f);
    if (q.w <= 1e-6f) return std::nullopt;
    return glm::vec2((q.x / q.w * 0.5f + 0.5f) * float(width), (0.5f - q.y / q.w * 0.5f) * float(height));
  };
  // The head's own axes (glTF: x to the subject's left, y up), turned with the head.
  const glm::vec3 side = R * glm::vec3(1, 0, 0) * head.mouth_radius;
  const glm::vec3 up = R * glm::vec3(0, 1, 0) * (kMouthHeight * head.mouth_radius);
  auto pc = px(c), pl = px(c - side), pr = px(c + side), pu = px(c + up), pd = px(c - up);
  if (!pc || !pl || !pr || !pu || !pd) return std::nullopt;
  ScreenEllipse e;
  e.cx = pc->x;
  e.cy = pc->y;
  e.ax = std::max(2.0f, 0.5f * glm::length(*pr - *pl));
  e.ay = std::max(1.0f, 0.5f * glm::length(*pu - *pd));
  e.angle_rad = std::atan2(pr->y - pl->y, pr->x - pl->x);
  const float reach = std::max(e.ax, e.ay);
  if (e.cx + reach < 0 || e.cy + reach < 0 || e.cx - reach > float(width) || e.cy - reach > float(height))
    return std::nullopt;
  return e;
}

}  // namespace upperface::render
