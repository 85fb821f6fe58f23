// The viewer's head panels: the same FrameState and Renderer as `upperface render`, into a texture.
#include "head_view.hpp"

#include <GL/gl.h>
#include <GL/glext.h>

#include <cmath>
#include <glm/gtc/matrix_transform.hpp>

#include "upperface/base/error.hpp"
#include "upperface/render/lod.hpp"

namespace upperface::viewer {

HeadView::HeadView(const std::filesystem::path& head_path, double lod_ratio)
    : head_(render::load_head(head_path)) {
  const auto mapping = render::resolve_mapping(head_, render::default_mapping());
  renderer_ = std::make_unique<render::Renderer>(head_);
  builder_ = std::make_unique<render::FrameBuilder>(head_, mapping);
  if (lod_ratio < 1) {
    // Simplified in memory when the head is loaded (tens of milliseconds for the bundled head),
    // so any head gets its LOD without a file beside it.
    lod_ = std::make_unique<render::Head>(render::simplify_head(head_, {.ratio = lod_ratio}));
    lod_renderer_ = std::make_unique<render::Renderer>(*lod_);
    lod_builder_ = std::make_unique<render::FrameBuilder>(*lod_, mapping);
  }
}

HeadView::~HeadView() {
  if (fbo_) glDeleteFramebuffers(1, &fbo_);
  if (tex_) glDeleteTextures(1, &tex_);
  if (depth_) glDeleteRenderbuffers(1, &depth_);
}

unsigned HeadView::draw(const std::vector<const float*>& values, double t, int panel_width, int height,
                        const Orbit& orbit, bool lod) {
  if (panel_width <= 0 || height <= 0 || values.empty()) return 0;
  const int width = panel_width * int(values.size());
  if (width != w_ || height != h_) {
    if (!fbo_) {
      glGenFramebuffers(1, &fbo_);
      glGenTextures(1, &tex_);
      glGenRenderbuffers(1, &depth_);
    }
    glBindTexture(GL_TEXTURE_2D, tex_);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, width, height, 0, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
    glBindRenderbuffer(GL_RENDERBUFFER, depth_);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT24, width, height);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, tex_, 0);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, depth_);
    const bool ok = glCheckFramebufferStatus(GL_FRAMEBUFFER) == GL_FRAMEBUFFER_COMPLETE;
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    if (!ok) throw Error("the head view's framebuffer is incomplete");
    w_ = width;
    h_ = height;
  }
  const int panels = int(values.size());
  const int pw = panel_width;
  // The default framing, orbited: the eye turns about the target, zoom shortens the distance.
  render::Camera cam = render::default_camera(head_, float(pw) / float(height));
  const glm::vec3 up(0, 1, 0);
  glm::vec3 d = cam.eye - cam.target;
  const glm::mat4 r = glm::rotate(glm::mat4(1), orbit.yaw, up) *
                      glm::rotate(glm::mat4(1), -orbit.pitch, glm::normalize(glm::cross(d, up)));
  d = glm::vec3(r * glm::vec4(d, 0)) / std::max(0.2f, orbit.zoom);
  cam.eye = cam.target + d;
  GLint prev = 0;
  glGetIntegerv(GL_FRAMEBUFFER_BINDING, &prev);
  glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
  const bool use_lod = lod && lod_renderer_;
  auto& builder = use_lod ? *lod_builder_ : *builder_;
  auto& renderer = use_lod ? *lod_renderer_ : *renderer_;
  for (int p = 0; p < panels; ++p)
    renderer.draw(builder.from_values(values[size_t(p)], t, cam), p * pw, 0, pw, height);
  glBindFramebuffer(GL_FRAMEBUFFER, GLuint(prev));
  return tex_;
}

}  // namespace upperface::viewer
