// The viewer's frame: menu, head view, toolbar, status bar, dialogs, shortcuts, open and save.
#include "viewer.hpp"

#include <GL/gl.h>
#include <GLFW/glfw3.h>
#include <imgui_stdlib.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"

namespace upperface::viewer {

namespace {
ImVec2 lo(const ImVec4& r) { return {r.x, r.y}; }
ImVec2 hi(const ImVec4& r) { return {r.z, r.w}; }
}  // namespace

void opaque_draw(const ImDrawList*, const ImDrawCmd*) { glDisable(GL_BLEND); }

Viewer::Viewer(ViewerOptions options) : options_(options) {
  spec_ = std::make_unique<SpectrogramView>();
  video_ = std::make_unique<VideoPanel>();
  playback_ = std::make_unique<Playback>(options.manual_clock ? Playback::ClockMode::kManual
                                                              : Playback::ClockMode::kDevice);
  visible_.fill(true);
  use_3d_head_ = options.head_3d;
  status_ = playback_->status();
  try {
    head_view_ = std::make_unique<HeadView>(
        options_.head.empty() ? std::filesystem::path(UPPERFACE_ASSETS_DIR) / "head.glb" : options_.head,
        options_.head_lod);
  } catch (const std::exception& e) {
    head_error_ = describe(e);
    status_ = "3D head unavailable (" + head_error_ + "): showing a 2D schematic";
  }
  try {
    recent_ = read_recent();
  } catch (const std::exception& e) {
    status_ = describe(e);
  }
}

Viewer::~Viewer() {
  spec_->release_gl();
  video_->release_gl();
  set_probabilities(std::nullopt);
  release_cache();
}

void Viewer::set_video_offset(double offset_s) {
  try {
    video_->set_offset(offset_s);
  } catch (const std::exception& e) {
    offset_buf_ = video_->offset_s();
    throw;
  }
  offset_buf_ = offset_s;
  session_dirty_ = !data_->session.video || data_->session.video->offset_s != offset_s;
}

// The source video at the playhead (letterboxed), its frame number and offset; or why it is missing.
void Viewer::draw_video(const ImVec4& r) {
  ImDrawList* dl = ImGui::GetWindowDrawList();
  dl->AddRectFilled({r.x, r.y}, {r.z, r.w}, IM_COL32(12, 12, 14, 255));
  if (!video_->has_video()) {
    dl->PushClipRect({r.x, r.y}, {r.z, r.w}, true);
    dl->AddText(nullptr, 0, {r.x + 8, r.y + 8}, IM_COL32(255, 120, 120, 255), video_->error().c_str(),
                nullptr, r.z - r.x - 16);
    dl->PopClipRect();
    return;
  }
  if (video_->texture() && video_->wanted() >= 0) {
    const float pw = r.z - r.x, ph = r.w - r.y;
    const float s = std::min(pw / float(video_->texture_width()), ph / float(video_->texture_height()));
    const float w = s * float(video_->texture_width()), h = s * float(video_->texture_height());
    const ImVec2 a{r.x + (pw - w) / 2, r.y + (ph - h) / 2};
    dl->AddCallback(opaque_draw, nullptr);
    dl->AddImage(ImTextureID(intptr_t(video_->texture())), a, {a.x + w, a.y + h});
    dl->AddCallback(ImDrawCallback_ResetRenderState, nullptr);
  }
  char buf[128];
  if (video_->wanted() < 0)
    std::snprintf(buf, sizeof buf, "no video at this time (offset %.3f s)", video_->offset_s());
  else
    std::snprintf(buf, sizeof buf, "video frame %ld%s  offset %.3f s", video_->wanted(),
                  video_->shown() == video_->wanted() ? "" : " (decoding)", video_->offset_s());
  dl->AddText({r.x + 7, r.w - 19}, IM_COL32(0, 0, 0, 255), buf);
  dl->AddText({r.x + 6, r.w - 20}, IM_COL32(230, 230, 230, 255), buf);
}

// [SECTION] open, save, close

void Viewer::open(const std::filesystem::path& session_path) {
  auto [data, doc] = load_for_viewing(session_path);
  auto editor = std::make_unique<edit::Editor>(std::move(doc));
  playback_->set_audio(nullptr);
  spec_->set_audio(nullptr);
  data_ = std::make_unique<SessionData>(std::move(data));
  editor_ = std::move(editor);
  playback_->set_audio(&data_->audio);
  spec_->set_audio(&data_->audio);
  video_->open(data_->session.video, data_->audio.duration_s());
  offset_buf_ = video_->offset_s();
  session_dirty_ = false;
  // The summaries the timeline draws from (a 30-minute recording is 28.8 million samples, 360,000
  // F0 frames): built once here, read a pixel column at a time.
  const auto& s = data_->audio.samples;
  wave_env_ = MinMaxEnvelope(s.data(), s.size());
  const auto& f0 = data_->f0;
  f0_voiced_.resize(f0.size());
  for (size_t i = 0; i < f0.size(); ++i)
    f0_voiced_[i] = f0.voiced[i] ? f0.f0_hz[i] : std::numeric_limits<float>::quiet_NaN();
  f0_env_ = MinMaxEnvelope(f0_voiced_.data(), f0_voiced_.size());
  f0i_env_ = MinMaxEnvelope(data_->f0_interp.data(), data_->f0_interp.size());
  int_env_ = MinMaxEnvelope(data_->intensity.db.data(), data_->intensity.db.size());
  curve_env_ = {};
  set_probabilities(data_->probabilities);
  compare_.reset();
  metrics_key_.clear();
  try {
    recovered_ = read_autosave(data_->path);
  } catch (const std::exception& e) {
    recovered_.reset();
    status_ = "autosave ignored: " + describe(e);
  }
  autosaved_revision_ = editor_->revision();
  last_autosave_ = wall_seconds();
  selected_.reset();
  sel_a_ = sel_b_ = 0;
  keys_.clear();
  drag_ = {};
  fit_view();
  path_buf_ = data_->path.string();
  try {
    add_recent(data_->path);
    recent_ = read_recent();
  } catch (const std::exception& e) {
    status_ = "recent sessions not saved: " + describe(e);
    return;
  }
  status_ = recovered_ ? "opened " + data_->path.filename().string() + "; an autosave is newer"
                       : "opened " + data_->path.string();
  if (!data_->probabilities_note.empty()) status_ += "; " + data_->probabilities_note;
  if (!video_->error().empty()) status_ += "; " + video_->error();
}

void Viewer::close() {
  playback_->set_audio(nullptr);
  spec_->set_audio(nullptr);
  video_->close();
  session_dirty_ = false;
  compare_.reset();
  set_probabilities(std::nullopt);
  editor_.reset();
  wave_env_ = f0_env_ = f0i_env_ = int_env_ = MinMaxEnvelope();  // views of data_
  curve_env_ = {};
  data_.reset();
}

void Viewer::save() {
  if (!editor_) return;
  if (data_->session.video && video_->has_video()) data_->session.video->offset_s = video_->offset_s();
  save_document(*data_, editor_->doc());
  editor_->mark_saved();
  session_dirty_ = false;
  autosaved_revision_ = editor_->revision();
  status_ = "saved " + data_->path.string();
}

std::string Viewer::title() const {
  if (!data_) return "upperface-view";
  return (modified() ? "* " : "") + data_->path.filename().string() + " - upperface-view";
}

bool Viewer::request_close() {
  if (modified()) {
    confirm_close_ = true;
    return false;
  }
  return true;
}

void Viewer::on_drop(const std::vector<std::string>& paths) {
  for (const auto& p : paths) {
    defer([this, p] { open(p); });
    break;  // one session at a time
  }
}

void Viewer::defer(std::function<void()> action) { deferred_.push_back(std::move(action)); }

void Viewer::run_deferred() {
  auto actions = std::move(deferred_);
  deferred_.clear();
  for (auto& a : actions) {
    try {
      a();
    } catch (const std::exception& e) {
      status_ = "error: " + describe(e);
    }
  }
}

void Viewer::start_prediction(const std::filesystem::path& model, Decoding decoding, float temperature,
                              unsigned long seed, bool drop_speech, bool drop_text) {
  const bool sample = decoding == Decoding::kSampled;
  if (!editor_) throw Error("open a session first");
  if (job_) throw Error("a prediction is already running");
  if (!std::filesystem::exists(model)) throw FileError(model, "no such model checkpoint");
  if (sample && !(temperature > 0 && temperature <= 10)) throw Error("temperature must be in (0, 10]");
  InferenceRequest r;
  r.model = model;
  r.assets = UPPERFACE_ASSETS_DIR;
  r.model_default = decoding == Decoding::kModelDefault;
  r.sample = sample;
  r.temperature = temperature;
  r.seed = seed;
  r.drop_speech = drop_speech;
  r.drop_text = drop_text;
  r.audio = data_->audio;
  r.words = editor_->doc().tier(edit::TierId::kWords);
  // The rest pose of the rotations: the ground truth's medians when there is one (MODEL.md centre).
  const Curves& gt = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
  for (int i = 0; i < 3 && gt.frames() > 0; ++i) {
    std::vector<float> col(static_cast<size_t>(gt.frames()));
    for (long k = 0; k < gt.frames(); ++k) col[size_t(k)] = gt.values(k, index(Channel::RX) + i);
    std::nth_element(col.begin(), col.begin() + long(col.size() / 2), col.end());
    r.rotation_centre[size_t(i)] = col[col.size() / 2];
  }
  job_ = std::make_unique<InferenceJob>(std::move(r));
  status_ = "predicting with " + model.filename().string() + " ...";
}

void Viewer::poll_prediction() {
  if (!job_ || !job_->finished()) return;
  auto job = std::move(job_);
  auto result = job->result();
  if (!result) {
    status_ = "prediction failed: " + job->error();
    return;
  }
  const InferenceRequest& r = job->request();
  const std::string base = result->name;
  std::string name = base;
  for (int k = 2; data_->session.prediction(name); ++k) name = base + "-" + std::to_string(k);
  std::filesystem::path csv = data_->path;
  csv.replace_extension("." + name + ".csv");
  try {
    write_curves_csv(result->curves, csv);
    write_bin_probabilities(result->probabilities, bin_probabilities_path(csv));
  } catch (const std::exception& e) {
    status_ = "prediction not stored: " + describe(e);
    return;
  }
  SessionPrediction p;
  p.name = name;
  p.path = csv;
  p.model = r.model.string();
  p.decoding = result->decoding;
  p.created = now_utc_iso8601();
  data_->session.predictions.push_back(p);
  data_->prediction_name = name;
  data_->probabilities = result->probabilities;
  set_probabilities(std::move(result->probabilities));
  // The session's entry changes on disk with the next save; the curves are shown now.
  data_->loaded.curve_set(edit::CurveSet::kPrediction) = result->curves;
  editor_->replace_curves(edit::CurveSet::kPrediction, std::move(result->curves), "predict " + name);
  char buf[200];
  std::snprintf(buf, sizeof buf, "predicted \"%s\" in %.1f s (%s): save to add it to the session",
                name.c_str(), job->elapsed_s(), csv.filename().string().c_str());
  status_ = buf;
}

void Viewer::keep_for_comparison() {
  if (!editor_) throw Error("open a session first");
  const Curves& pr = editor_->doc().curve_set(edit::CurveSet::kPrediction);
  if (pr.frames() == 0) throw Error("there is no prediction to keep");
  LoadedPrediction k;
  k.name = data_->prediction_name.empty() ? "prediction" : data_->prediction_name;
  k.curves = pr;
  k.probabilities = probs_;
  compare_ = std::move(k);
  curve_env_[2] = {};  // a new compared set (its buffer may reuse the old one's address)
  if (head_layout_ == HeadLayout::kPredictionAndTruth) head_layout_ = HeadLayout::kAll;
  status_ = "kept \"" + compare_->name + "\" for comparison";
}

void Viewer::compare_with(const std::string& prediction_name) {
  if (!editor_) throw Error("open a session first");
  const SessionPrediction* p = data_->session.prediction(prediction_name);
  if (!p) throw FileError(data_->path, "has no prediction named '" + prediction_name + "'");
  compare_ = load_prediction(*p);
  curve_env_[2] = {};  // a new compared set (its buffer may reuse the old one's address)
  if (head_layout_ == HeadLayout::kPredictionAndTruth) head_layout_ = HeadLayout::kAll;
  status_ = "comparing with \"" + prediction_name + "\"";
}

const std::vector<SpanMetrics>& Viewer::span_metrics() {
  if (!editor_ || !(sel_b_ > sel_a_)) {
    metrics_.clear();
    metrics_key_.clear();
    return metrics_;
  }
  char key[160];
  std::snprintf(key, sizeof key, "%.9g %.9g %lu %s %ld", sel_a_, sel_b_, editor_->revision(),
                compare_ ? compare_->name.c_str() : "", compare_ ? compare_->curves.frames() : -1L);
  if (key == metrics_key_) return metrics_;
  metrics_key_ = key;
  metrics_.clear();
  const Curves& gt = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
  if (gt.frames() == 0) return metrics_;
  auto one = [&](const std::string& nm, const Curves& pr) {
    if (pr.frames() == 0) return;
    SpanMetrics m;
    m.prediction = nm;
    m.t0 = sel_a_;
    m.t1 = sel_b_;
    const long k0 = std::max(0L, long(std::ceil(sel_a_ * pr.fps - 1e-9)));
    const long k1 = std::min(pr.frames() - 1, long(std::floor(sel_b_ * pr.fps + 1e-9)));
    for (int c = 0; c < kNumChannels; ++c) {
      const Channel ch = channel_at(c);
      std::vector<double> x, y;
      for (long k = k0; k <= k1; ++k) {
        x.push_back(pr.values(k, c));
        y.push_back(sample(gt, ch, double(k) / pr.fps));
      }
      // Raw units per normalised unit as the evaluation uses them (MODEL.md defaults: AU 0..5,
      // rotations over 2 * 0.5 rad); AU activation above 0.5 intensity.
      m.ch[size_t(c)] = metrics::compute(x, y, 0.5, is_au(ch) ? 5.0 : 1.0, is_au(ch));
    }
    metrics_.push_back(std::move(m));
  };
  one(data_->prediction_name.empty() ? "prediction" : data_->prediction_name,
      editor_->doc().curve_set(edit::CurveSet::kPrediction));
  if (compare_) one(compare_->name + " (compared)", compare_->curves);
  return metrics_;
}

void Viewer::start_video_export(const VideoExportRequest& request) {
  if (!editor_) throw Error("open a session first");
  if (export_job_) throw Error("a video export is already running");
  if (modified()) throw Error("the video is made from the saved session: save first (Ctrl+S)");
  export_job_ = std::make_unique<VideoExportJob>(request);
  export_result_.clear();
  status_ = "exporting " + request.output.filename().string() + " ...";
}

void Viewer::poll_export() {
  if (!export_job_ || !export_job_->finished()) return;
  auto job = std::move(export_job_);
  char buf[300];
  if (job->ok())
    std::snprintf(buf, sizeof buf, "exported %s (%ld frames in %.1f s)",
                  job->request().output.string().c_str(), job->frames_total(), job->elapsed_s());
  else
    std::snprintf(buf, sizeof buf, "video export failed: %s", job->error().c_str());
  export_result_ = status_ = buf;
}

bool Viewer::recover_autosave() {
  if (!editor_ || !recovered_) return false;
  edit::Document d = std::move(*recovered_);
  recovered_.reset();
  // Recovery goes through the editor: undoable, and the document shows as modified.
  for (int t = 0; t < edit::kNumTiers; ++t)
    editor_->replace_tier(edit::TierId(t), d.tiers[size_t(t)], "recover autosave");
  for (int c = 0; c < edit::kNumCurveSets; ++c)
    editor_->replace_curves(edit::CurveSet(c), d.curves[size_t(c)], "recover autosave");
  status_ = "recovered the autosave: save to keep it";
  return true;
}

void Viewer::autosave_if_due() {
  if (!editor_ || !editor_->modified() || editor_->revision() == autosaved_revision_) return;
  const double now = wall_seconds();
  if (now - last_autosave_ < options_.autosave_every_s) return;
  last_autosave_ = now;
  try {
    write_autosave(data_->path, editor_->doc());
    autosaved_revision_ = editor_->revision();
  } catch (const std::exception& e) {
    status_ = "autosave failed: " + describe(e);
  }
}

// [SECTION] playback helpers

double Viewer::playhead() const { return playback_->time_s(); }

void Viewer::set_playhead(double t) { playback_->seek(t); }

std::optional<long> Viewer::current_ipu() const {
  if (!editor_) return std::nullopt;
  return editor_->item_at(edit::TierId::kIpus, playhead());
}

void Viewer::toggle_play() {
  if (playback_->playing())
    playback_->pause();
  else
    playback_->play();
}

void Viewer::step_frames(int n) {
  if (!editor_) return;
  const auto& c = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
  const double fps = c.frames() > 0 ? c.fps : 24.0;
  playback_->pause();
  const long k = long(std::llround(playhead() * fps)) + n;
  set_playhead(std::max(0L, k) / fps);
}

void Viewer::fit_view() {
  axis_.t0 = 0;
  axis_.t1 = data_ ? std::max(0.5, data_->audio.duration_s()) : 10.0;
}

// [SECTION] frame

void Viewer::frame() {
  ImGuiIO& io = ImGui::GetIO();
  playback_->update();
  spec_->configure(SpectrogramBand(spec_band_), spec_range_db_, spec_max_hz_);
  spec_->poll();
  if (editor_) video_->update(playhead(), playback_->playing());
  if (editor_ && loop_ipu_) {
    if (auto k = current_ipu(); k && !drag_.stroke.size()) {
      const auto& it = editor_->doc().tier(edit::TierId::kIpus).items[size_t(*k)];
      playback_->set_loop(it.start_s, it.end_s);
    }
  } else {
    playback_->set_loop(0, 0);
  }
  // Keep the playhead in view while playing.
  if (editor_ && playback_->playing() && follow_playhead_) {
    const double t = playhead(), w = axis_.t1 - axis_.t0;
    if (t > axis_.t1 || t < axis_.t0) {
      axis_.t0 = std::max(0.0, t - 0.1 * w);
      axis_.t1 = axis_.t0 + w;
    }
  }

  ImGui::SetNextWindowPos({0, 0});
  ImGui::SetNextWindowSize(io.DisplaySize);
  ImGui::PushStyleVar(ImGuiStyleVar_WindowRounding, 0);
  ImGui::PushStyleVar(ImGuiStyleVar_WindowPadding, {4, 4});
  ImGui::Begin("upperface", nullptr,
               ImGuiWindowFlags_NoDecoration | ImGuiWindowFlags_MenuBar | ImGuiWindowFlags_NoMove |
                   ImGuiWindowFlags_NoBringToFrontOnFocus | ImGuiWindowFlags_NoScrollWithMouse |
                   ImGuiWindowFlags_NoBackground);  // main() clears to WindowBg: no full-window quad
  ImGui::PopStyleVar(2);
  draw_menu();

  const float status_h = ImGui::GetFrameHeight() + 4;
  const ImVec2 origin = ImGui::GetCursorScreenPos();
  const float W = io.DisplaySize.x - 8;
  const float avail_h = io.DisplaySize.y - origin.y - status_h - 4;
  const float head_h = std::max(150.0f, std::floor(avail_h * 0.27f));
  // The metrics of a selected span take the right end of the head row (the heads need little width).
  const bool metrics = show_metrics_ && has_session() && !span_metrics().empty();
  const float metrics_w = metrics ? std::min(500.0f, W * 0.45f) : 0.0f;
  rects_.head = {origin.x, origin.y, origin.x + W - (metrics ? metrics_w + 4 : 0), origin.y + head_h};
  rects_.metrics = metrics ? ImVec4{rects_.head.z + 4, origin.y, origin.x + W, origin.y + head_h} : ImVec4{};
  // The source video takes the left of the head row, at its own aspect ratio.
  const bool video = has_session() && (video_->has_video() || !video_->error().empty());
  if (video) {
    const double aspect =
        video_->has_video() ? double(video_->info().width) / video_->info().height : 4.0 / 3.0;
    const float vw = std::clamp(float(head_h * aspect), 160.0f, (rects_.head.z - rects_.head.x) * 0.45f);
    rects_.video = {rects_.head.x, rects_.head.y, rects_.head.x + vw, rects_.head.w};
    rects_.head.x += vw + 4;
    draw_video(rects_.video);
  } else {
    rects_.video = {};
  }
  draw_head(rects_.head);
  if (metrics) draw_metrics();
  ImGui::SetCursorScreenPos({origin.x, origin.y + head_h + 4});
  const ImVec2 tb = ImGui::GetCursorScreenPos();
  draw_toolbar();
  rects_.toolbar = {tb.x, tb.y, tb.x + W, ImGui::GetCursorScreenPos().y};
  draw_timeline();
  ImGui::SetCursorScreenPos({origin.x, io.DisplaySize.y - status_h});
  draw_status();
  draw_dialogs();
  ImGui::End();

  handle_shortcuts();
  run_deferred();
  poll_prediction();
  poll_export();
  autosave_if_due();
}

void Viewer::draw_menu() {
  if (!ImGui::BeginMenuBar()) return;
  if (ImGui::BeginMenu("File")) {
    if (ImGui::MenuItem("Save", "Ctrl+S", false, has_session())) defer([this] { save(); });
    if (ImGui::MenuItem("Export tiers and curves...", "Ctrl+E", false, has_session())) {
      export_open_ = true;
      export_buf_ = data_->path.parent_path().string() + "/export";
    }
    if (ImGui::MenuItem("Export video...", nullptr, false, has_session() && !export_job_)) {
      video_open_ = true;
      std::filesystem::path v = data_->path;
      video_buf_ = v.replace_extension(".mp4").string();
    }
    if (ImGui::MenuItem("Cancel the video export", nullptr, false, export_job_ != nullptr))
      export_job_->cancel();
    ImGui::Separator();
    if (ImGui::BeginMenu("Open recent", !recent_.empty())) {
      for (const auto& r : recent_)
        if (ImGui::MenuItem(r.string().c_str())) defer([this, r] { open(r); });
      ImGui::EndMenu();
    }
    ImGui::Separator();
    if (ImGui::MenuItem("Quit", "Ctrl+Q")) {
      if (request_close()) quit_ = true;
    }
    ImGui::EndMenu();
  }
  if (ImGui::BeginMenu("Edit")) {
    const bool ed = has_session();
    const std::string u = ed && editor_->can_undo() ? "Undo " + editor_->undo_description() : "Undo";
    const std::string r = ed && editor_->can_redo() ? "Redo " + editor_->redo_description() : "Redo";
    if (ImGui::MenuItem(u.c_str(), "Ctrl+Z", false, ed && editor_->can_undo()))
      defer([this] { editor_->undo(); });
    if (ImGui::MenuItem(r.c_str(), "Ctrl+Y", false, ed && editor_->can_redo()))
      defer([this] { editor_->redo(); });
    ImGui::EndMenu();
  }
  if (ImGui::BeginMenu("Model")) {
    if (ImGui::MenuItem("Predict...", nullptr, false, has_session() && !job_)) predict_open_ = true;
    if (ImGui::MenuItem("Cancel the prediction", nullptr, false, job_ != nullptr)) job_->cancel();
    ImGui::Separator();
    const bool has_pred = has_session() && editor_->doc().curve_set(edit::CurveSet::kPrediction).frames() > 0;
    if (ImGui::MenuItem("Keep this prediction for comparison", nullptr, false, has_pred))
      defer([this] { keep_for_comparison(); });
    if (ImGui::BeginMenu("Compare with", has_session() && !data_->session.predictions.empty())) {
      for (const auto& p : data_->session.predictions)
        if (ImGui::MenuItem(p.name.c_str(), nullptr, compare_ && compare_->name == p.name)) {
          const std::string n = p.name;
          defer([this, n] { compare_with(n); });
        }
      ImGui::EndMenu();
    }
    if (ImGui::MenuItem("Clear the comparison", nullptr, false, compare_.has_value()))
      defer([this] { clear_comparison(); });
    ImGui::EndMenu();
  }
  if (ImGui::BeginMenu("View")) {
    ImGui::MenuItem("Heads side by side", nullptr, &side_by_side_);
    if (ImGui::MenuItem("  predicted | ground truth", nullptr,
                        head_layout_ == HeadLayout::kPredictionAndTruth))
      head_layout_ = HeadLayout::kPredictionAndTruth;
    if (ImGui::MenuItem("  predicted | compared", nullptr,
                        head_layout_ == HeadLayout::kPredictionAndComparison, compare_.has_value()))
      head_layout_ = HeadLayout::kPredictionAndComparison;
    if (ImGui::MenuItem("  predicted | compared | ground truth", nullptr, head_layout_ == HeadLayout::kAll,
                        compare_.has_value()))
      head_layout_ = HeadLayout::kAll;
    ImGui::MenuItem("Metrics of the selected span", nullptr, &show_metrics_);
    ImGui::MenuItem("Follow the playhead", nullptr, &follow_playhead_);
    if (ImGui::BeginMenu("Video offset", video_->has_video())) {
      ImGui::TextUnformatted("The video starts this many seconds after the audio (negative: before).");
      ImGui::SetNextItemWidth(200);
      const double frame = video_->info().fps > 0 ? 1.0 / video_->info().fps : 0.04;
      if (ImGui::InputDouble("offset (s)", &offset_buf_, frame, 10 * frame, "%.3f")) {
        const double o = offset_buf_;
        defer([this, o] { set_video_offset(o); });
      }
      ImGui::EndMenu();
    }
    if (ImGui::BeginMenu("Spectrogram")) {
      ImGui::RadioButton("off", &spec_band_, 0);
      ImGui::RadioButton("wide-band (5 ms)", &spec_band_, 1);
      ImGui::RadioButton("narrow-band (30 ms)", &spec_band_, 2);
      ImGui::SetNextItemWidth(200);
      ImGui::SliderFloat("dynamic range (dB)", &spec_range_db_, 10.0f, 100.0f, "%.0f");
      ImGui::SetNextItemWidth(200);
      ImGui::SliderFloat("maximum frequency (Hz)", &spec_max_hz_, 1000.0f, 10000.0f, "%.0f");
      ImGui::EndMenu();
    }
    ImGui::MenuItem("3D head (off: 2D schematic, faster on software GL)", nullptr, &use_3d_head_,
                    head_view_ != nullptr);
    if (ImGui::MenuItem("Fit the whole recording", "F")) fit_view();
    ImGui::EndMenu();
  }
  // The path field: open a session by typing its path (recent ones are in File).
  ImGui::SetNextItemWidth(420);
  if (ImGui::InputTextWithHint("##path", "session.json path (Enter opens; or drop a file on the window)",
                               &path_buf_, ImGuiInputTextFlags_EnterReturnsTrue)) {
    const std::string p = path_buf_;
    defer([this, p] { open(p); });
  }
  ImGui::EndMenuBar();
}

void Viewer::draw_toolbar() {
  if (!has_session()) {
    ImGui::TextUnformatted(
        "No session open. Type a session path above, pick File > Open recent, or drop a "
        "session .json on the window.");
    return;
  }
  if (ImGui::Button(playback_->playing() ? "Pause" : "Play")) defer([this] { toggle_play(); });
  ImGui::SameLine();
  if (ImGui::Button("|<")) defer([this] { step_frames(-1); });
  ImGui::SameLine();
  if (ImGui::Button(">|")) defer([this] { step_frames(1); });
  ImGui::SameLine();
  ImGui::Checkbox("Loop IPU", &loop_ipu_);
  ImGui::SameLine();
  float speed = float(playback_->speed());
  ImGui::SetNextItemWidth(90);
  if (ImGui::SliderFloat("##speed", &speed, 0.25f, 2.0f, "%.2fx")) playback_->set_speed(speed);
  ImGui::SameLine();
  ImGui::Text("%7.3f s", playhead());
  ImGui::SameLine();
  ImGui::TextDisabled("|");
  ImGui::SameLine();
  int tool = int(tool_);
  ImGui::RadioButton("Select", &tool, int(Tool::kSelect));
  ImGui::SameLine();
  ImGui::RadioButton("Draw", &tool, int(Tool::kDraw));
  ImGui::SameLine();
  ImGui::RadioButton("Keyframes", &tool, int(Tool::kKeyframe));
  tool_ = Tool(tool);
  ImGui::SameLine();
  int target = int(edit_target_);
  ImGui::SetNextItemWidth(110);
  const char* targets[] = {"ground truth", "prediction"};
  ImGui::Combo("##target", &target, targets, 2);
  edit_target_ = edit::CurveSet(target);
  const bool has_sel = sel_b_ > sel_a_;
  ImGui::SameLine();
  ImGui::BeginDisabled(!has_sel);
  if (ImGui::Button("Smooth")) {
    defer([this] {
      for (int c = 0; c < kNumChannels; ++c)
        if (visible_[size_t(c)]) editor_->smooth(edit_target_, channel_at(c), sel_a_, sel_b_, 2, 2);
    });
  }
  ImGui::SameLine();
  if (ImGui::Button("x1.5")) {
    defer([this] {
      for (int c = 0; c < kNumChannels; ++c)
        if (visible_[size_t(c)]) editor_->scale(edit_target_, channel_at(c), sel_a_, sel_b_, 1.5f, 0.0f);
    });
  }
  ImGui::SameLine();
  if (ImGui::Button("x0.5")) {
    defer([this] {
      for (int c = 0; c < kNumChannels; ++c)
        if (visible_[size_t(c)]) editor_->scale(edit_target_, channel_at(c), sel_a_, sel_b_, 0.5f, 0.0f);
    });
  }
  ImGui::SameLine();
  if (ImGui::Button("+ annotation")) {
    defer([this] {
      editor_->add_interval(edit::TierId::kAnnotations, sel_a_, sel_b_, "");
      selected_ = {edit::TierId::kAnnotations, *editor_->item_at(edit::TierId::kAnnotations, sel_a_)};
      rename_buf_.clear();
      rename_open_ = true;
    });
  }
  ImGui::EndDisabled();
  if (tool_ == Tool::kKeyframe) {
    ImGui::SameLine();
    ImGui::Checkbox("smooth", &smooth_keys_);
    ImGui::SameLine();
    ImGui::BeginDisabled(keys_.size() < 2);
    if (ImGui::Button("Apply keys")) {
      defer([this] {
        editor_->set_keyframes(edit_target_, channel_at(key_channel_), keys_,
                               smooth_keys_ ? edit::Interpolation::kSmooth : edit::Interpolation::kLinear);
        keys_.clear();
      });
    }
    ImGui::EndDisabled();
  }
  // Channel toggles, coloured like their legend.
  for (int c = 0; c < kNumChannels; ++c) {
    if (c > 0) ImGui::SameLine();
    bool v = visible_[size_t(c)];
    if (ImGui::Checkbox(std::string(name(channel_at(c))).c_str(), &v)) visible_[size_t(c)] = v;
  }
  ImGui::SameLine();
  ImGui::TextDisabled("|");
  ImGui::SameLine();
  const auto& gt = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
  const auto& pr = editor_->doc().curve_set(edit::CurveSet::kPrediction);
  ImGui::TextColored(ImVec4(0.35f, 0.70f, 1.0f, 1), "ground truth%s",
                     gt.frames() == 0 ? " (none)"
                     : gt.synthetic   ? " (SYNTHETIC)"
                                      : "");
  ImGui::SameLine();
  ImGui::TextColored(
      ImVec4(1.0f, 0.55f, 0.15f, 1), "prediction%s",
      pr.frames() == 0
          ? " (none)"
          : ("" + (data_->prediction_name.empty() ? std::string() : ": " + data_->prediction_name)).c_str());
  if (compare_) {
    ImGui::SameLine();
    ImGui::TextColored(ImVec4(0.47f, 0.9f, 0.47f, 1), "compared: %s", compare_->name.c_str());
  }
}

// [SECTION] head view

void Viewer::draw_head(const ImVec4& r) {
  ImDrawList* dl = ImGui::GetWindowDrawList();
  dl->AddRectFilled(lo(r), hi(r), IM_COL32(24, 26, 30, 255));
  dl->AddRect(lo(r), hi(r), IM_COL32(90, 90, 100, 255));
  // Orbit (drag), zoom (wheel), reset (double-click) over the head view.
  ImGui::SetCursorScreenPos(lo(r));
  ImGui::InvisibleButton("##head", {r.z - r.x, r.w - r.y});
  if (ImGui::IsItemActive() && ImGui::IsMouseDragging(ImGuiMouseButton_Left)) {
    orbit_.yaw -= ImGui::GetIO().MouseDelta.x * 0.01f;
    orbit_.pitch = std::clamp(orbit_.pitch + ImGui::GetIO().MouseDelta.y * 0.01f, -1.2f, 1.2f);
  }
  if (ImGui::IsItemHovered()) {
    // A tooltip, not a label: three panels leave no free corner for it.
    if (!ImGui::IsItemActive()) ImGui::SetTooltip("drag: orbit  wheel: zoom  double-click: reset");
    orbit_.zoom = std::clamp(orbit_.zoom * std::pow(1.1f, ImGui::GetIO().MouseWheel), 0.3f, 4.0f);
    if (ImGui::IsMouseDoubleClicked(ImGuiMouseButton_Left)) orbit_ = {};
  }
  if (!has_session()) {
    dl->AddText({r.x + 12, r.y + 10}, IM_COL32(160, 160, 160, 255), "3D head view (no session open)");
    return;
  }
  const Curves& pred = editor_->doc().curve_set(edit::CurveSet::kPrediction);
  const Curves& gt = editor_->doc().curve_set(edit::CurveSet::kGroundTruth);
  const std::string gt_label = gt.synthetic ? "ground truth (SYNTHETIC)" : "ground truth";
  const std::string pred_label =
      "predicted" + (data_->prediction_name.empty() ? "" : ": " + data_->prediction_name);
  // The panels: predicted, compared, ground truth, as the layout asks and the curves exist.
  std::vector<HeadPanel> panels;
  const bool cmp = compare_ && compare_->curves.frames() > 0;
  if (pred.frames() > 0) panels.push_back({&pred, pred_label, kPredictionColour});
  if (side_by_side_ || panels.empty()) {
    if (cmp && head_layout_ != HeadLayout::kPredictionAndTruth)
      panels.push_back({&compare_->curves, "compared: " + compare_->name, kComparisonColour});
    if (gt.frames() > 0 && (head_layout_ != HeadLayout::kPredictionAndComparison || !cmp || panels.empty()))
      panels.push_back({&gt, gt_label, kTruthColour});
  }
  if (panels.empty()) return;
  if (head_view_ && use_3d_head_) {
    draw_head_3d(dl, r, panels);
    return;
  }
  const float pw = (r.z - r.x) / float(panels.size());
  for (size_t p = 0; p < panels.size(); ++p)
    draw_head_schematic(dl, {r.x + pw * float(p), r.y}, {r.x + pw * float(p + 1), r.w}, *panels[p].curves,
                        panels[p].label.c_str());
}

void Viewer::draw_head_3d(ImDrawList* dl, const ImVec4& r, const std::vector<HeadPanel>& panels) {
  const ImGuiIO& io = ImGui::GetIO();
  // Each head is drawn into a viewport of at most 1.3:1 centred in its slot of the panel: the head
  // fills the height anyway, and software GL shades every pixel of the viewport (the background
  // gradient included), so a narrower viewport is cheaper. The slot's sides get the same gradient.
  const float sx = io.DisplayFramebufferScale.x, sy = io.DisplayFramebufferScale.y;
  const float slot = (r.z - r.x) / float(panels.size());
  const float k = options_.head_scale;
  const int h = std::max(1, int(((r.w - r.y) * sy - 2) * k));
  const int w = std::max(1, std::min(int((slot * sx - 2) * k), int(float(h) * 1.3f)));
  std::vector<std::array<float, kNumChannels>> rows;
  for (const auto& p : panels) rows.push_back(sample(*p.curves, playhead()));
  std::vector<const float*> values;
  for (const auto& row : rows) values.push_back(row.data());
  // Software GL draws the head slowly: while playing it draws the level-of-detail head, and once
  // paused the full one. It redraws only when the values shown, the camera, the size or the level
  // changed (the curves are sampled at the playhead, so a paused or slow-moving head costs nothing).
  const bool lod = playback_->playing();
  std::string key;
  {
    char buf[96];
    std::snprintf(buf, sizeof buf, "%g %g %g %d %d %d|", orbit_.yaw, orbit_.pitch, orbit_.zoom, w, h,
                  int(lod));
    key = buf;
    for (const auto& row : rows)
      key.append(reinterpret_cast<const char*>(row.data()), sizeof(float) * row.size());
  }
  unsigned tex = head_tex_;
  try {
    if (key != head_key_ || !tex) {
      if (options_.profile) glFinish();
      const double t0 = wall_seconds();
      tex = head_tex_ = head_view_->draw(values, playhead(), w, h, orbit_, lod);
      head_lod_shown_ = lod && head_view_->lod_head().vertex_count() < head_view_->head().vertex_count();
      if (options_.profile) {
        glFinish();
        profile_.head_s += wall_seconds() - t0;
        ++profile_.head_draws;
        profile_.head_lod_draws += lod;
      }
    }
    head_key_ = key;
  } catch (const std::exception& e) {
    head_error_ = describe(e);
    status_ = "3D head failed (" + head_error_ + "): showing a 2D schematic";
    head_view_.reset();
    return;
  }
  const ImU32 top = IM_COL32(92, 102, 115, 255), bottom = IM_COL32(41, 43, 51, 255);  // background.frag's
  const float n = float(panels.size()), vw = float(w) / (sx * k);
  for (size_t p = 0; p < panels.size(); ++p) {
    const float x0 = r.x + slot * float(p), xc = x0 + (slot - vw) / 2;
    dl->AddRectFilledMultiColor({x0 + 1, r.y + 1}, {x0 + slot, r.w - 1}, top, top, bottom, bottom);
    // Opaque: without blending llvmpipe writes the texels instead of reading and mixing the target.
    dl->AddCallback(opaque_draw, nullptr);
    dl->AddImage(ImTextureID(intptr_t(tex)), {xc, r.y + 1}, {xc + vw, r.w - 1}, {float(p) / n, 1},
                 {float(p + 1) / n, 0});
    dl->AddCallback(ImDrawCallback_ResetRenderState, nullptr);
  }
  for (size_t p = 0; p < panels.size(); ++p) {
    const float x = r.x + slot * float(p);
    if (p > 0) dl->AddLine({x, r.y}, {x, r.w}, IM_COL32(90, 90, 100, 255));
    dl->AddText({x + 10, r.y + 8}, panels[p].colour, panels[p].label.c_str());
    char buf[96];
    const auto& v = rows[p];
    // Narrow slots (three heads) get the short form, so the texts of neighbours do not overlap.
    std::snprintf(buf, sizeof buf,
                  slot < 330 ? "p %+.2f y %+.2f r %+.2f rad" : "pitch %+.3f  yaw %+.3f  roll %+.3f rad",
                  v[size_t(index(Channel::RX))], v[size_t(index(Channel::RY))],
                  v[size_t(index(Channel::RZ))]);
    dl->AddText({x + 10, r.w - 22}, IM_COL32(200, 200, 200, 255), buf);
  }
}

// A 2D stand-in for the 3D head when upperface_render cannot load or draw it: the same curves drive brows
// (AU01/02 raise, AU04 lower), lids (AU05 open, AU07 tighten), cheeks (AU06) and the head's
// pitch/yaw/roll, so the view follows the playhead exactly as the 3D head will.
void Viewer::draw_head_schematic(ImDrawList* dl, ImVec2 a, ImVec2 b, const Curves& c, const char* label) {
  std::array<float, kNumChannels> v{};
  if (c.frames() > 0) v = sample(c, playhead());
  auto V = [&](Channel ch) { return v[size_t(index(ch))]; };
  const ImVec2 ctr{(a.x + b.x) / 2, (a.y + b.y) / 2 + 6};
  const float s = std::min(b.x - a.x, b.y - a.y) * 0.36f * orbit_.zoom;
  const float roll = V(Channel::RZ), yaw = V(Channel::RY) - orbit_.yaw, pitch = V(Channel::RX) + orbit_.pitch;
  const float cr = std::cos(roll), sr = std::sin(roll);
  // Face-space (x right, y down, unit = s) to screen, with yaw/pitch as a shift of the features.
  auto P = [&](float x, float y) {
    const float fx = x + 0.35f * std::sin(yaw) * (1.0f - 0.5f * std::abs(x));
    const float fy = y + 0.35f * std::sin(pitch);
    return ImVec2{ctr.x + s * (cr * fx - sr * fy), ctr.y + s * (sr * fx + cr * fy)};
  };
  const ImU32 skin = IM_COL32(200, 170, 150, 255), line = IM_COL32(60, 40, 35, 255);
  std::vector<ImVec2> outline;
  for (int i = 0; i < 48; ++i) {
    const float th = float(i) / 48 * 6.2831853f;
    outline.push_back({ctr.x + s * (cr * 0.8f * std::cos(th) - sr * 1.0f * std::sin(th)),
                       ctr.y + s * (sr * 0.8f * std::cos(th) + cr * 1.0f * std::sin(th))});
  }
  dl->AddConvexPolyFilled(outline.data(), int(outline.size()), skin);
  for (int side = -1; side <= 1; side += 2) {
    const float ex = 0.32f * float(side);
    // Brows: inner end by AU01, outer end by AU02, both down by AU04 (units: AU intensity 0..5).
    const float raise_in = 0.05f * V(Channel::AU01) - 0.04f * V(Channel::AU04);
    const float raise_out = 0.05f * V(Channel::AU02) - 0.02f * V(Channel::AU04);
    dl->AddLine(P(ex - 0.15f * float(side), -0.30f - raise_in),
                P(ex + 0.17f * float(side), -0.30f - raise_out), line, std::max(2.0f, s * 0.05f));
    // Eye: opening by AU05 (wider) and AU07 (narrower); cheek AU06 pushes the lower lid up.
    const float open =
        std::clamp(0.06f + 0.025f * V(Channel::AU05) - 0.012f * V(Channel::AU07) - 0.008f * V(Channel::AU06),
                   0.008f, 0.2f);
    std::vector<ImVec2> eye;
    for (int i = 0; i < 20; ++i) {
      const float th = float(i) / 20 * 6.2831853f;
      eye.push_back(P(ex + 0.12f * std::cos(th), -0.12f + open * std::sin(th)));
    }
    dl->AddConvexPolyFilled(eye.data(), int(eye.size()), IM_COL32(245, 245, 245, 255));
    dl->AddCircleFilled(P(ex, -0.12f), std::min(open, 0.05f) * s, IM_COL32(50, 60, 80, 255));
    if (V(Channel::AU06) > 0.5f)
      dl->AddBezierQuadratic(P(ex - 0.13f, 0.08f), P(ex, 0.08f - 0.02f * V(Channel::AU06)),
                             P(ex + 0.13f, 0.08f), IM_COL32(190, 110, 100, 255), 2.0f);
  }
  dl->AddLine(P(0, -0.05f), P(0, 0.22f), line, 2.0f);
  dl->AddBezierQuadratic(P(-0.22f, 0.48f), P(0, 0.52f), P(0.22f, 0.48f), line, 2.0f);
  char buf[160];
  std::snprintf(buf, sizeof buf, "%s  (2D schematic%s)", label,
                head_view_ ? "" : ": the 3D head is unavailable");
  dl->AddText({a.x + 10, a.y + 8}, IM_COL32(220, 220, 220, 255), buf);
  std::snprintf(buf, sizeof buf, "pitch %+.3f  yaw %+.3f  roll %+.3f rad", V(Channel::RX), V(Channel::RY),
                V(Channel::RZ));
  dl->AddText({a.x + 10, b.y - 22}, IM_COL32(170, 170, 170, 255), buf);
}

// [SECTION] status bar and dialogs

void Viewer::draw_status() {
  const ImVec2 p = ImGui::GetCursorScreenPos();
  if (job_) {
    char buf[200];
    std::snprintf(buf, sizeof buf, "%s  %.0f s", job_->stage().c_str(), job_->elapsed_s());
    ImGui::ProgressBar(float(job_->fraction()), {260, 0}, buf);
    ImGui::SameLine();
    if (ImGui::SmallButton("cancel")) job_->cancel();
    ImGui::SameLine();
  }
  if (export_job_) {
    char buf[200];
    std::snprintf(buf, sizeof buf, "video %ld/%ld frames  %.0f s", export_job_->frames_done(),
                  export_job_->frames_total(), export_job_->elapsed_s());
    ImGui::ProgressBar(float(export_job_->fraction()), {260, 0}, buf);
    ImGui::SameLine();
    if (ImGui::SmallButton("cancel##video")) export_job_->cancel();
    ImGui::SameLine();
  }
  if (has_session()) {
    const double t = playhead();
    std::string word;
    if (auto k = editor_->item_at(edit::TierId::kWords, t))
      word = editor_->doc().tier(edit::TierId::kWords).items[size_t(*k)].label;
    ImGui::Text("%s | t %.3f s | word \"%s\" | %s%s | %s", modified() ? "modified" : "saved", t, word.c_str(),
                playback_->has_device() ? "" : "silent: ", playback_->status().c_str(), status_.c_str());
  } else {
    ImGui::TextUnformatted(status_.c_str());
  }
  rects_.status = {p.x, p.y, ImGui::GetIO().DisplaySize.x, ImGui::GetIO().DisplaySize.y};
  if (recovered_) {
    ImGui::SameLine();
    ImGui::TextColored({1, 0.8f, 0.2f, 1}, "autosave newer than the session:");
    ImGui::SameLine();
    if (ImGui::SmallButton("recover")) defer([this] { recover_autosave(); });
    ImGui::SameLine();
    if (ImGui::SmallButton("discard")) {
      recovered_.reset();
      std::error_code ec;
      std::filesystem::remove(autosave_path(data_->path), ec);
    }
  }
}

void Viewer::draw_dialogs() {
  if (confirm_close_) {
    ImGui::OpenPopup("Unsaved changes");
    confirm_close_ = false;
  }
  if (ImGui::BeginPopupModal("Unsaved changes", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
    ImGui::Text("%s has unsaved changes.", data_ ? data_->path.filename().string().c_str() : "The session");
    if (ImGui::Button("Save and quit")) {
      defer([this] {
        save();
        quit_ = true;
      });
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Quit without saving")) {
      quit_ = true;
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Cancel") || ImGui::IsKeyPressed(GLFW_KEY_ESCAPE)) ImGui::CloseCurrentPopup();
    ImGui::EndPopup();
  }
  if (rename_open_) {
    ImGui::OpenPopup("Label");
    rename_open_ = false;
  }
  if (ImGui::BeginPopupModal("Label", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
    if (ImGui::IsWindowAppearing()) ImGui::SetKeyboardFocusHere();
    const bool enter = ImGui::InputText("##label", &rename_buf_, ImGuiInputTextFlags_EnterReturnsTrue);
    if ((enter || ImGui::Button("OK")) && selected_) {
      const auto [tier, item] = *selected_;
      const std::string label = rename_buf_;
      defer([this, tier = tier, item = item, label] { editor_->rename(tier, item, label); });
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Cancel") || ImGui::IsKeyPressed(GLFW_KEY_ESCAPE)) ImGui::CloseCurrentPopup();
    ImGui::EndPopup();
  }
  if (predict_open_) {
    ImGui::OpenPopup("Predict");
    predict_open_ = false;
  }
  if (ImGui::BeginPopupModal("Predict", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
    ImGui::TextUnformatted("Runs the model on this session's audio and words in the background.");
    ImGui::SetNextItemWidth(480);
    ImGui::InputTextWithHint("checkpoint", "model .safetensors", &model_buf_);
    ImGui::RadioButton("the model's own (as say)", &decode_mode_, 0);
    ImGui::SameLine();
    ImGui::RadioButton("greedy", &decode_mode_, 1);
    ImGui::SameLine();
    ImGui::RadioButton("sampled", &decode_mode_, 2);
    if (decode_mode_ == 2) {
      ImGui::SetNextItemWidth(120);
      ImGui::SliderFloat("temperature", &temperature_, 0.1f, 2.0f, "%.2f");
      ImGui::SetNextItemWidth(120);
      ImGui::InputInt("seed", &seed_);
    }
    ImGui::TextUnformatted("inputs dropped (zeroed, as training's --ablate):");
    ImGui::SameLine();
    ImGui::Checkbox("speech (F0)", &drop_speech_);
    ImGui::SameLine();
    ImGui::Checkbox("text (embeddings)", &drop_text_);
    const bool has_pred = editor_ && editor_->doc().curve_set(edit::CurveSet::kPrediction).frames() > 0;
    if (has_pred && !compare_)
      ImGui::TextDisabled("tip: Model > Keep this prediction for comparison first, to compare the two");
    if (ImGui::Button("Run")) {
      const std::string m = model_buf_;
      defer([this, m] {
        start_prediction(m, Decoding(decode_mode_), temperature_, (unsigned long)std::max(0, seed_),
                         drop_speech_, drop_text_);
      });
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Cancel") || ImGui::IsKeyPressed(GLFW_KEY_ESCAPE)) ImGui::CloseCurrentPopup();
    ImGui::EndPopup();
  }
  if (video_open_) {
    ImGui::OpenPopup("Export video");
    video_open_ = false;
  }
  if (ImGui::BeginPopupModal("Export video", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
    ImGui::TextUnformatted(
        "Renders the saved session with sound (H.264 + AAC) by running `upperface render`\n"
        "in the background; the progress is in the status bar.");
    ImGui::SetNextItemWidth(480);
    ImGui::InputText("output", &video_buf_);
    const bool can_pair = editor_ && editor_->doc().curve_set(edit::CurveSet::kPrediction).frames() > 0 &&
                          editor_->doc().curve_set(edit::CurveSet::kGroundTruth).frames() > 0;
    if (!can_pair) video_layout_ = 1;
    ImGui::BeginDisabled(!can_pair);
    ImGui::RadioButton("predicted | ground truth", &video_layout_, 0);
    ImGui::EndDisabled();
    ImGui::SameLine();
    ImGui::RadioButton("one head", &video_layout_, 1);
    if (video_layout_ == 2 && !(can_pair && video_->has_video())) video_layout_ = 0;
    ImGui::SameLine();
    ImGui::BeginDisabled(!(can_pair && video_->has_video()));
    ImGui::RadioButton("source video | predicted | ground truth", &video_layout_, 2);
    ImGui::EndDisabled();
    const char* sizes[] = {"640x480", "1280x720", "1920x1080"};
    ImGui::SetNextItemWidth(120);
    ImGui::Combo("size", &video_size_, sizes, 3);
    const bool dirty = modified();
    if (dirty)
      ImGui::TextColored({1, 0.8f, 0.2f, 1}, "Unsaved edits: the video is made from the saved session.");
    if (ImGui::Button(dirty ? "Save and export" : "Export")) {
      VideoExportRequest q;
      q.cli = default_cli_path();
      q.session = data_->path;
      q.output = video_buf_;
      q.layout = video_layout_ == 0 ? "pred-vs-gt" : video_layout_ == 1 ? "single" : "video-pred-gt";
      const int W[] = {640, 1280, 1920}, H[] = {480, 720, 1080};
      q.width = W[video_size_] - (video_layout_ == 2 ? W[video_size_] % 6 : 0);  // three even panels
      q.height = H[video_size_];
      q.prediction = data_->prediction_name;
      defer([this, q, dirty] {
        if (dirty) save();
        start_video_export(q);
      });
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Cancel") || ImGui::IsKeyPressed(GLFW_KEY_ESCAPE)) ImGui::CloseCurrentPopup();
    ImGui::EndPopup();
  }
  if (export_open_) {
    ImGui::OpenPopup("Export");
    export_open_ = false;
  }
  if (ImGui::BeginPopupModal("Export", nullptr, ImGuiWindowFlags_AlwaysAutoResize)) {
    ImGui::TextUnformatted(
        "Writes PREFIX.TextGrid and PREFIX.eaf (ELAN; tiers words, ipus, annotations) and\n"
        "PREFIX.truth.csv / PREFIX.prediction.csv (the curves, OpenFace column names).");
    ImGui::SetNextItemWidth(480);
    ImGui::InputText("prefix", &export_buf_);
    if (ImGui::Button("Export")) {
      const std::string prefix = export_buf_;
      defer([this, prefix] {
        export_textgrid(editor_->doc(), prefix + ".TextGrid");
        export_textgrid(editor_->doc(), prefix + ".eaf");
        for (int s = 0; s < edit::kNumCurveSets; ++s)
          if (editor_->doc().curves[size_t(s)].frames() > 0)
            export_curves(editor_->doc(), edit::CurveSet(s),
                          prefix + "." + std::string(edit::curve_set_name(edit::CurveSet(s))) + ".csv");
        status_ = "exported " + prefix + ".*";
      });
      ImGui::CloseCurrentPopup();
    }
    ImGui::SameLine();
    if (ImGui::Button("Cancel") || ImGui::IsKeyPressed(GLFW_KEY_ESCAPE)) ImGui::CloseCurrentPopup();
    ImGui::EndPopup();
  }
}

// [SECTION] metrics of the selected span

void Viewer::draw_metrics() {
  const auto& ms = span_metrics();
  const ImVec4 r = rects_.metrics;
  ImGui::SetCursorScreenPos({r.x, r.y});
  ImGui::BeginChild("##metrics", {r.z - r.x, r.w - r.y}, true);
  ImGui::Text("Metrics of %.3f - %.3f s", ms[0].t0, ms[0].t1);
  ImGui::SameLine(ImGui::GetContentRegionMax().x - ImGui::CalcTextSize("hide").x - 8);
  if (ImGui::SmallButton("hide")) show_metrics_ = false;
  for (const auto& m : ms) {
    const ImU32 col =
        m.prediction.find("(compared)") != std::string::npos ? kComparisonColour : kPredictionColour;
    ImGui::PushStyleColor(ImGuiCol_Text, col);
    ImGui::Text("%s vs ground truth, %ld frames", m.prediction.c_str(), m.ch[0].frames);
    ImGui::PopStyleColor();
    // Channels as columns, the four metrics as rows: compact enough to sit beside the heads.
    ImGui::PushStyleVar(ImGuiStyleVar_CellPadding, {3, 0});
    if (ImGui::BeginTable(m.prediction.c_str(), 1 + kNumChannels,
                          ImGuiTableFlags_Borders | ImGuiTableFlags_SizingFixedFit)) {
      ImGui::TableSetupColumn("");
      for (int c = 0; c < kNumChannels; ++c)
        ImGui::TableSetupColumn(std::string(name(channel_at(c))).c_str());
      ImGui::TableHeadersRow();
      struct Row {
        const char* label;
        double metrics::ChannelMetrics::*field;
        const char* fmt;
      };
      const Row rows[] = {{"RMSE (raw)", &metrics::ChannelMetrics::rmse_raw, "%.3f"},
                          {"PCC", &metrics::ChannelMetrics::pcc, "%+.2f"},
                          {"AHR %", &metrics::ChannelMetrics::ahr, "%.0f"},
                          {"NAHR %", &metrics::ChannelMetrics::nahr, "%.0f"}};
      for (const Row& row : rows) {
        ImGui::TableNextRow();
        ImGui::TableNextColumn();
        ImGui::TextUnformatted(row.label);
        for (int c = 0; c < kNumChannels; ++c) {
          ImGui::TableNextColumn();
          const double v = m.ch[size_t(c)].*row.field;
          if (std::isnan(v))
            ImGui::TextDisabled("-");
          else
            ImGui::Text(row.fmt, v);
        }
      }
      ImGui::EndTable();
    }
    ImGui::PopStyleVar();
  }
  ImGui::TextDisabled("unfiltered (core/metrics.hpp); AU active above 0.5; '-': undefined");
  ImGui::EndChild();
}

// [SECTION] keyboard shortcuts (ELAN / Praat style; docs/viewer.md has the table)

void Viewer::handle_shortcuts() {
  ImGuiIO& io = ImGui::GetIO();
  // No shortcuts while typing or while a dialog is open (Escape belongs to the dialog).
  if (io.WantTextInput || ImGui::IsPopupOpen(nullptr, ImGuiPopupFlags_AnyPopupId)) return;
  const bool ctrl = io.KeyCtrl, shift = io.KeyShift;
  auto pressed = [](int key, bool repeat = false) { return ImGui::IsKeyPressed(key, repeat); };
  if (ctrl && pressed(GLFW_KEY_Q)) {
    if (request_close()) quit_ = true;
  }
  if (!has_session()) return;
  if (ctrl && pressed(GLFW_KEY_S)) defer([this] { save(); });
  if (ctrl && pressed(GLFW_KEY_E)) {
    export_open_ = true;
    export_buf_ = data_->path.parent_path().string() + "/export";
  }
  if (ctrl && ((pressed(GLFW_KEY_Z, true) && !shift))) defer([this] { editor_->undo(); });
  if (ctrl && (pressed(GLFW_KEY_Y, true) || (shift && pressed(GLFW_KEY_Z, true))))
    defer([this] { editor_->redo(); });
  if (ctrl) return;
  if (pressed(GLFW_KEY_SPACE) || pressed(GLFW_KEY_TAB)) defer([this] { toggle_play(); });
  if (pressed(GLFW_KEY_LEFT, true))
    defer([this, shift] { shift ? set_playhead(playhead() - 1.0) : step_frames(-1); });
  if (pressed(GLFW_KEY_RIGHT, true))
    defer([this, shift] { shift ? set_playhead(playhead() + 1.0) : step_frames(1); });
  if (pressed(GLFW_KEY_HOME)) defer([this] { set_playhead(0); });
  if (pressed(GLFW_KEY_END)) defer([this] { set_playhead(data_->audio.duration_s()); });
  if (pressed(GLFW_KEY_L)) loop_ipu_ = !loop_ipu_;
  if (pressed(GLFW_KEY_F)) fit_view();
  if (pressed(GLFW_KEY_LEFT_BRACKET)) playback_->set_speed(playback_->speed() / std::sqrt(2.0));
  if (pressed(GLFW_KEY_RIGHT_BRACKET)) playback_->set_speed(playback_->speed() * std::sqrt(2.0));
  if (pressed(GLFW_KEY_EQUAL) || pressed(GLFW_KEY_KP_ADD) || pressed(GLFW_KEY_MINUS) ||
      pressed(GLFW_KEY_KP_SUBTRACT)) {
    const double f = (pressed(GLFW_KEY_MINUS) || pressed(GLFW_KEY_KP_SUBTRACT)) ? 2.0 : 0.5;
    const double c = playhead(), w = (axis_.t1 - axis_.t0) * f;
    axis_.t0 = std::max(0.0, c - w / 2);
    axis_.t1 = axis_.t0 + w;
  }
  if (pressed(GLFW_KEY_D)) tool_ = Tool::kDraw;
  if (pressed(GLFW_KEY_K)) tool_ = Tool::kKeyframe;
  if (pressed(GLFW_KEY_ESCAPE)) {
    tool_ = Tool::kSelect;
    keys_.clear();
    drag_ = {};
    sel_a_ = sel_b_ = 0;
  }
  for (int c = 0; c < kNumChannels; ++c)
    if (pressed(GLFW_KEY_1 + c)) visible_[size_t(c)] = !visible_[size_t(c)];
  if (selected_) {
    const auto [tier, item] = *selected_;
    if (pressed(GLFW_KEY_F2)) {
      rename_buf_ = editor_->doc().tier(tier).items[size_t(item)].label;
      rename_open_ = true;
    }
    // Praat: Enter puts a boundary at the cursor; here it splits the selected interval there.
    if (pressed(GLFW_KEY_ENTER) || pressed(GLFW_KEY_KP_ENTER)) {
      defer([this, tier = tier, item = item] {
        const std::string l = editor_->doc().tier(tier).items[size_t(item)].label;
        editor_->split(tier, item, playhead(), l, "");
      });
    }
    if (pressed(GLFW_KEY_M))
      defer([this, tier = tier, item = item] {
        editor_->merge(tier, item);
        selected_.reset();
      });
    if (pressed(GLFW_KEY_DELETE) && tier == edit::TierId::kAnnotations)
      defer([this, tier = tier, item = item] {
        editor_->remove_interval(tier, item);
        selected_.reset();
      });
  }
}

}  // namespace upperface::viewer
