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
  // Off (the default): alpha 1 everywhere. On: alpha is the mouth mask, 1 on the head's fragments
  // inside the blurred region around the mouth (world_to_mouth in frame_state.hpp: an ellipse in
  // the head's frame extruded along its depth), 0 elsewhere and on the background. The export's
  // mouth blur reads it so that it blurs only the mouth region actually visible there.
  void set_mouth_mask(bool on);
  const Head& head() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// A framebuffer (multisampled when samples > 0) to draw into and read back as rows, top row first.
// With samples, they are resolved by a blit that also flips the rows; without, the drawn buffer is
// read as it is (no blit), top row first through GL_MESA_pack_invert (llvmpipe's glReadPixels waits
// for the drawing and copies either way, so reading straight into the caller's rows is the one copy).
class OffscreenTarget {
 public:
  OffscreenTarget(int width, int height, int samples = 4);
  ~OffscreenTarget();
  OffscreenTarget(const OffscreenTarget&) = delete;
  OffscreenTarget& operator=(const OffscreenTarget&) = delete;
  void bind();                         // draw into it
  void read_rgb(unsigned char* out);   // [height][width][3] now (synchronous)
  void read_rgba(unsigned char* out);  // [height][width][4] now (synchronous)
  static void finish();                // waits until drawing is done (glFinish)

  int width() const { return w_; }
  int height() const { return h_; }
  int samples() const { return samples_; }

 private:
  bool bind_for_reading();  // true: the bound rows are bottom-up
  void read(unsigned char* out, unsigned format, int channels);
  int w_, h_, samples_ = 0;
  unsigned ms_fbo_ = 0, ms_color_ = 0, ms_depth_ = 0, fbo_ = 0, color_ = 0;
  bool pack_invert_ = false;  // GL_MESA_pack_invert: glReadPixels writes rows top first
};

// Throws Error with the GL error name if glGetError reports one; `where` names the step.
void check_gl(const char* where);

}  // namespace upperface::render
