// OpenGL 3.3 core renderer of a Head (morphing in the vertex shader), and the offscreen target.
#include "upperface/render/renderer.hpp"

#include <GL/gl.h>
#include <GL/glext.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <glm/gtc/type_ptr.hpp>
#include <numeric>

#include "embedded_shaders.hpp"
#include "upperface/base/error.hpp"

namespace upperface::render {

void check_gl(const char* where) {
  GLenum e = glGetError();
  if (e == GL_NO_ERROR) return;
  const char* name = e == GL_INVALID_ENUM                    ? "GL_INVALID_ENUM"
                     : e == GL_INVALID_VALUE                 ? "GL_INVALID_VALUE"
                     : e == GL_INVALID_OPERATION             ? "GL_INVALID_OPERATION"
                     : e == GL_OUT_OF_MEMORY                 ? "GL_OUT_OF_MEMORY"
                     : e == GL_INVALID_FRAMEBUFFER_OPERATION ? "GL_INVALID_FRAMEBUFFER_OPERATION"
                                                             : "unknown GL error";
  throw Error(std::string("OpenGL error ") + name + " in " + where);
}

namespace {

GLuint compile(GLenum type, const char* name) {
  const char* src = shaders::get(name);
  if (!src) throw Error(std::string("shader ") + name + " is not embedded in this build");
  GLuint s = glCreateShader(type);
  glShaderSource(s, 1, &src, nullptr);
  glCompileShader(s);
  GLint ok = 0;
  glGetShaderiv(s, GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[2048] = {};
    glGetShaderInfoLog(s, sizeof log, nullptr, log);
    glDeleteShader(s);
    throw Error(std::string("shader ") + name + " does not compile: " + log);
  }
  return s;
}

GLuint link(const char* vert, const char* frag) {
  GLuint v = compile(GL_VERTEX_SHADER, vert), f = compile(GL_FRAGMENT_SHADER, frag);
  GLuint p = glCreateProgram();
  glAttachShader(p, v);
  glAttachShader(p, f);
  glLinkProgram(p);
  glDeleteShader(v);
  glDeleteShader(f);
  GLint ok = 0;
  glGetProgramiv(p, GL_LINK_STATUS, &ok);
  if (!ok) {
    char log[2048] = {};
    glGetProgramInfoLog(p, sizeof log, nullptr, log);
    glDeleteProgram(p);
    throw Error(std::string("shaders ") + vert + " + " + frag + " do not link: " + log);
  }
  return p;
}

// The background gradient's colours (linear in the viewport's height, bottom to top), for
// background.frag and fill_background().
constexpr float kBackgroundTop[3] = {0.36f, 0.40f, 0.45f};
constexpr float kBackgroundBottom[3] = {0.16f, 0.17f, 0.20f};

// Pixels (RGBA bytes as one little-endian word) that are 0 become the row's colour; a plain loop
// that the compiler vectorises (compare and blend), built for AVX2 as well where the CPU has it.
using Word = uint32_t __attribute__((may_alias));
#if defined(__x86_64__) && defined(__GNUC__)
__attribute__((target_clones("avx2", "default")))
#endif
void fill_zero_words(Word* px, size_t n, uint32_t colour) {
  for (size_t i = 0; i < n; ++i) px[i] = px[i] == 0 ? colour : px[i];
}

// One morph target of a primitive, kept sparse: only the vertices it moves.
struct SparseTarget {
  int blendshape = 0;               // Head::blendshapes index
  std::vector<uint32_t> vertex;     // [moved]
  std::vector<float> delta;         // [moved][dpos 3, dnormal 3]
};

struct GpuPrimitive {
  GLuint vao = 0, vbo = 0, color_vbo = 0, ebo = 0;
  GLsizei index_count = 0;
  std::vector<float> rest;            // [vertices][position 3, normal 3] without morphing
  std::vector<SparseTarget> targets;  // empty: the vertex buffer is static
  float roughness = 0.6f;
  bool cull = false;  // single-sided material: back faces are culled
  bool uploaded_rest = true;  // the vertex buffer holds `rest` (no weight was active last time)
};

// Rows of `p` as the interleaved [vertices][position 3, normal 3] floats the vertex buffer holds.
std::vector<float> interleave(const Primitive& p) {
  std::vector<float> v(p.position.size() * 6);
  for (size_t i = 0; i < p.position.size(); ++i) {
    std::memcpy(&v[i * 6], &p.position[i], 12);
    std::memcpy(&v[i * 6 + 3], &p.normal[i], 12);
  }
  return v;
}

}  // namespace

struct Renderer::Impl {
  const Head& head;
  GLuint program = 0, bg_program = 0, bg_vao = 0;
  std::vector<std::vector<GpuPrimitive>> prims;  // [node][primitive]
  std::vector<size_t> order;                     // node indices in drawing order
  GLint u_model = -1, u_normal = -1, u_vp = -1, u_eye = -1, u_shininess_32 = -1, u_spec = -1, u_to_mouth = -1,
        u_mouth_mask = -1, u_bg_alpha = -1, u_bg_top = -1, u_bg_bottom = -1;
  bool mouth_mask = false, cpu_background = false;
  std::vector<float> morphed;                   // scratch: one primitive's morphed vertices
  std::vector<std::pair<float, int>> active;    // scratch: (weight, target) of one primitive
  explicit Impl(const Head& h) : head(h) {}
  void upload_morphed(GpuPrimitive& g, const FrameState& s);
};

Renderer::Renderer(const Head& head) : impl_(std::make_unique<Impl>(head)) {
  auto& I = *impl_;
  I.program = link("head.vert", "head.frag");
  I.bg_program = link("background.vert", "background.frag");
  glGenVertexArrays(1, &I.bg_vao);
  I.u_model = glGetUniformLocation(I.program, "u_model");
  I.u_normal = glGetUniformLocation(I.program, "u_normal_matrix");
  I.u_vp = glGetUniformLocation(I.program, "u_view_proj");
  I.u_eye = glGetUniformLocation(I.program, "u_eye");
  I.u_shininess_32 = glGetUniformLocation(I.program, "u_shininess_32");
  I.u_spec = glGetUniformLocation(I.program, "u_spec");
  I.u_to_mouth = glGetUniformLocation(I.program, "u_world_to_mouth");
  I.u_mouth_mask = glGetUniformLocation(I.program, "u_mouth_mask");
  I.u_bg_alpha = glGetUniformLocation(I.bg_program, "u_alpha");
  I.u_bg_top = glGetUniformLocation(I.bg_program, "u_top");
  I.u_bg_bottom = glGetUniformLocation(I.bg_program, "u_bottom");
  // The nodes that turn with the head first, then the static ones (a torso): the camera faces the
  // head, so the head hides part of the body and early depth rejection skips those body pixels;
  // drawn the other way round, they are shaded and then covered.
  for (size_t n = 0; n < head.nodes.size(); ++n)
    if (head.nodes[n].follows_head) I.order.push_back(n);
  for (size_t n = 0; n < head.nodes.size(); ++n)
    if (!head.nodes[n].follows_head) I.order.push_back(n);
  for (const auto& node : head.nodes) {
    auto& out = I.prims.emplace_back();
    for (const auto& p : node.primitives) {
      GpuPrimitive g;
      g.index_count = GLsizei(p.indices.size());
      g.roughness = p.roughness;
      g.cull = !p.double_sided;
      g.rest = interleave(p);
      // Morph targets are added on the CPU (draw()): a target moves a few hundred of the head's
      // vertices, and llvmpipe's vertex shader would otherwise fetch every active target's deltas
      // for every vertex, the largest part of its vertex work.
      for (const auto& t : p.targets) {
        SparseTarget st;
        st.blendshape = t.blendshape;
        for (size_t i = 0; i < p.position.size(); ++i) {
          const glm::vec3 dp = i < t.dpos.size() ? t.dpos[i] : glm::vec3(0);
          const glm::vec3 dn = i < t.dnormal.size() ? t.dnormal[i] : glm::vec3(0);
          if (dp == glm::vec3(0) && dn == glm::vec3(0)) continue;
          st.vertex.push_back(uint32_t(i));
          st.delta.insert(st.delta.end(), {dp.x, dp.y, dp.z, dn.x, dn.y, dn.z});
        }
        g.targets.push_back(std::move(st));
      }
      glGenVertexArrays(1, &g.vao);
      glBindVertexArray(g.vao);
      glGenBuffers(1, &g.vbo);
      glBindBuffer(GL_ARRAY_BUFFER, g.vbo);
      glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(g.rest.size() * sizeof(float)), g.rest.data(),
                   g.targets.empty() ? GL_STATIC_DRAW : GL_STREAM_DRAW);
      glEnableVertexAttribArray(0);
      glEnableVertexAttribArray(1);
      glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 24, reinterpret_cast<void*>(0));
      glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, 24, reinterpret_cast<void*>(12));
      glGenBuffers(1, &g.color_vbo);
      glBindBuffer(GL_ARRAY_BUFFER, g.color_vbo);
      glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(p.color.size() * 16), p.color.data(), GL_STATIC_DRAW);
      glEnableVertexAttribArray(2);
      glVertexAttribPointer(2, 4, GL_FLOAT, GL_FALSE, 16, reinterpret_cast<void*>(0));
      glGenBuffers(1, &g.ebo);
      glBindBuffer(GL_ELEMENT_ARRAY_BUFFER, g.ebo);
      glBufferData(GL_ELEMENT_ARRAY_BUFFER, GLsizeiptr(p.indices.size() * 4), p.indices.data(),
                   GL_STATIC_DRAW);
      glBindVertexArray(0);
      glBindBuffer(GL_ARRAY_BUFFER, 0);
      out.push_back(std::move(g));
    }
  }
  check_gl("uploading the head");
}

Renderer::~Renderer() {
  auto& I = *impl_;
  for (auto& node : I.prims)
    for (auto& g : node) {
      glDeleteVertexArrays(1, &g.vao);
      glDeleteBuffers(1, &g.vbo);
      glDeleteBuffers(1, &g.color_vbo);
      glDeleteBuffers(1, &g.ebo);
    }
  glDeleteVertexArrays(1, &I.bg_vao);
  glDeleteProgram(I.program);
  glDeleteProgram(I.bg_program);
}

const Head& Renderer::head() const { return impl_->head; }

void Renderer::set_mouth_mask(bool on) { impl_->mouth_mask = on; }
void Renderer::set_cpu_background(bool on) { impl_->cpu_background = on; }
bool Renderer::cpu_background() const { return impl_->cpu_background; }

// Uploads g's vertices with the weights of `s` added (rest + sum of weight * delta over the
// non-zero weights, largest first), or leaves the rest pose there when no weight is active.
void Renderer::Impl::upload_morphed(GpuPrimitive& g, const FrameState& s) {
  auto& I = *this;
  if (g.targets.empty()) return;
  I.active.clear();
  for (size_t t = 0; t < g.targets.size(); ++t) {
    const size_t bi = size_t(g.targets[t].blendshape);
    const float w = bi < s.weights.size() ? s.weights[bi] : 0.0f;
    if (w > 1e-5f || w < -1e-5f) I.active.push_back({w, int(t)});
  }
  if (I.active.empty() && g.uploaded_rest) return;
  std::sort(I.active.begin(), I.active.end(),
            [](auto& a, auto& b) { return std::abs(a.first) > std::abs(b.first); });
  I.morphed = g.rest;
  for (const auto& [w, t] : I.active) {
    const SparseTarget& st = g.targets[size_t(t)];
    const float* d = st.delta.data();
    for (size_t k = 0; k < st.vertex.size(); ++k, d += 6) {
      float* v = &I.morphed[size_t(st.vertex[k]) * 6];
      for (int c = 0; c < 6; ++c) v[c] += w * d[c];
    }
  }
  glBindBuffer(GL_ARRAY_BUFFER, g.vbo);
  // A new store each time (orphaning): the previous one may still be read by a queued draw.
  glBufferData(GL_ARRAY_BUFFER, GLsizeiptr(I.morphed.size() * sizeof(float)), I.morphed.data(), GL_STREAM_DRAW);
  glBindBuffer(GL_ARRAY_BUFFER, 0);
  g.uploaded_rest = I.active.empty();
}

void Renderer::draw(const FrameState& s, int x, int y, int width, int height) {
  auto& I = *impl_;
  glViewport(x, y, width, height);
  // Only depth is cleared when the background, drawn last, covers every pixel the head leaves;
  // colour too (to 0) when fill_background() paints it after the read-back.
  glEnable(GL_SCISSOR_TEST);
  glScissor(x, y, width, height);
  if (I.cpu_background) {
    glClearColor(0.0f, 0.0f, 0.0f, 0.0f);
    glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  } else {
    glClear(GL_DEPTH_BUFFER_BIT);
  }
  glDisable(GL_SCISSOR_TEST);

  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  glUseProgram(I.program);
  const float dist = glm::length(s.camera.eye - s.camera.target);
  const glm::mat4 vp = s.camera.projection(0.05f * dist, 20.0f * dist) * s.camera.view();
  glUniformMatrix4fv(I.u_vp, 1, GL_FALSE, glm::value_ptr(vp));
  glUniform3fv(I.u_eye, 1, glm::value_ptr(s.camera.eye));
  glUniform1i(I.u_mouth_mask, I.mouth_mask ? 1 : 0);
  if (I.mouth_mask) {
    const glm::mat4 to_mouth = world_to_mouth(I.head, s);
    glUniformMatrix4fv(I.u_to_mouth, 1, GL_FALSE, glm::value_ptr(to_mouth));
  }
  for (const size_t n : I.order) {
    const glm::mat4 model = node_transform(I.head, I.head.nodes[n], s);
    const glm::mat3 normal_m = glm::transpose(glm::inverse(glm::mat3(model)));
    glUniformMatrix4fv(I.u_model, 1, GL_FALSE, glm::value_ptr(model));
    glUniformMatrix3fv(I.u_normal, 1, GL_FALSE, glm::value_ptr(normal_m));
    // glTF: a node transform with a negative determinant (a mirror) turns the winding around.
    glFrontFace(glm::determinant(glm::mat3(model)) < 0 ? GL_CW : GL_CCW);
    for (auto& g : I.prims[n]) {
      I.upload_morphed(g, s);
      // Blinn-Phong exponent and strength from the roughness (constant per primitive, so not per fragment).
      const float r = std::clamp(g.roughness, 0.05f, 1.0f);
      glUniform1f(I.u_shininess_32, std::clamp(2.0f / (r * r * r * r) - 2.0f, 4.0f, 256.0f) / 32.0f);
      glUniform1f(I.u_spec, 0.35f * (1.0f - r));
      // Back faces of single-sided (closed, outward-wound) meshes are hidden by their front faces:
      // culling them halves llvmpipe's triangle setup and depth tests (docs/rendering.md, "Speed").
      if (g.cull)
        glEnable(GL_CULL_FACE);
      else
        glDisable(GL_CULL_FACE);
      glBindVertexArray(g.vao);
      glDrawElements(GL_TRIANGLES, g.index_count, GL_UNSIGNED_INT, nullptr);
    }
  }
  glDisable(GL_CULL_FACE);
  glFrontFace(GL_CCW);

  // The background last, behind everything (depth 0.999 in NDC) and depth-tested, so that only the
  // pixels the head leaves are shaded; it writes no depth. With cpu_background, fill_background()
  // paints it on the read-back rows instead.
  if (I.cpu_background) {
    glBindVertexArray(0);
    check_gl("drawing a frame");
    return;
  }
  glDepthMask(GL_FALSE);
  glUseProgram(I.bg_program);
  glUniform1f(I.u_bg_alpha, I.mouth_mask ? 0.0f : 1.0f);
  glUniform3fv(I.u_bg_top, 1, kBackgroundTop);
  glUniform3fv(I.u_bg_bottom, 1, kBackgroundBottom);
  glBindVertexArray(I.bg_vao);
  glDrawArrays(GL_TRIANGLES, 0, 3);
  glDepthMask(GL_TRUE);
  glBindVertexArray(0);
  check_gl("drawing a frame");
}

OffscreenTarget::OffscreenTarget(int width, int height, int samples, int buffers)
    : w_(width), h_(height), buffers_(buffers) {
  if (width <= 0 || height <= 0 || width > 8192 || height > 8192)
    throw Error("offscreen size " + std::to_string(width) + "x" + std::to_string(height) +
                " is outside 1..8192");
  if (buffers < 1 || buffers > kMaxBuffers)
    throw Error("offscreen target: " + std::to_string(buffers) + " buffers, expected 1 or 2");
  GLint max_samples = 0;
  glGetIntegerv(GL_MAX_SAMPLES, &max_samples);
  samples_ = std::clamp(samples, 0, int(max_samples));
  for (int b = 0; b < buffers_; ++b) {
    glGenFramebuffers(1, &ms_fbo_[b]);
    glBindFramebuffer(GL_FRAMEBUFFER, ms_fbo_[b]);
    glGenRenderbuffers(1, &ms_color_[b]);
    glBindRenderbuffer(GL_RENDERBUFFER, ms_color_[b]);
    glRenderbufferStorageMultisample(GL_RENDERBUFFER, samples_, GL_RGBA8, width, height);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, ms_color_[b]);
    glGenRenderbuffers(1, &ms_depth_[b]);
    glBindRenderbuffer(GL_RENDERBUFFER, ms_depth_[b]);
    glRenderbufferStorageMultisample(GL_RENDERBUFFER, samples_, GL_DEPTH_COMPONENT24, width, height);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, ms_depth_[b]);
    if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw Error("the multisampled framebuffer is incomplete");
  }
  if (samples_ > 0) {  // without samples the drawn buffer is read directly: no resolve blit
    glGenFramebuffers(1, &fbo_);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    glGenRenderbuffers(1, &color_);
    glBindRenderbuffer(GL_RENDERBUFFER, color_);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, width, height);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, color_);
    if (glCheckFramebufferStatus(GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
      throw Error("the resolve framebuffer is incomplete");
  }
  // Mesa reads rows top first itself with GL_MESA_pack_invert: no flip copy after glReadPixels.
  GLint n_ext = 0;
  glGetIntegerv(GL_NUM_EXTENSIONS, &n_ext);
  for (GLint i = 0; i < n_ext; ++i) {
    const auto* e = reinterpret_cast<const char*>(glGetStringi(GL_EXTENSIONS, GLuint(i)));
    if (e && std::strcmp(e, "GL_MESA_pack_invert") == 0) pack_invert_ = true;
  }
  glBindFramebuffer(GL_FRAMEBUFFER, ms_fbo_[0]);
  check_gl("creating the offscreen framebuffer");
}

OffscreenTarget::~OffscreenTarget() {
  for (int b = 0; b < buffers_; ++b) {
    if (fence_[b]) glDeleteSync(static_cast<GLsync>(fence_[b]));
    glDeleteFramebuffers(1, &ms_fbo_[b]);
    glDeleteRenderbuffers(1, &ms_color_[b]);
    glDeleteRenderbuffers(1, &ms_depth_[b]);
  }
  if (fbo_) glDeleteFramebuffers(1, &fbo_);
  if (color_) glDeleteRenderbuffers(1, &color_);
}

void OffscreenTarget::finish() { glFinish(); }

int OffscreenTarget::checked(int buffer) const {
  if (buffer < 0 || buffer >= buffers_)
    throw Error("offscreen target: no buffer " + std::to_string(buffer) + " (it has " + std::to_string(buffers_) + ")");
  return buffer;
}

void OffscreenTarget::bind(int buffer) { glBindFramebuffer(GL_FRAMEBUFFER, ms_fbo_[checked(buffer)]); }

void OffscreenTarget::submit(int buffer) {
  auto*& f = fence_[checked(buffer)];
  if (f) glDeleteSync(static_cast<GLsync>(f));
  f = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);
  glFlush();  // llvmpipe starts rasterising the frame now, while the caller goes on
  check_gl("submitting a frame");
}

// Waits for the buffer's submitted frame (its fence), not for later ones: reading it then needs no
// flush of what is being drawn into the other buffer meanwhile.
void OffscreenTarget::wait(int buffer) {
  auto*& f = fence_[buffer];
  if (!f) return;
  const GLenum r = glClientWaitSync(static_cast<GLsync>(f), GL_SYNC_FLUSH_COMMANDS_BIT, GLuint64(60) * 1000000000);
  glDeleteSync(static_cast<GLsync>(f));
  f = nullptr;
  if (r == GL_TIMEOUT_EXPIRED || r == GL_WAIT_FAILED) throw Error("OpenGL: a frame did not finish drawing");
}

// Binds the single-sample image of the buffer's frame for reading. With samples, they are resolved
// by a blit that also flips the rows (GL's bottom-up rows become top-down); without, the drawn
// buffer itself is read (bottom-up) and read() flips the rows.
bool OffscreenTarget::bind_for_reading(int buffer) {
  wait(buffer);
  if (samples_ > 0) {
    glBindFramebuffer(GL_READ_FRAMEBUFFER, ms_fbo_[buffer]);
    glBindFramebuffer(GL_DRAW_FRAMEBUFFER, fbo_);
    glBlitFramebuffer(0, 0, w_, h_, 0, h_, w_, 0, GL_COLOR_BUFFER_BIT, GL_NEAREST);
    glBindFramebuffer(GL_READ_FRAMEBUFFER, fbo_);
  } else {
    glBindFramebuffer(GL_READ_FRAMEBUFFER, ms_fbo_[buffer]);
  }
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  return samples_ == 0;
}

namespace {
// Rows [h][row_bytes] from src to dst in reverse order.
void flip_rows(const unsigned char* src, unsigned char* dst, int h, size_t row_bytes) {
  for (int y = 0; y < h; ++y)
    std::memcpy(dst + size_t(h - 1 - y) * row_bytes, src + size_t(y) * row_bytes, row_bytes);
}
}  // namespace

void OffscreenTarget::read(unsigned char* out, unsigned format, int channels, int buffer) {
  const bool flip = bind_for_reading(checked(buffer));
  if (!flip) {
    glReadPixels(0, 0, w_, h_, format, GL_UNSIGNED_BYTE, out);
  } else if (pack_invert_) {
    glPixelStorei(GL_PACK_INVERT_MESA, GL_TRUE);
    glReadPixels(0, 0, w_, h_, format, GL_UNSIGNED_BYTE, out);
    glPixelStorei(GL_PACK_INVERT_MESA, GL_FALSE);
  } else {
    std::vector<unsigned char> rows(size_t(w_) * size_t(h_) * size_t(channels));
    glReadPixels(0, 0, w_, h_, format, GL_UNSIGNED_BYTE, rows.data());
    flip_rows(rows.data(), out, h_, size_t(w_) * size_t(channels));
  }
  glBindFramebuffer(GL_FRAMEBUFFER, ms_fbo_[buffer]);
  check_gl("reading back the frame");
}

void fill_background(unsigned char* rgba, int stride, int x0, int width, int height, bool mouth_mask) {
  if (x0 < 0 || width < 0 || height < 0 || x0 + width > stride)
    throw Error("fill_background: columns " + std::to_string(x0) + ".." + std::to_string(x0 + width) +
                " are outside rows of " + std::to_string(stride) + " pixels");
  const uint32_t alpha = mouth_mask ? 0u : 255u;
  for (int r = 0; r < height; ++r) {
    // background.vert: v_y = 0 at the viewport's bottom edge, 1 at its top; row r (top first) has
    // its pixel centres at v_y = (height - r - 0.5) / height.
    const float v = (float(height - 1 - r) + 0.5f) / float(height);
    uint32_t colour = alpha << 24;
    for (int c = 0; c < 3; ++c) {
      const float f = kBackgroundBottom[c] + (kBackgroundTop[c] - kBackgroundBottom[c]) * v;
      colour |= uint32_t(std::lround(std::clamp(f, 0.0f, 1.0f) * 255.0f)) << (8 * c);
    }
    auto* row = reinterpret_cast<Word*>(rgba + (size_t(r) * size_t(stride) + size_t(x0)) * 4);
    fill_zero_words(row, size_t(width), colour);
  }
}

void OffscreenTarget::read_rgb(unsigned char* out, int buffer) { read(out, GL_RGB, 3, buffer); }
void OffscreenTarget::read_rgba(unsigned char* out, int buffer) { read(out, GL_RGBA, 4, buffer); }

}  // namespace upperface::render
