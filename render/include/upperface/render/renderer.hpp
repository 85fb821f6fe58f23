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

  // Draws one frame into the bound framebuffer's viewport (x, y from the bottom left, GL style):
  // the head, then the background gradient behind it (or, with set_cpu_background, 0 there).
  void draw(const FrameState& s, int x, int y, int width, int height);
  // Off (the default): alpha 1 everywhere. On: alpha is the mouth mask, 1 on the head's fragments
  // inside the blurred region around the mouth (world_to_mouth in frame_state.hpp: an ellipse in
  // the head's frame extruded along its depth), 0 elsewhere and on the background. The export's
  // mouth blur reads it so that it blurs only the mouth region actually visible there.
  void set_mouth_mask(bool on);
  // Off (the default): draw() paints the background gradient where the head leaves the viewport.
  // On: draw() clears those pixels to 0 in all four channels instead (a head pixel never is: its
  // blue is at least 1), and fill_background() paints the same gradient into the read-back rows.
  // llvmpipe shades a full-screen gradient at a cost several times that of one pass over the rows.
  // Only for a target without samples: a resolved edge pixel would mix the head with the cleared 0.
  void set_cpu_background(bool on);
  bool cpu_background() const;
  const Head& head() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// A framebuffer (multisampled when samples > 0) to draw into and read back as rows, top row first.
// With samples, they are resolved by a blit that also flips the rows; without, the drawn buffer is
// read as it is (no blit), top row first through GL_MESA_pack_invert. llvmpipe's glReadPixels
// waits for the drawing and copies the rows in any case (it has no blit-based transfer), so
// reading straight into the caller's rows is the one copy.
//
// With two buffers, a pipeline draws frame k into buffer k % 2 and submit()s it (llvmpipe's
// rasteriser threads start on it), then reads frame k - 1 from the other buffer, which waits for
// that frame alone: the calling thread's vertex work and read-back of one frame overlap the
// rasterisation of the next.
class OffscreenTarget {
 public:
  static constexpr int kMaxBuffers = 2;
  OffscreenTarget(int width, int height, int samples = 4, int buffers = 1);
  ~OffscreenTarget();
  OffscreenTarget(const OffscreenTarget&) = delete;
  OffscreenTarget& operator=(const OffscreenTarget&) = delete;
  void bind(int buffer = 0);  // draw into it
  void submit(int buffer);    // the frame drawn into `buffer` is complete: start rasterising it
  // [height][width][3] or [4] of `buffer` now (waits for its frame only, if submitted).
  void read_rgb(unsigned char* out, int buffer = 0);
  void read_rgba(unsigned char* out, int buffer = 0);
  static void finish();  // waits until all drawing is done (glFinish)

  int width() const { return w_; }
  int height() const { return h_; }
  int samples() const { return samples_; }
  int buffers() const { return buffers_; }

 private:
  int checked(int buffer) const;       // throws unless 0 <= buffer < buffers()
  void wait(int buffer);               // for the buffer's submitted frame
  bool bind_for_reading(int buffer);  // true: the bound rows are bottom-up
  void read(unsigned char* out, unsigned format, int channels, int buffer);
  int w_, h_, samples_ = 0, buffers_ = 1;
  unsigned ms_fbo_[kMaxBuffers] = {}, ms_color_[kMaxBuffers] = {}, ms_depth_[kMaxBuffers] = {};
  unsigned fbo_ = 0, color_ = 0;
  void* fence_[kMaxBuffers] = {};  // GLsync of each buffer's submitted frame
  bool pack_invert_ = false;       // GL_MESA_pack_invert: glReadPixels writes rows top first
};

// The background gradient of Renderer::draw on read-back RGBA rows (top row first, `stride`
// pixels apart) of one viewport drawn with set_cpu_background(true): in columns [x0, x0 + width)
// of `height` rows, every pixel that is 0 in all four channels becomes the gradient's colour at
// its row, with alpha 0 when the renderer writes the mouth mask (the background is no mouth) and
// 255 otherwise, as draw() would have painted it (within one 8-bit step).
void fill_background(unsigned char* rgba, int stride, int x0, int width, int height, bool mouth_mask);

// Throws Error with the GL error name if glGetError reports one; `where` names the step.
void check_gl(const char* where);

}  // namespace upperface::render
