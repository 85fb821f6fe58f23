// The CPU-side frame state the renderer draws (head rotation, morph weights, camera, time), built
// from channel curves at an exact time. The viewer and the offscreen export share it.
#pragma once
#include <array>
#include <glm/glm.hpp>
#include <optional>
#include <vector>

#include "upperface/base/types.hpp"
#include "upperface/render/head.hpp"

namespace upperface::render {

struct Camera {
  glm::vec3 eye{0, 0, 1}, target{0}, up{0, 1, 0};
  float fov_y_deg = 22.0f;
  float aspect = 4.0f / 3.0f;
  glm::mat4 view() const;
  glm::mat4 projection(float near_plane, float far_plane) const;
};

// Frames the head (front view, slightly above eye level) for a viewport of this aspect.
Camera default_camera(const Head& head, float aspect);

struct FrameState {
  double time_s = 0;
  glm::vec3 rotation{0};       // OpenFace RX, RY, RZ in radians (after the mapping's gains)
  std::vector<float> weights;  // [head.blendshapes.size()] morph weights in 0..1
  Camera camera;
  bool idle_blink = false;  // weights include an idle blink: not predicted by any model
};

// World transform of a mesh node under this frame's head rotation (about the neck pivot).
glm::mat4 node_transform(const Head& head, const MeshNode& node, const FrameState& s);

struct FrameOptions {
  bool idle_blinks = false;  // add a blink in every 4 s slot (seeded, stateless), marked idle_blink
  unsigned blink_seed = 1;
};

// Samples the curves at time t (linear between frames k/fps, held at the ends) and maps them.
class FrameBuilder {
 public:
  FrameBuilder(const Head& head, ResolvedMapping mapping, FrameOptions opt = {});
  FrameState at(const Curves& curves, double t, const Camera& camera) const;
  // Same, from one row of channel values [kNumChannels] (raw units).
  FrameState from_values(const float* values, double t, const Camera& camera) const;
  const ResolvedMapping& mapping() const { return mapping_; }

 private:
  const Head& head_;
  ResolvedMapping mapping_;
  FrameOptions opt_;
  int blink_l_ = -1, blink_r_ = -1;
  float blink_weight(double t) const;
};

// Channel values at time t: linear interpolation between curve frames, held at the ends.
std::array<float, kNumChannels> sample_curves(const Curves& c, double t);

// The mouth on screen (pixels, y down) as an ellipse that turns with the head: semi-axis `ax`
// along the projection of the head's left-right axis (the mouth's width, `angle_rad` from +x
// towards +y), `ay` along its up axis (0.36 of the width: lips and a margin). nullopt when the
// mouth is behind the camera or off the viewport.
struct ScreenEllipse {
  float cx = 0, cy = 0, ax = 0, ay = 0, angle_rad = 0;
};
std::optional<ScreenEllipse> mouth_on_screen(const Head& head, const FrameState& s, int width, int height);

// The blurred region around the mouth, in the head's frame: an ellipse of kMouthBlurWidth x
// kMouthBlurHeight (semi-axes, in ScreenEllipse's ax, ay) centred on the mouth, extruded along the
// head's z axis. The screen-space blur scales the ellipse by these; the renderer's mouth mask marks
// the fragments inside the extruded ellipse, so a nose tip projected over the mouth is not blurred.
constexpr float kMouthBlurWidth = 1.25f, kMouthBlurHeight = 1.4f;
// World position to mouth coordinates: the blurred region is x^2 + y^2 <= 1 (z: along the head's
// depth, in mouth radii). [4x4], applied to column vectors.
glm::mat4 world_to_mouth(const Head& head, const FrameState& s);

}  // namespace upperface::render
