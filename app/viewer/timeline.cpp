// The timeline: ruler, waveform, F0, word/IPU/annotation tiers and the nine curve lanes on one time axis.
#include <GL/gl.h>
#include <GL/glext.h>
#include <imgui.h>
#include <imgui_impl_opengl3.h>

#include <algorithm>
#include <cmath>
#include <cstring>

#include "upperface/formats/curves.hpp"
#include "viewer.hpp"

namespace upperface::viewer {

namespace {

constexpr float kGutter = 100;      // label column left of the time axis
constexpr float kBoundaryGrab = 5;  // pixels either side of a boundary that grab it
const ImU32 kPanelBg = IM_COL32(18, 20, 24, 255);
const ImU32 kGrid = IM_COL32(60, 64, 72, 255);
const ImU32 kLabel = IM_COL32(200, 200, 205, 255);
const ImU32 kPlayhead = IM_COL32(255, 60, 60, 255);

bool inside(ImVec2 p, ImVec2 a, ImVec2 b) { return p.x >= a.x && p.x < b.x && p.y >= a.y && p.y < b.y; }

// A perceptual-ish dark-to-bright map (black, purple, orange, yellow) for probabilities in [0, 1].
void heat_colour(float x, unsigned char* rgba) {
  x = std::clamp(x, 0.0f, 1.0f);
  const float r = std::clamp(1.6f * x, 0.0f, 1.0f);
  const float g = std::clamp(1.6f * x - 0.6f, 0.0f, 1.0f);
  const float b =
      std::clamp(0.6f * std::sin(3.14159f * x * 1.2f) + (x > 0.85f ? (x - 0.85f) * 3 : 0), 0.0f, 1.0f);
  rgba[0] = (unsigned char)(255 * r);
  rgba[1] = (unsigned char)(255 * g);
  rgba[2] = (unsigned char)(255 * b);
  rgba[3] = (unsigned char)(255 * (x > 0.01f ? std::clamp(0.35f + 0.65f * x, 0.0f, 1.0f) : 0.0f));
}

// A sampled series (sample i at t_first + i * dt) drawn as a line `thickness` wide on the axis:
// the samples themselves as a polyline while a pixel column holds at most two; zoomed out, a band
// through each column's min and max from the envelope (neighbouring columns share a sample, so
// their ranges meet), one strip of two vertices per column. However long the series, that is
// fewer vertices than a polyline through the columns' extremes, and fewer shaded pixels than its
// zigzag with an antialiased fringe: software GL pays for both.
template <class Value, class YMap>
void draw_series(ImDrawList* dl, const MinMaxEnvelope& env, Value value, double t_first, double dt,
                 const TimeAxis& ax, YMap Y, ImU32 colour, float thickness) {
  const long n = long(env.size());
  if (n == 0 || !(dt > 0)) return;
  const double per = ax.seconds_per_pixel() / dt;  // samples per pixel column
  if (per <= 2) {
    std::vector<ImVec2> pts;
    const long k0 = std::clamp(long(std::floor((ax.t0 - t_first) / dt)) - 1, 0L, n - 1);
    const long k1 = std::clamp(long(std::ceil((ax.t1 - t_first) / dt)) + 1, 0L, n - 1);
    for (long k = k0; k <= k1; ++k)
      if (const float v = value(k); !std::isnan(v)) pts.push_back({ax.x(t_first + double(k) * dt), Y(v)});
    dl->AddPolyline(pts.data(), int(pts.size()), colour, ImDrawFlags_None, thickness);
    return;
  }
  const int cols = int(std::ceil(ax.x1 - ax.x0));
  const auto mm = env.columns((ax.t0 - t_first) / dt + 0.5, per, cols);
  const float h = thickness / 2;
  const ImVec2 uv = ImGui::GetFontTexUvWhitePixel();
  for (int c = 0; c < cols;) {  // each run of columns holding samples is one strip
    if (mm[size_t(c)].empty()) {
      ++c;
      continue;
    }
    int d = c;
    while (d + 1 < cols && !mm[size_t(d + 1)].empty()) ++d;
    const int m = d - c + 1;
    auto span = [&](int k) {
      const float ya = Y(mm[size_t(k)].max), yb = Y(mm[size_t(k)].min);
      return std::pair{std::min(ya, yb) - h, std::max(ya, yb) + h};
    };
    if (m == 1) {
      const float x = ax.x0 + float(c) + 0.5f;
      const auto [top, bottom] = span(c);
      dl->AddRectFilled({x - h, top}, {x + h, bottom}, colour);
    } else {
      dl->PrimReserve(6 * (m - 1), 2 * m);
      const auto base = ImDrawIdx(dl->_VtxCurrentIdx);
      for (int k = c; k <= d; ++k) {
        const float x = ax.x0 + float(k) + 0.5f;
        const auto [top, bottom] = span(k);
        dl->PrimWriteVtx({x, top}, uv, colour);
        dl->PrimWriteVtx({x, bottom}, uv, colour);
      }
      for (int k = 0; k + 1 < m; ++k) {
        const auto i = ImDrawIdx(base + 2 * k);
        dl->PrimWriteIdx(i);
        dl->PrimWriteIdx(ImDrawIdx(i + 1));
        dl->PrimWriteIdx(ImDrawIdx(i + 3));
        dl->PrimWriteIdx(i);
        dl->PrimWriteIdx(ImDrawIdx(i + 3));
        dl->PrimWriteIdx(ImDrawIdx(i + 2));
      }
    }
    c = d + 1;
  }
}

}  // namespace

// A copy of each channel of a curve set and its envelopes, rebuilt when the document changed (an
// edit) or the set is another one (a new compared prediction).
const Viewer::CurveEnvelopes& Viewer::curve_envelopes(const Curves& c, int slot) const {
  CurveEnvelopes& e = curve_env_[size_t(slot)];
  const unsigned long rev = editor_ ? editor_->revision() : 0;
  if (e.revision == rev && e.data == c.values.data() && e.frames == c.frames()) return e;
  e.revision = rev;
  e.data = c.values.data();
  e.frames = c.frames();
  const size_t n = size_t(c.frames());
  e.values.resize(n * kNumChannels);
  for (int ch = 0; ch < kNumChannels; ++ch) {
    float* col = e.values.data() + size_t(ch) * n;
    for (size_t k = 0; k < n; ++k) col[k] = c.values(long(k), ch);
    e.env[size_t(ch)] = MinMaxEnvelope(col, n);
  }
  return e;
}

void Viewer::set_probabilities(std::optional<BinProbabilities> p) {
  for (auto& t : heat_tex_)
    if (t) {
      GLuint id = t;
      glDeleteTextures(1, &id);
      t = 0;
    }
  probs_ = std::move(p);
  heat_dirty_ = probs_.has_value();
}

// One texture per channel: width = frames, height = bins. The colour is the absolute probability
// (square root, so that 0.25 is half-bright): a confident model draws a bright narrow band, an
// uncertain one a dim smear (uniform over 64 bins is 1/64, nearly black), frames without model
// output are transparent.
void Viewer::upload_heat_textures() {
  heat_dirty_ = false;
  if (!probs_ || probs_->frames == 0 || probs_->bins == 0) return;
  const auto& P = *probs_;
  GLint max_size = 0;
  glGetIntegerv(GL_MAX_TEXTURE_SIZE, &max_size);
  if (P.frames > max_size || P.bins > max_size) {
    status_ = "heat strip not shown: " + std::to_string(P.frames) + " frames exceed this GL's texture size " +
              std::to_string(max_size);
    return;
  }
  std::vector<unsigned char> px(size_t(P.frames) * size_t(P.bins) * 4);
  for (int c = 0; c < kNumChannels; ++c) {
    for (long f = 0; f < P.frames; ++f)
      for (int b = 0; b < P.bins; ++b)
        heat_colour(std::sqrt(P.at(channel_at(c), f, b)),
                    &px[(size_t(b) * size_t(P.frames) + size_t(f)) * 4]);
    GLuint id = 0;
    glGenTextures(1, &id);
    glBindTexture(GL_TEXTURE_2D, id);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA, GLsizei(P.frames), P.bins, 0, GL_RGBA, GL_UNSIGNED_BYTE,
                 px.data());
    heat_tex_[size_t(c)] = id;
  }
}

// Value range of a lane: AUs on OpenFace's 0..5; rotations around what the curves span.
std::pair<float, float> Viewer::lane_range(Channel ch) const {
  if (is_au(ch)) return {0.0f, 5.0f};
  MinMax r;
  const auto& doc = editor_->doc();
  r.add(curve_envelopes(doc.curve_set(edit::CurveSet::kGroundTruth), 0).env[size_t(index(ch))].all());
  r.add(curve_envelopes(doc.curve_set(edit::CurveSet::kPrediction), 1).env[size_t(index(ch))].all());
  if (r.empty()) return {-0.1f, 0.1f};
  const float mn = r.min, mx = r.max;
  const float mid = (mn + mx) / 2, half = std::max(0.05f, (mx - mn) / 2 * 1.15f);
  return {mid - half, mid + half};
}

void Viewer::draw_timeline() {
  ImGui::BeginChild("##timeline", {0, -(ImGui::GetFrameHeight() + 6)}, false,
                    ImGuiWindowFlags_NoScrollWithMouse);
  ImDrawList* dl = ImGui::GetWindowDrawList();
  const ImVec2 a = ImGui::GetCursorScreenPos();
  const float W = ImGui::GetContentRegionAvail().x;
  const float H = ImGui::GetContentRegionAvail().y;
  rects_.timeline = {a.x, a.y, a.x + W, a.y + H};
  if (!has_session()) {
    ImGui::EndChild();
    return;
  }
  if (heat_dirty_) upload_heat_textures();
  axis_.x0 = a.x + kGutter;
  axis_.x1 = a.x + W - 2;
  if (axis_.t1 - axis_.t0 < 0.05) axis_.t1 = axis_.t0 + 0.05;

  // With the spectrogram the waveform and F0 give up some height, so the curve lanes stay tall
  // enough to draw on.
  const bool spec = spec_->band() != SpectrogramBand::kOff;
  const float gap = 3, ruler_h = 20, wave_h = spec ? 40 : 56, f0_h = spec ? 50 : 64, word_h = 24, tier_h = 22;
  const float spec_h = spec ? std::clamp(std::floor(H * 0.12f), 40.0f, 140.0f) : 0.0f;
  int lanes = 0;
  for (bool v : visible_) lanes += v;
  const float fixed = ruler_h + wave_h + f0_h + word_h + 2 * tier_h + 6 * gap + (spec ? spec_h + gap : 0);
  const float lane_h =
      lanes ? std::max(18.0f, std::floor((H - fixed - float(lanes) * gap) / float(lanes))) : 0;

  float y = a.y;
  auto row = [&](float h) {
    const ImVec2 p0{a.x, y}, p1{a.x + W, y + h};
    y += h + gap;
    return std::pair{p0, p1};
  };
  auto as_rect = [](std::pair<ImVec2, ImVec2> r) {
    return ImVec4{r.first.x, r.first.y, r.second.x, r.second.y};
  };
  auto r_ruler = row(ruler_h);
  auto r_wave = row(wave_h);
  auto r_spec = spec ? row(spec_h) : std::pair<ImVec2, ImVec2>{};
  auto r_f0 = row(f0_h);
  auto r_words = row(word_h);
  auto r_ipus = row(tier_h);
  auto r_ann = row(tier_h);
  rects_.ruler = as_rect(r_ruler);
  rects_.waveform = as_rect(r_wave);
  rects_.f0 = as_rect(r_f0);
  rects_.spectrogram = spec ? as_rect(r_spec) : ImVec4{};
  rects_.tiers[size_t(edit::TierId::kWords)] = as_rect(r_words);
  rects_.tiers[size_t(edit::TierId::kIpus)] = as_rect(r_ipus);
  rects_.tiers[size_t(edit::TierId::kAnnotations)] = as_rect(r_ann);
  std::array<std::pair<ImVec2, ImVec2>, kNumChannels> r_curves{};
  for (int c = 0; c < kNumChannels; ++c) {
    if (!visible_[size_t(c)]) {
      rects_.curves[size_t(c)] = {};
      continue;
    }
    r_curves[size_t(c)] = row(lane_h);
    rects_.curves[size_t(c)] = as_rect(r_curves[size_t(c)]);
  }
  ImGui::Dummy({W, std::max(1.0f, y - a.y)});

  // Interaction first (it reads the rectangles), then drawing, clipped to the time axis.
  handle_timeline_mouse();

  // The panels change only with the view or the document: they are drawn once into a texture
  // and reused while only the playhead moves (software GL draws thin triangles slowly). Drags
  // that preview on the panels draw directly.
  auto draw_static = [&](ImDrawList* d) {
    draw_ruler(d, r_ruler.first, r_ruler.second);
    draw_waveform(d, r_wave.first, r_wave.second);
    if (spec) draw_spectrogram(d, r_spec.first, r_spec.second);
    draw_f0(d, r_f0.first, r_f0.second);
    draw_tier(d, r_words.first, r_words.second, edit::TierId::kWords);
    draw_tier(d, r_ipus.first, r_ipus.second, edit::TierId::kIpus);
    draw_tier(d, r_ann.first, r_ann.second, edit::TierId::kAnnotations);
    for (int c = 0; c < kNumChannels; ++c)
      if (visible_[size_t(c)])
        draw_curve_lane(d, r_curves[size_t(c)].first, r_curves[size_t(c)].second, channel_at(c));
  };
  const bool previewing = drag_.kind == Drag::Kind::kBoundary || drag_.kind == Drag::Kind::kStroke;
  if (previewing || !cache_enabled_) {
    draw_static(dl);
  } else {
    char key[512];
    std::snprintf(key, sizeof key, "%.9g %.9g %g %g %g %g %lu %d %ld %zu %d %d %g %g %d", axis_.t0, axis_.t1,
                  axis_.x0, axis_.x1, a.y, H, editor_->revision(), selected_ ? int(selected_->first) : -1,
                  selected_ ? selected_->second : -1L, keys_.size(), key_channel_,
                  probs_ ? int(probs_->frames) : -1, keys_.empty() ? 0.0 : keys_.back().t_s,
                  keys_.empty() ? 0.0 : double(keys_.back().value), int(heat_tex_[0]));
    std::string k = key;
    for (bool v : visible_) k += v ? '1' : '0';
    k += " spec " + std::to_string(spec_->revision()) + spectrogram_band_name(spec_->band());
    if (compare_) k += compare_->name + std::to_string(compare_->curves.frames());
    const ImVec4 area{a.x, a.y, a.x + W, a.y + H};
    if (k != cache_key_) {
      if (options_.profile) glFinish();
      const double t0 = wall_seconds();
      render_to_cache(draw_static);
      if (options_.profile) {
        glFinish();
        profile_.timeline_s += wall_seconds() - t0;
        ++profile_.timeline_draws;
      }
      cache_key_ = k;
    }
    const ImVec2 disp = ImGui::GetIO().DisplaySize;
    dl->AddCallback(opaque_draw, nullptr);
    dl->AddImage(ImTextureID(intptr_t(cache_tex_)), {area.x, area.y}, {area.z, area.w},
                 {area.x / disp.x, 1 - area.y / disp.y}, {area.z / disp.x, 1 - area.w / disp.y});
    dl->AddCallback(ImDrawCallback_ResetRenderState, nullptr);
  }

  // Selection, hover line and playhead across every panel.
  const float top = r_wave.first.y, bottom = y - gap;
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, a.y + H}, true);
  if (sel_b_ > sel_a_)
    dl->AddRectFilled({axis_.x(sel_a_), top}, {axis_.x(sel_b_), bottom}, IM_COL32(255, 255, 255, 28));
  if (drag_.kind == Drag::Kind::kSelection || drag_.kind == Drag::Kind::kNewInterval)
    dl->AddRectFilled({axis_.x(std::min(drag_.t_start, drag_.t)), top},
                      {axis_.x(std::max(drag_.t_start, drag_.t)), bottom}, IM_COL32(255, 255, 120, 36));
  if (hover_t_ >= 0)
    dl->AddLine({axis_.x(hover_t_), top}, {axis_.x(hover_t_), bottom}, IM_COL32(255, 255, 255, 70));
  const float px = axis_.x(playhead());
  dl->AddLine({px, r_ruler.first.y}, {px, bottom}, kPlayhead, 2.0f);
  dl->PopClipRect();
  ImGui::EndChild();
}

// Draws `draw` into an offscreen texture the size of the window (same coordinates).
void Viewer::render_to_cache(const std::function<void(ImDrawList*)>& draw) {
  ImGuiIO& io = ImGui::GetIO();
  const int W = int(io.DisplaySize.x * io.DisplayFramebufferScale.x);
  const int H = int(io.DisplaySize.y * io.DisplayFramebufferScale.y);
  if (W <= 0 || H <= 0) return;
  if (!cache_fbo_ || W != cache_w_ || H != cache_h_) {
    release_cache();
    GLuint tex = 0, fbo = 0;
    glGenTextures(1, &tex);
    glBindTexture(GL_TEXTURE_2D, tex);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, W, H, 0, GL_RGBA, GL_UNSIGNED_BYTE, nullptr);
    glGenFramebuffers(1, &fbo);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo);
    glFramebufferTexture2D(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_TEXTURE_2D, tex, 0);
    const bool ok = glCheckFramebufferStatus(GL_FRAMEBUFFER) == GL_FRAMEBUFFER_COMPLETE;
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    cache_tex_ = tex;
    cache_fbo_ = fbo;
    cache_w_ = W;
    cache_h_ = H;
    if (!ok) {
      release_cache();
      cache_enabled_ = false;  // draw directly from now on
      return;
    }
  }
  ImDrawList list(ImGui::GetDrawListSharedData());
  list._ResetForNewFrame();
  list.PushTextureID(io.Fonts->TexID);
  list.PushClipRectFullScreen();
  draw(&list);
  profile_.timeline_vertices += list.VtxBuffer.Size;
  ImDrawList* lists[] = {&list};
  ImDrawData dd;
  dd.Valid = true;
  dd.CmdLists = lists;
  dd.CmdListsCount = 1;
  dd.TotalVtxCount = list.VtxBuffer.Size;
  dd.TotalIdxCount = list.IdxBuffer.Size;
  dd.DisplayPos = {0, 0};
  dd.DisplaySize = io.DisplaySize;
  dd.FramebufferScale = io.DisplayFramebufferScale;
  GLint prev = 0;
  glGetIntegerv(GL_FRAMEBUFFER_BINDING, &prev);
  glBindFramebuffer(GL_FRAMEBUFFER, cache_fbo_);
  glViewport(0, 0, W, H);
  const ImVec4 bg = ImGui::GetStyleColorVec4(ImGuiCol_WindowBg);
  glClearColor(bg.x, bg.y, bg.z, 1);
  glClear(GL_COLOR_BUFFER_BIT);
  ImGui_ImplOpenGL3_RenderDrawData(&dd);
  glBindFramebuffer(GL_FRAMEBUFFER, GLuint(prev));
}

// A lane whose every curve has more than two frames per pixel column: each curve's column envelope
// painted as opaque runs of pixels into the lane's texture (ground truth, compared, prediction on
// top, as the lines are drawn), drawn as one quad. False when a curve is zoomed in (drawn as lines).
bool Viewer::paint_lane(ImDrawList* dl, ImVec2 a, ImVec2 b, int c, float vlo, float vhi) {
  struct Set {
    const Curves* cv;
    int slot;
    ImU32 colour;
  };
  std::vector<Set> sets;
  const auto& doc = editor_->doc();
  sets.push_back({&doc.curve_set(edit::CurveSet::kGroundTruth), 0, kTruthColour});
  if (compare_) sets.push_back({&compare_->curves, 2, kComparisonColour});
  sets.push_back({&doc.curve_set(edit::CurveSet::kPrediction), 1, kPredictionColour});
  bool any = false;
  for (const Set& s : sets) {
    if (s.cv->frames() == 0) continue;
    if (!(s.cv->fps > 0) || axis_.seconds_per_pixel() * s.cv->fps <= 2) return false;
    any = true;
  }
  if (!any) return true;  // nothing to draw
  const int W = int(std::ceil(axis_.x1 - axis_.x0)), H = int(std::ceil(b.y - a.y));
  if (W <= 0 || H <= 0) return true;
  lane_px_.assign(size_t(W) * size_t(H) * 4, 0);
  const float scale = float(H) / (vhi - vlo);
  for (const Set& s : sets) {
    if (s.cv->frames() == 0) continue;
    const auto& e = curve_envelopes(*s.cv, s.slot);
    const auto mm =
        e.env[size_t(c)].columns(axis_.t0 * s.cv->fps + 0.5, axis_.seconds_per_pixel() * s.cv->fps, W);
    unsigned char rgba[4];
    std::memcpy(rgba, &s.colour, 4);  // IM_COL32 is R, G, B, A in memory order
    for (int x = 0; x < W; ++x) {
      const MinMax& m = mm[size_t(x)];
      if (m.empty()) continue;
      // Rows of the lane from the maximum down to the minimum, a line's half pixel either side.
      const int r0 = std::clamp(int(std::floor((vhi - m.max) * scale - 0.5f)), 0, H - 1);
      const int r1 = std::clamp(int(std::ceil((vhi - m.min) * scale + 0.5f)), r0 + 1, H);
      for (int r = r0; r < r1; ++r) std::memcpy(&lane_px_[(size_t(r) * size_t(W) + size_t(x)) * 4], rgba, 4);
    }
  }
  GLuint& tex = lane_tex_[size_t(c)];
  auto& size = lane_tex_size_[size_t(c)];
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  if (!tex || size != std::pair{W, H}) {
    if (tex) glDeleteTextures(1, &tex);
    glGenTextures(1, &tex);
    glBindTexture(GL_TEXTURE_2D, tex);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA, W, H, 0, GL_RGBA, GL_UNSIGNED_BYTE, lane_px_.data());
    size = {W, H};
  } else {
    glBindTexture(GL_TEXTURE_2D, tex);
    glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, W, H, GL_RGBA, GL_UNSIGNED_BYTE, lane_px_.data());
  }
  dl->AddImage(ImTextureID(intptr_t(tex)), {axis_.x0, a.y}, {axis_.x0 + float(W), a.y + float(H)}, {0, 0},
               {1, 1});
  return true;
}

void Viewer::release_cache() {
  for (auto& t : lane_tex_)
    if (t) {
      GLuint id = t;
      glDeleteTextures(1, &id);
      t = 0;
    }
  lane_tex_size_ = {};
  if (cache_fbo_) {
    GLuint f = cache_fbo_;
    glDeleteFramebuffers(1, &f);
  }
  if (cache_tex_) {
    GLuint t = cache_tex_;
    glDeleteTextures(1, &t);
  }
  cache_fbo_ = cache_tex_ = 0;
  cache_key_.clear();
}

// [SECTION] mouse: scrub, select, drag boundaries, draw strokes, place keys, zoom and scroll

struct Viewer::TimelineMouse {
  ImVec2 m;
  bool over = false;   // inside the timeline's axis and lanes, the window hovered
  bool popup = false;  // a popup is open: clicks and tooltips are its own
  double t_m = 0;      // the time under the mouse, clamped to the recording
  float x0 = 0;        // the axis' left edge (the lanes' labels lie left of it)
  // Which tier boundary is under the mouse (tier lanes only), and which item it is inside.
  struct Hit {
    edit::TierId tier;
    long item;
    edit::Side side;
  };
  std::optional<Hit> near;
  std::optional<std::pair<edit::TierId, long>> inside_item;

  bool in(const ImVec4& r) const { return r.z > r.x && inside(m, {r.x, r.y}, {r.z, r.w}) && m.x >= x0; }
};

Viewer::TimelineMouse Viewer::timeline_mouse() const {
  TimelineMouse ms;
  ms.m = ImGui::GetIO().MousePos;
  const ImVec4 tl = rects_.timeline;
  ms.over = ms.m.x >= axis_.x0 && ms.m.x <= axis_.x1 && ms.m.y >= tl.y && ms.m.y <= tl.w &&
            ImGui::IsWindowHovered();
  ms.t_m = std::clamp(axis_.t(ms.m.x), 0.0, data_->audio.duration_s());
  ms.x0 = axis_.x0;
  ms.popup = ImGui::IsPopupOpen(nullptr, ImGuiPopupFlags_AnyPopupId);
  return ms;
}

void Viewer::handle_timeline_mouse() {
  TimelineMouse ms = timeline_mouse();
  hover_t_ = ms.over ? float(ms.t_m) : -1.0f;
  zoom_timeline(ms);
  hit_test_tiers(ms);  // on the zoomed axis
  if (ms.near || drag_.kind == Drag::Kind::kBoundary) ImGui::SetMouseCursor(ImGuiMouseCursor_ResizeEW);
  if (!ms.popup && ImGui::IsMouseClicked(ImGuiMouseButton_Left) && ms.over) start_timeline_drag(ms);
  if (drag_.kind != Drag::Kind::kNone && ImGui::IsMouseDown(ImGuiMouseButton_Left))
    continue_timeline_drag(ms);
  if (drag_.kind != Drag::Kind::kNone && ImGui::IsMouseReleased(ImGuiMouseButton_Left))
    finish_timeline_drag();
  if (ms.over && !ms.popup && drag_.kind == Drag::Kind::kNone) show_timeline_tooltip(ms);
}

// Wheel: zoom around the mouse; Shift+wheel (or a horizontal wheel) scrolls.
void Viewer::zoom_timeline(const TimelineMouse& ms) {
  const ImGuiIO& io = ImGui::GetIO();
  if (!ms.over || (io.MouseWheel == 0 && io.MouseWheelH == 0)) return;
  const double dur = data_->audio.duration_s(), t_m = ms.t_m;
  double w = axis_.t1 - axis_.t0;
  if (io.KeyShift || io.MouseWheelH != 0) {
    const double d = -(io.MouseWheelH != 0 ? io.MouseWheelH : io.MouseWheel) * 0.1 * w;
    axis_.t0 += d;
    axis_.t1 += d;
  } else {
    const double f = std::pow(0.85, double(io.MouseWheel));
    const double nw = std::clamp(w * f, 0.05, std::max(1.0, dur * 1.05));
    axis_.t0 = t_m - (t_m - axis_.t0) * nw / w;
    axis_.t1 = axis_.t0 + nw;
  }
  w = axis_.t1 - axis_.t0;
  if (axis_.t0 < 0) axis_.t0 = 0, axis_.t1 = w;
  if (axis_.t1 > std::max(dur, w)) axis_.t1 = std::max(dur, w), axis_.t0 = axis_.t1 - w;
}

void Viewer::hit_test_tiers(TimelineMouse& ms) const {
  const ImVec2 m = ms.m;
  for (int ti = 0; ti < edit::kNumTiers; ++ti) {
    if (!ms.in(rects_.tiers[size_t(ti)])) continue;
    const auto tier = edit::TierId(ti);
    const auto& items = editor_->doc().tier(tier).items;
    float best = kBoundaryGrab;
    for (long i = 0; i < long(items.size()); ++i) {
      const float xs = axis_.x(items[size_t(i)].start_s), xe = axis_.x(items[size_t(i)].end_s);
      // A boundary shared with the previous item is grabbed as that item's end.
      const bool shared_start =
          i > 0 && std::abs(items[size_t(i - 1)].end_s - items[size_t(i)].start_s) < 1e-6;
      if (!shared_start && std::abs(m.x - xs) < best)
        best = std::abs(m.x - xs), ms.near = TimelineMouse::Hit{tier, i, edit::Side::kStart};
      if (std::abs(m.x - xe) < best)
        best = std::abs(m.x - xe), ms.near = TimelineMouse::Hit{tier, i, edit::Side::kEnd};
    }
    if (auto k = editor_->item_at(tier, ms.t_m)) ms.inside_item = {{tier, *k}};
  }
}

// A press: what it starts depends on the lane under it (scrub, boundary, new interval, selection,
// stroke, keyframe) or selects the item under it.
void Viewer::start_timeline_drag(const TimelineMouse& ms) {
  const double t_m = ms.t_m;
  drag_ = {};
  drag_.t = drag_.t_start = t_m;
  if (ms.in(rects_.ruler)) {
    drag_.kind = Drag::Kind::kScrub;
    playback_->pause();
  } else if (ms.near) {
    drag_.kind = Drag::Kind::kBoundary;
    drag_.tier = ms.near->tier;
    drag_.item = ms.near->item;
    drag_.side = ms.near->side;
    selected_.reset();
  } else if (ms.in(rects_.tiers[size_t(edit::TierId::kAnnotations)]) && !ms.inside_item) {
    drag_.kind = Drag::Kind::kNewInterval;
  } else if (ms.inside_item) {
    selected_ = ms.inside_item;
    if (ImGui::IsMouseDoubleClicked(ImGuiMouseButton_Left)) {
      rename_buf_ = editor_->doc().tier(ms.inside_item->first).items[size_t(ms.inside_item->second)].label;
      rename_open_ = true;
    }
  } else if (ms.in(rects_.waveform) || ms.in(rects_.f0)) {
    drag_.kind = Drag::Kind::kSelection;
  } else {
    for (int c = 0; c < kNumChannels; ++c) {
      if (!ms.in(rects_.curves[size_t(c)])) continue;
      const auto [vlo, vhi] = lane_range(channel_at(c));
      const ImVec4 r = rects_.curves[size_t(c)];
      const float v = vhi - (ms.m.y - r.y) / (r.w - r.y) * (vhi - vlo);
      if (tool_ == Tool::kDraw) {
        drag_.kind = Drag::Kind::kStroke;
        drag_.ch = channel_at(c);
        drag_.stroke = {{t_m, v}};
      } else if (tool_ == Tool::kKeyframe) {
        if (key_channel_ != c) keys_.clear();
        key_channel_ = c;
        keys_.push_back({t_m, v});
      } else {
        set_playhead(t_m);
      }
    }
  }
}

void Viewer::continue_timeline_drag(const TimelineMouse& ms) {
  const double t_m = ms.t_m;
  drag_.t = t_m;
  if (drag_.kind == Drag::Kind::kScrub) set_playhead(t_m);
  if (drag_.kind == Drag::Kind::kStroke) {
    const ImVec4 r = rects_.curves[size_t(index(drag_.ch))];
    const auto [vlo, vhi] = lane_range(drag_.ch);
    const float v = vhi - (std::clamp(ms.m.y, r.y, r.w) - r.y) / (r.w - r.y) * (vhi - vlo);
    if (std::abs(drag_.stroke.back().t_s - t_m) > 0.25 * axis_.seconds_per_pixel())
      drag_.stroke.push_back({t_m, v});
  }
}

// A release: the drag's edit, queued for the end of the frame.
void Viewer::finish_timeline_drag() {
  const Drag d = drag_;
  drag_ = {};
  switch (d.kind) {
    case Drag::Kind::kBoundary:
      if (std::abs(d.t - d.t_start) > 1e-9)
        defer([this, d] { editor_->move_boundary(d.tier, d.item, d.side, d.t); });
      break;
    case Drag::Kind::kStroke: {
      const edit::CurveSet target = edit_target_;
      defer([this, d, target] { editor_->draw_stroke(target, d.ch, d.stroke); });
      break;
    }
    case Drag::Kind::kSelection:
      if (std::abs(axis_.x(d.t) - axis_.x(d.t_start)) < 3) {
        sel_a_ = sel_b_ = 0;
        set_playhead(d.t);
      } else {
        sel_a_ = std::min(d.t, d.t_start);
        sel_b_ = std::max(d.t, d.t_start);
      }
      break;
    case Drag::Kind::kNewInterval:
      if (std::abs(axis_.x(d.t) - axis_.x(d.t_start)) >= 3) {
        defer([this, d] {
          const long k = editor_->add_interval(edit::TierId::kAnnotations, std::min(d.t, d.t_start),
                                               std::max(d.t, d.t_start), "");
          selected_ = {edit::TierId::kAnnotations, k};
          rename_buf_.clear();
          rename_open_ = true;
        });
      }
      break;
    default:
      break;
  }
}

// Values under the mouse.
void Viewer::show_timeline_tooltip(const TimelineMouse& ms) {
  const double t_m = ms.t_m;
  const auto& inside_item = ms.inside_item;
  std::string tip;
  char buf[200];
  std::snprintf(buf, sizeof buf, "t = %.3f s", t_m);
  tip = buf;
  if (ms.in(rects_.waveform)) {
    const auto& au = data_->audio;
    const size_t k = std::min(au.samples.size() - 1, size_t(t_m * au.sample_rate));
    std::snprintf(buf, sizeof buf, "\namplitude %.3f", au.samples[k]);
    tip += buf;
  } else if (ms.in(rects_.f0) && data_->f0.size() > 0) {
    const size_t k = std::min(data_->f0.size() - 1, size_t(std::llround(t_m / data_->f0.hop_s)));
    std::snprintf(
        buf, sizeof buf, "\nF0 raw %s, interpolated %.1f Hz",
        data_->f0.voiced[k] ? (std::to_string(int(data_->f0.f0_hz[k])) + " Hz").c_str() : "unvoiced",
        data_->f0_interp.empty() ? 0.0f : data_->f0_interp[k]);
    tip += buf;
  } else if (inside_item) {
    const auto& it = editor_->doc().tier(inside_item->first).items[size_t(inside_item->second)];
    std::snprintf(buf, sizeof buf, "\n%s \"%s\" [%.3f, %.3f] s",
                  std::string(edit::tier_name(inside_item->first)).c_str(), it.label.c_str(), it.start_s,
                  it.end_s);
    tip += buf;
  }
  for (int c = 0; c < kNumChannels; ++c) {
    if (!ms.in(rects_.curves[size_t(c)])) continue;
    const auto ch = channel_at(c);
    const auto& gt = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
    const auto& pr = editor_->doc().curve_set(edit::CurveSet::kPrediction);
    tip.append("\n").append(name(ch)).append(" (").append(info(ch).description).append(")");
    if (gt.frames()) {
      std::snprintf(buf, sizeof buf, "\n  truth%s %.3f", gt.synthetic ? " (synthetic)" : "",
                    sample(gt, ch, t_m));
      tip += buf;
    }
    if (pr.frames()) {
      std::snprintf(buf, sizeof buf, "\n  prediction %.3f", sample(pr, ch, t_m));
      tip += buf;
    }
    if (compare_ && compare_->curves.frames()) {
      std::snprintf(buf, sizeof buf, "\n  compared (%s) %.3f", compare_->name.c_str(),
                    sample(compare_->curves, ch, t_m));
      tip += buf;
    }
    if (probs_ && probs_->frames > 0) {
      const long f = std::clamp(long(std::llround(t_m * probs_->fps)), 0L, probs_->frames - 1);
      int best = 0;
      for (int b = 1; b < probs_->bins; ++b)
        if (probs_->at(ch, f, b) > probs_->at(ch, f, best)) best = b;
      std::snprintf(buf, sizeof buf, "\n  most probable bin %d (p = %.2f)", best, probs_->at(ch, f, best));
      tip += buf;
    }
  }
  ImGui::SetTooltip("%s", tip.c_str());
}

// [SECTION] panels

void Viewer::draw_ruler(ImDrawList* dl, ImVec2 a, ImVec2 b) {
  dl->AddRectFilled(a, b, IM_COL32(32, 34, 40, 255));
  dl->AddText({a.x + 4, a.y + 3}, kLabel, "time (s)");
  const double w = axis_.t1 - axis_.t0;
  // A tick step of 1, 2 or 5 times a power of ten, about every 90 pixels.
  const double raw = w * 90.0 / double(axis_.x1 - axis_.x0);
  double step = std::pow(10.0, std::floor(std::log10(raw)));
  if (raw / step > 5)
    step *= 5;
  else if (raw / step > 2)
    step *= 2;
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
  for (double t = std::ceil(axis_.t0 / step) * step; t <= axis_.t1; t += step) {
    const float x = axis_.x(t);
    dl->AddLine({x, b.y - 6}, {x, b.y}, kLabel);
    char buf[32];
    std::snprintf(buf, sizeof buf, step < 0.1 ? "%.2f" : step < 1 ? "%.1f" : "%.0f", t);
    dl->AddText({x + 2, a.y + 2}, kLabel, buf);
  }
  dl->PopClipRect();
}

void Viewer::draw_waveform(ImDrawList* dl, ImVec2 a, ImVec2 b) {
  dl->AddRectFilled(a, b, kPanelBg);
  dl->AddText({a.x + 4, a.y + 3}, kLabel, "waveform");
  const auto& au = data_->audio;
  const float mid = (a.y + b.y) / 2, half = (b.y - a.y) / 2 - 2;
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
  dl->AddLine({axis_.x0, mid}, {axis_.x1, mid}, kGrid);
  // One vertical line per pixel column, from the column's min to its max.
  const int cols = int(std::ceil(axis_.x1 - axis_.x0));
  const auto mm = wave_env_.columns(axis_.t0 * au.sample_rate, axis_.seconds_per_pixel() * au.sample_rate, cols);
  for (int c = 0; c < cols; ++c) {
    const MinMax& m = mm[size_t(c)];
    if (m.empty()) continue;
    const float x = axis_.x0 + float(c) + 0.5f;
    dl->AddLine({x, mid - m.max * half}, {x, mid - m.min * half + 1}, IM_COL32(120, 200, 140, 255));
  }
  dl->PopClipRect();
}

void Viewer::draw_f0(ImDrawList* dl, ImVec2 a, ImVec2 b) {
  dl->AddRectFilled(a, b, kPanelBg);
  const auto& f0 = data_->f0;
  const MinMax range = f0_env_.all();
  float lo = range.empty() ? 50.0f : range.min, hi = range.empty() ? 400.0f : range.max;
  lo = std::max(0.0f, lo - 15);
  hi += 15;
  auto Y = [&](float hz) { return b.y - 2 - (hz - lo) / (hi - lo) * (b.y - a.y - 4); };
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
  if (f0.size() > 0) {
    const long n = long(f0.size());
    const double per = axis_.seconds_per_pixel() / f0.hop_s;  // F0 frames per pixel column
    const int cols = int(std::ceil(axis_.x1 - axis_.x0));
    // Frame i stands for [(i - 0.5) hop, (i + 0.5) hop): column c holds the frames nearest its times.
    const auto mm = f0_env_.columns(axis_.t0 / f0.hop_s + 0.5, per, cols);
    // Voiced regions shaded: runs of columns holding a voiced frame (frame-exact when zoomed in).
    if (per <= 2) {
      const long i0 = std::clamp(long(axis_.t0 / f0.hop_s) - 1, 0L, n - 1);
      const long i1 = std::clamp(long(axis_.t1 / f0.hop_s) + 1, 0L, n - 1);
      for (long i = i0; i <= i1;) {
        if (!f0.voiced[size_t(i)]) {
          ++i;
          continue;
        }
        long j = i;
        while (j + 1 <= i1 && f0.voiced[size_t(j + 1)]) ++j;
        dl->AddRectFilled({axis_.x((double(i) - 0.5) * f0.hop_s), a.y},
                          {axis_.x((double(j) + 0.5) * f0.hop_s), b.y}, IM_COL32(60, 70, 110, 110));
        i = j + 1;
      }
    } else {
      for (int c = 0; c < cols;) {
        if (mm[size_t(c)].empty()) {
          ++c;
          continue;
        }
        int d = c;
        while (d + 1 < cols && !mm[size_t(d + 1)].empty()) ++d;
        dl->AddRectFilled({axis_.x0 + float(c), a.y}, {axis_.x0 + float(d + 1), b.y}, IM_COL32(60, 70, 110, 110));
        c = d + 1;
      }
    }
    // Interpolated F0 (the model's input) as a line, raw voiced F0 as dots (zoomed out: one bar
    // per column over the column's voiced range).
    if (!data_->f0_interp.empty())
      draw_series(
          dl, f0i_env_, [&](long i) { return data_->f0_interp[size_t(i)]; }, 0.0, f0.hop_s, axis_, Y,
          IM_COL32(150, 150, 160, 200), 1.0f);
    const ImU32 dot = IM_COL32(255, 230, 90, 255);
    if (per <= 2) {
      const long i0 = std::clamp(long(axis_.t0 / f0.hop_s) - 1, 0L, n - 1);
      const long i1 = std::clamp(long(axis_.t1 / f0.hop_s) + 1, 0L, n - 1);
      for (long i = i0; i <= i1; ++i)
        if (f0.voiced[size_t(i)]) {
          const ImVec2 p{axis_.x(f0.time_s(size_t(i))), Y(f0.f0_hz[size_t(i)])};
          dl->AddRectFilled({p.x - 1, p.y - 1}, {p.x + 1.5f, p.y + 1.5f}, dot);
        }
    } else {
      for (int c = 0; c < cols; ++c) {
        const MinMax& m = mm[size_t(c)];
        if (m.empty()) continue;
        const float x = axis_.x0 + float(c) + 0.5f;
        dl->AddRectFilled({x - 1, Y(m.max) - 1}, {x + 1.5f, Y(m.min) + 1.5f}, dot);
      }
    }
  }
  dl->PopClipRect();
  char buf[64];
  dl->AddText({a.x + 4, a.y + 3}, kLabel, "F0 (Hz)");
  std::snprintf(buf, sizeof buf, "%.0f", hi);
  dl->AddText({a.x + 4, a.y + 18}, IM_COL32(150, 150, 150, 255), buf);
  std::snprintf(buf, sizeof buf, "%.0f", lo);
  dl->AddText({a.x + 4, b.y - 16}, IM_COL32(150, 150, 150, 255), buf);
  if (b.y - a.y >= 64) {  // the legend, when it fits between the two scale labels
    dl->AddText({a.x + 4, a.y + 34}, IM_COL32(255, 230, 90, 255), "raw");
    dl->AddText({a.x + 34, a.y + 34}, IM_COL32(150, 150, 160, 255), "interp");
  }
}

// Praat's spectrogram (white to black over the dynamic range) with Praat's intensity curve in
// yellow over it on a 50-100 dB scale.
void Viewer::draw_spectrogram(ImDrawList* dl, ImVec2 a, ImVec2 b) {
  dl->AddRectFilled(a, b, IM_COL32(255, 255, 255, 255));
  dl->AddRectFilled(a, {axis_.x0, b.y}, kPanelBg);
  spec_->draw(dl, a, b, axis_, playhead());
  const auto& in = data_->intensity;
  constexpr float kLoDb = 50, kHiDb = 100;
  if (!in.db.empty()) {
    auto Y = [&](float db) {
      return b.y - 1 - std::clamp((db - kLoDb) / (kHiDb - kLoDb), 0.0f, 1.0f) * (b.y - a.y - 2);
    };
    auto db = [&](long i) { return in.db[size_t(i)]; };
    dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
    draw_series(dl, int_env_, db, in.t0, in.dt, axis_, Y, IM_COL32(40, 30, 0, 255), 3.0f);
    draw_series(dl, int_env_, db, in.t0, in.dt, axis_, Y, IM_COL32(255, 220, 0, 255), 1.5f);
    dl->PopClipRect();
  }
  // Labels as the height allows: band and top frequency, 0 Hz at the bottom, then the legend.
  char buf[64];
  const float h = b.y - a.y;
  dl->AddText({a.x + 4, a.y + 3}, kLabel,
              spec_->band() == SpectrogramBand::kWide ? "spectrum 5ms" : "spectrum 30ms");
  std::snprintf(buf, sizeof buf, "%.0f Hz", spec_->max_hz());
  dl->AddText({a.x + 4, a.y + 18}, IM_COL32(150, 150, 150, 255), buf);
  dl->AddText({a.x + 4, b.y - 16}, IM_COL32(150, 150, 150, 255), "0 Hz");
  if (h >= 76 && !in.db.empty()) dl->AddText({a.x + 4, a.y + 33}, IM_COL32(255, 220, 0, 255), "intensity");
  if (h >= 92) {
    std::snprintf(buf, sizeof buf, "%.0f dB rng", double(spec_->dynamic_range_db()));
    dl->AddText({a.x + 4, a.y + 48}, IM_COL32(150, 150, 150, 255), buf);
  }
}

void Viewer::draw_tier(ImDrawList* dl, ImVec2 a, ImVec2 b, edit::TierId tier) {
  dl->AddRectFilled(a, b, kPanelBg);
  static const char* names[] = {"words", "IPUs", "annotations"};
  dl->AddText({a.x + 4, a.y + (b.y - a.y - 13) / 2}, kLabel, names[int(tier)]);
  const auto& items = editor_->doc().tier(tier).items;
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
  const ImU32 fill[] = {IM_COL32(55, 75, 110, 255), IM_COL32(70, 95, 60, 255), IM_COL32(110, 70, 100, 255)};
  const ImU32 line = IM_COL32(230, 230, 240, 200);
  const bool dragging = drag_.kind == Drag::Kind::kBoundary && drag_.tier == tier;
  // Items narrower than 2 pixels (a zoomed-out 30-minute tier) are merged into one fill per run
  // and at most one boundary line per pixel column, so the cost follows the width, not the items.
  float run_x0 = 0, run_x1 = -1, last_line = -1e9f;
  auto flush_run = [&] {
    if (run_x1 >= run_x0) dl->AddRectFilled({run_x0, a.y + 1}, {run_x1, b.y - 1}, fill[int(tier)]);
    run_x1 = run_x0 - 1;
  };
  auto boundary = [&](float x) {
    if (std::floor(x) == std::floor(last_line)) return;
    dl->AddLine({x, a.y}, {x, b.y}, line);
    last_line = x;
  };
  // The first item ending in view (items are in time order); from the start while a boundary of
  // this tier is dragged (its preview may enter the view).
  const long first = dragging ? 0
                              : long(std::lower_bound(items.begin(), items.end(), axis_.t0,
                                                      [](const Interval& it, double t) { return it.end_s < t; }) -
                                     items.begin());
  for (long i = first; i < long(items.size()); ++i) {
    Interval it = items[size_t(i)];
    if (it.start_s > axis_.t1 && !dragging) break;
    if (it.end_s < axis_.t0 || it.start_s > axis_.t1) continue;
    // A boundary being dragged is previewed where the mouse is.
    if (dragging) {
      if (drag_.item == i) (drag_.side == edit::Side::kEnd ? it.end_s : it.start_s) = drag_.t;
      if (drag_.side == edit::Side::kEnd && drag_.item + 1 == i &&
          std::abs(items[size_t(i - 1)].end_s - it.start_s) < 1e-6)
        it.start_s = drag_.t;
    }
    const bool empty = it.label.empty() && tier == edit::TierId::kWords;
    const ImVec2 p0{axis_.x(it.start_s), a.y + 1}, p1{axis_.x(it.end_s), b.y - 1};
    const bool sel = selected_ && selected_->first == tier && selected_->second == i;
    if (p1.x - p0.x < 2 && !sel) {
      if (!empty) {
        if (run_x1 >= run_x0 && p0.x <= run_x1 + 1) {
          run_x1 = std::max(run_x1, p1.x);
        } else {
          flush_run();
          run_x0 = p0.x;
          run_x1 = std::max(p1.x, p0.x + 1);
        }
      }
      boundary(p0.x);
      boundary(p1.x);
      continue;
    }
    flush_run();
    if (!empty) dl->AddRectFilled(p0, p1, sel ? IM_COL32(200, 160, 60, 255) : fill[int(tier)], 3.0f);
    dl->AddLine({p0.x, a.y}, {p0.x, b.y}, line);
    dl->AddLine({p1.x, a.y}, {p1.x, b.y}, line);
    last_line = p1.x;
    if (!it.label.empty() && p1.x - p0.x > 12) {
      dl->PushClipRect({std::max(p0.x, axis_.x0), a.y}, {std::min(p1.x, axis_.x1), b.y}, true);
      const ImVec2 ts = ImGui::CalcTextSize(it.label.c_str());
      dl->AddText({std::max(p0.x + 3, (p0.x + p1.x - ts.x) / 2), a.y + (b.y - a.y - ts.y) / 2},
                  IM_COL32(245, 245, 245, 255), it.label.c_str());
      dl->PopClipRect();
    }
  }
  flush_run();
  dl->PopClipRect();
}

void Viewer::draw_curve_lane(ImDrawList* dl, ImVec2 a, ImVec2 b, Channel ch) {
  dl->AddRectFilled(a, b, kPanelBg);
  const auto [vlo, vhi] = lane_range(ch);
  auto Y = [&, vlo = vlo, vhi = vhi](float v) { return b.y - (v - vlo) / (vhi - vlo) * (b.y - a.y); };
  dl->PushClipRect({axis_.x0, a.y}, {axis_.x1, b.y}, true);
  // The model's probability over bins behind the curves (its uncertainty), aligned on the value axis.
  const int c = index(ch);
  if (probs_ && heat_tex_[size_t(c)]) {
    const auto& P = *probs_;
    const double dt0 = std::max(axis_.t0, -0.5 / P.fps),
                 dt1 = std::min(axis_.t1, (double(P.frames) - 0.5) / P.fps);
    const float plo = P.lo[size_t(c)], phi = P.hi[size_t(c)];
    const float v0 = std::max(vlo, plo), v1 = std::min(vhi, phi);
    if (dt1 > dt0 && v1 > v0) {
      const float u0 = float((dt0 * P.fps + 0.5) / double(P.frames)),
                  u1 = float((dt1 * P.fps + 0.5) / double(P.frames));
      const float w0 = (v1 - plo) / (phi - plo), w1 = (v0 - plo) / (phi - plo);
      dl->AddImage(ImTextureID(intptr_t(heat_tex_[size_t(c)])), {axis_.x(dt0), Y(v1)}, {axis_.x(dt1), Y(v0)},
                   {u0, w0}, {u1, w1});
    }
  }
  if (!is_au(ch))
    dl->AddLine({axis_.x0, Y(0)}, {axis_.x1, Y(0)}, kGrid);
  else
    dl->AddLine({axis_.x0, Y(0.5f)}, {axis_.x1, Y(0.5f)}, IM_COL32(60, 64, 72, 160));
  auto polyline = [&](const Curves& cv, int slot, ImU32 col, float th) {
    if (cv.frames() == 0 || !(cv.fps > 0)) return;
    const auto& e = curve_envelopes(cv, slot);
    const float* v = e.values.data() + size_t(c) * size_t(e.frames);
    draw_series(
        dl, e.env[size_t(c)], [&](long k) { return v[k]; }, 0.0, 1.0 / cv.fps, axis_, Y, col, th);
  };
  if (!paint_lane(dl, a, b, c, vlo, vhi)) {
    polyline(editor_->doc().curve_set(edit::CurveSet::kGroundTruth), 0, kTruthColour, 1.0f);
    if (compare_) polyline(compare_->curves, 2, kComparisonColour, 1.0f);
    polyline(editor_->doc().curve_set(edit::CurveSet::kPrediction), 1, kPredictionColour, 1.0f);
  }
  if (drag_.kind == Drag::Kind::kStroke && drag_.ch == ch && drag_.stroke.size() > 1) {
    std::vector<ImVec2> pts;
    auto s = drag_.stroke;
    std::stable_sort(s.begin(), s.end(), [](const auto& x, const auto& y) { return x.t_s < y.t_s; });
    for (const auto& p : s) pts.push_back({axis_.x(p.t_s), Y(p.value)});
    dl->AddPolyline(pts.data(), int(pts.size()), IM_COL32(255, 255, 255, 255), ImDrawFlags_None, 2.0f);
  }
  if (key_channel_ == c)
    for (const auto& k : keys_)
      dl->AddCircleFilled({axis_.x(k.t_s), Y(k.value)}, 4.0f, IM_COL32(255, 255, 255, 255));
  dl->PopClipRect();
  char buf[48];
  dl->AddText({a.x + 4, a.y + 2}, kLabel, std::string(name(ch)).c_str());
  std::snprintf(buf, sizeof buf, is_au(ch) ? "%.0f" : "%+.2f", double(vhi));
  dl->AddText({a.x + 56, a.y + 1}, IM_COL32(140, 140, 140, 255), buf);
  std::snprintf(buf, sizeof buf, is_au(ch) ? "%.0f" : "%+.2f", double(vlo));
  dl->AddText({a.x + 56, b.y - 14}, IM_COL32(140, 140, 140, 255), buf);
}

}  // namespace upperface::viewer
