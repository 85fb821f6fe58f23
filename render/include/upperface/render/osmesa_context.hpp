// A headless OpenGL 3.3 core context through OSMesa. Include only in programs that link OSMesa
// (the CLI, the render tests): upperface_render itself links no GL library.
#pragma once
#include <GL/osmesa.h>

#include <vector>

#include "upperface/base/error.hpp"

namespace upperface::render {

class OsmesaContext {
 public:
  // The context draws into framebuffer objects; its own 1x1 buffer is only there to be current.
  OsmesaContext() {
    const int attribs[] = {OSMESA_FORMAT,
                           OSMESA_RGBA,
                           OSMESA_DEPTH_BITS,
                           24,
                           OSMESA_PROFILE,
                           OSMESA_CORE_PROFILE,
                           OSMESA_CONTEXT_MAJOR_VERSION,
                           3,
                           OSMESA_CONTEXT_MINOR_VERSION,
                           3,
                           0};
    ctx_ = OSMesaCreateContextAttribs(attribs, nullptr);
    if (!ctx_) throw Error("OSMesa: cannot create an OpenGL 3.3 core context (is libosmesa6 installed?)");
    buffer_.assign(4 * 4, 0);
    if (!OSMesaMakeCurrent(ctx_, buffer_.data(), GL_UNSIGNED_BYTE, 2, 2)) {
      OSMesaDestroyContext(ctx_);
      throw Error("OSMesa: cannot make the context current");
    }
  }
  ~OsmesaContext() { OSMesaDestroyContext(ctx_); }
  OsmesaContext(const OsmesaContext&) = delete;
  OsmesaContext& operator=(const OsmesaContext&) = delete;

 private:
  OSMesaContext ctx_ = nullptr;
  std::vector<unsigned char> buffer_;
};

}  // namespace upperface::render
