// The OpenGL 3.3 core renderer of a Head: morphing in the vertex shader, three-light skin shading.
// Needs a current GL context (the program picks OSMesa or libGL); it never creates one.
#pragma once
#include <memory>
#include <vector>

#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"

namespace upperface::render {

class Renderer {
 public:
  explicit Renderer(const Head& head);  // uploads the head; throws Error if GL fails
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // Draws one frame into the bound framebuffer's viewport (x, y from the bottom left, GL style),
  // clearing it with the background first.
  void draw(const FrameState& s, int x, int y, int width, int height);
  const Head& head() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// A multisampled framebuffer to draw into and read back as RGB rows, top row first. The samples
// are resolved by a blit that also flips the rows (free on the GPU side), so no CPU row flip.
class OffscreenTarget {
 public:
  OffscreenTarget(int width, int height, int samples = 4);
  ~OffscreenTarget();
  OffscreenTarget(const OffscreenTarget&) = delete;
  OffscreenTarget& operator=(const OffscreenTarget&) = delete;
  void bind();                        // draw into it
  void read_rgb(unsigned char* out);  // [height][width][3] now (synchronous)
  static void finish();               // waits until drawing is done (glFinish)

  // Asynchronous read-back through two pixel-buffer objects, for pipelines: start_read() queues
  // the copy of the frame just drawn and returns; map_oldest() waits for the oldest queued copy
  // and returns its [height][width][3] rows, valid until unmap(). At most two reads may be queued.
  void start_read();
  const unsigned char* map_oldest();
  void unmap();
  int pending() const { return pending_; }

  int width() const { return w_; }
  int height() const { return h_; }

 private:
  void resolve_flipped();
  int w_, h_;
  unsigned ms_fbo_ = 0, ms_color_ = 0, ms_depth_ = 0, fbo_ = 0, color_ = 0;
  unsigned pbo_[2] = {0, 0};
  int next_ = 0, pending_ = 0;  // next PBO to fill; reads queued and not yet mapped
  int mapped_index_ = 0;
  bool mapped_ = false;
};

// Throws Error with the GL error name if glGetError reports one; `where` names the step.
void check_gl(const char* where);

}  // namespace upperface::render
