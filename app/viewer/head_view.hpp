// The 3D head of the viewer: upperface_render's FrameBuilder and Renderer drawing into a texture,
// with a level-of-detail copy of the head for playing.
#pragma once
#include <filesystem>
#include <memory>
#include <vector>

#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/renderer.hpp"

namespace upperface::viewer {

// Orbit of the camera around the head's default framing (radians; zoom > 1 comes closer).
struct Orbit {
  float yaw = 0, pitch = 0, zoom = 1;
};

class HeadView {
 public:
  // Loads the head (glTF) with the default AU mapping, simplifies it to `lod_ratio` of its
  // triangles (render::simplify_head; 1: no LOD) and uploads both. Needs a current GL context.
  // Throws FileError/Error when the head cannot be loaded or drawn.
  HeadView(const std::filesystem::path& head_path, double lod_ratio);
  ~HeadView();
  HeadView(const HeadView&) = delete;
  HeadView& operator=(const HeadView&) = delete;

  // Draws one panel_width x height panel per row of channel values (raw units, [kNumChannels]
  // each), side by side, at time t into a (panels * panel_width) x height texture; returns the GL
  // texture (bottom row first). `lod`: draw the level-of-detail head (same framing and pivot).
  unsigned draw(const std::vector<const float*>& values, double t, int panel_width, int height,
                const Orbit& orbit, bool lod);
  const render::Head& head() const { return head_; }
  const render::Head& lod_head() const { return lod_ ? *lod_ : head_; }

 private:
  render::Head head_;
  std::unique_ptr<render::Head> lod_;  // null when the ratio is 1
  std::unique_ptr<render::Renderer> renderer_, lod_renderer_;
  std::unique_ptr<render::FrameBuilder> builder_, lod_builder_;
  unsigned fbo_ = 0, tex_ = 0, depth_ = 0;
  int w_ = 0, h_ = 0;
};

}  // namespace upperface::viewer
