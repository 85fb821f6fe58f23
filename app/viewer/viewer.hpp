// The viewer's state and its one-frame UI: head view, toolbar, timeline panels, status bar.
#pragma once
#include <imgui.h>

#include <array>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "document_io.hpp"
#include "head_view.hpp"
#include "inference.hpp"
#include "playback.hpp"
#include "spectrogram_view.hpp"
#include "upperface/base/envelope.hpp"
#include "upperface/edit/edit.hpp"
#include "upperface/eval/metrics.hpp"
#include "video_export.hpp"
#include "video_panel.hpp"

namespace upperface::viewer {

// The shared time axis of every timeline panel: [t0, t1] seconds drawn on pixels [x0, x1].
struct TimeAxis {
  double t0 = 0, t1 = 10;
  float x0 = 0, x1 = 1;
  float x(double t) const { return x0 + float((t - t0) / (t1 - t0)) * (x1 - x0); }
  double t(float px) const { return t0 + double(px - x0) / double(x1 - x0) * (t1 - t0); }
  double seconds_per_pixel() const { return (t1 - t0) / double(x1 - x0); }
};

enum class Tool { kSelect, kDraw, kKeyframe };

// The colours of the three curve sets, in the timeline and above the heads.
inline const ImU32 kTruthColour = IM_COL32(90, 180, 255, 255);
inline const ImU32 kPredictionColour = IM_COL32(255, 140, 40, 255);
inline const ImU32 kComparisonColour = IM_COL32(120, 230, 120, 255);

// Which heads the head view draws side by side.
enum class HeadLayout { kPredictionAndTruth, kPredictionAndComparison, kAll };

// RMSE, PCC, AHR, NAHR (core/metrics.hpp, unfiltered) of one prediction against the ground truth over
// the selected span, per channel: prediction frames k with k / fps in the span, the ground truth
// sampled at the same times.
struct SpanMetrics {
  std::string prediction;  // its name
  double t0 = 0, t1 = 0;
  std::array<metrics::ChannelMetrics, kNumChannels> ch{};
};

// An ImDrawList callback: the next draws replace the target's pixels (no blending) until an
// ImDrawCallback_ResetRenderState. For opaque images (cached panels, the head).
void opaque_draw(const ImDrawList*, const ImDrawCmd*);

// Screen rectangles of the panels of the last frame (scripts aim the mouse with them;
// screenshots crop them).
struct PanelRects {
  ImVec4 head{}, video{}, toolbar{}, ruler{}, waveform{}, spectrogram{}, f0{}, status{}, metrics{};
  std::array<ImVec4, edit::kNumTiers> tiers{};
  std::array<ImVec4, kNumChannels> curves{};  // zero size when the channel is hidden
  ImVec4 timeline{};
};

// A boundary or stroke drag in progress, previewed until the mouse is released.
struct Drag {
  enum class Kind { kNone, kScrub, kBoundary, kStroke, kSelection, kNewInterval } kind = Kind::kNone;
  edit::TierId tier = edit::TierId::kWords;
  long item = -1;
  edit::Side side = edit::Side::kEnd;
  double t = 0, t_start = 0;
  Channel ch = Channel::AU01;
  std::vector<edit::CurvePoint> stroke;
};

struct ViewerOptions {
  bool manual_clock = false;       // scripted runs: time advances by Playback::step only
  double autosave_every_s = 20.0;  // write the autosave side file this often while modified
  bool profile = false;            // benchmark: time the head and timeline redraws (glFinish around them)
  bool head_3d = true;             // false: the 2D schematic (cheap on software GL)
  float head_scale = 1.0f;         // the 3D heads render at this fraction of the panel's pixels
  double head_lod = 0.3;           // share of the head's triangles drawn while playing (1: the full head)
  std::filesystem::path head;      // glTF head for the 3D view (default: the bundled assets/head.glb)
};

// Where a frame's time goes (ViewerOptions::profile): the GL work of redrawing the heads and the
// timeline texture, measured with glFinish on both sides.
struct FrameProfile {
  double head_s = 0, timeline_s = 0;
  long head_draws = 0, timeline_draws = 0;
  long head_lod_draws = 0;     // of head_draws, those of the level-of-detail head
  long timeline_vertices = 0;  // summed over the timeline's redraws
};

class Viewer {
 public:
  explicit Viewer(ViewerOptions options);
  ~Viewer();

  // Opens a session (replacing the current one). Throws FileError; the current session stays.
  void open(const std::filesystem::path& session_path);
  void close();
  bool has_session() const { return editor_ != nullptr; }
  // Saves into the session (atomic per file). Throws FileError.
  void save();

  // Builds the UI of one frame; call between ImGui::NewFrame() and ImGui::Render().
  void frame();
  // The window asked to close: returns true when it may (nothing unsaved, or the user agreed).
  bool request_close();
  bool wants_quit() const { return quit_; }
  std::string title() const;
  void on_drop(const std::vector<std::string>& paths);

  // Accessors for scripts and tests (the same state the GUI shows).
  Playback& playback() { return *playback_; }
  edit::Editor* editor() { return editor_.get(); }
  const SessionData* data() const { return data_.get(); }
  TimeAxis& axis() { return axis_; }
  const PanelRects& rects() const { return rects_; }
  FrameProfile& profile() { return profile_; }
  // True when the 3D heads on screen are the level-of-detail head (drawn while playing).
  bool head_lod_shown() const { return head_lod_shown_; }
  // The 3D head's vertices, full and level-of-detail (0 without a 3D head).
  long head_vertices(bool lod) const {
    return head_view_ ? (lod ? head_view_->lod_head() : head_view_->head()).vertex_count() : 0;
  }
  std::array<bool, kNumChannels>& channel_visible() { return visible_; }
  Tool& tool() { return tool_; }
  edit::CurveSet& edit_target() { return edit_target_; }
  bool& side_by_side() { return side_by_side_; }
  const std::string& status_message() const { return status_; }
  // The spectrogram panel (band off hides it) with the intensity curve over it.
  SpectrogramView& spectrogram() { return *spec_; }
  // The session's source video beside the heads.
  VideoPanel& video() { return *video_; }
  // Sets the video offset (saved with the session on Ctrl+S). Throws FileError when it is longer
  // than the recording.
  void set_video_offset(double offset_s);
  // Unsaved edits: the document's, or the session's own settings (the video offset).
  bool modified() const { return editor_ && (editor_->modified() || session_dirty_); }
  void set_spectrogram(SpectrogramBand band, float dynamic_range_db, float max_hz) {
    spec_band_ = int(band);
    spec_range_db_ = dynamic_range_db;
    spec_max_hz_ = max_hz;
  }
  void set_status(std::string s) { status_ = std::move(s); }
  // Per-channel heat strips of the model's bin probabilities ([channels][frames][bins]).
  void set_probabilities(std::optional<BinProbabilities> p);
  void fit_view();
  // Starts a prediction with a checkpoint on a worker thread (the UI keeps running); the result
  // becomes the session's newest prediction and the shown prediction (one undoable step).
  // drop_speech / drop_text: the F0 / the word embeddings zeroed (PredictOptions, as --ablate).
  // decoding: the checkpoint's own (what `say` shows), greedy, or sampled at temperature / seed.
  enum class Decoding { kModelDefault, kGreedy, kSampled };
  void start_prediction(const std::filesystem::path& model, Decoding decoding, float temperature,
                        unsigned long seed, bool drop_speech = false, bool drop_text = false);
  bool predicting() const { return job_ != nullptr; }
  // A second prediction drawn with the shown one (read-only, never saved): the shown prediction
  // kept before predicting again, or any prediction of the session by name. Throws FileError.
  void keep_for_comparison();
  void compare_with(const std::string& prediction_name);
  void clear_comparison() {
    compare_.reset();
    curve_env_[2] = {};
  }
  const std::optional<LoadedPrediction>& comparison() const { return compare_; }
  HeadLayout& head_layout() { return head_layout_; }
  // The time selection [a, b] (a >= b: none) and the metrics of every prediction over it.
  std::pair<double, double> selection() const { return {sel_a_, sel_b_}; }
  const std::vector<SpanMetrics>& span_metrics();
  // Writes a video of the saved session through `upperface render` in a child process (progress in
  // the status bar, Cancel stops it). Throws Error when it cannot start (e.g. unsaved edits).
  void start_video_export(const VideoExportRequest& request);
  bool exporting() const { return export_job_ != nullptr; }
  const std::string& last_export_result() const { return export_result_; }
  // Applies a newer autosave found at open as undoable edits (the document shows modified).
  // Returns false when there is none.
  bool recover_autosave();
  bool has_autosave() const { return recovered_.has_value(); }
  // The value range [lo, hi] a curve lane shows (raw units).
  std::pair<float, float> lane_range(Channel ch) const;
  std::optional<std::pair<edit::TierId, long>> selected() const { return selected_; }
  double playhead() const;
  void set_playhead(double t);

 private:
  // [SECTION] panels (viewer.cpp: frame layout; timeline.cpp: the timeline)
  void draw_menu();
  void draw_toolbar();
  void draw_head(const ImVec4& rect);
  void draw_video(const ImVec4& rect);
  struct HeadPanel {
    const Curves* curves;
    std::string label;
    ImU32 colour;
  };
  void draw_head_schematic(ImDrawList* dl, ImVec2 a, ImVec2 b, const Curves& c, const char* label);
  void draw_head_3d(ImDrawList* dl, const ImVec4& r, const std::vector<HeadPanel>& panels);
  void draw_timeline();
  void draw_ruler(ImDrawList* dl, ImVec2 a, ImVec2 b);
  void draw_waveform(ImDrawList* dl, ImVec2 a, ImVec2 b);
  void draw_f0(ImDrawList* dl, ImVec2 a, ImVec2 b);
  void draw_spectrogram(ImDrawList* dl, ImVec2 a, ImVec2 b);
  void draw_tier(ImDrawList* dl, ImVec2 a, ImVec2 b, edit::TierId tier);
  void draw_curve_lane(ImDrawList* dl, ImVec2 a, ImVec2 b, Channel ch);
  void draw_status();
  void draw_metrics();
  void poll_prediction();
  void poll_export();
  void draw_dialogs();
  void handle_shortcuts();
  void handle_timeline_mouse();
  struct TimelineMouse;  // timeline.cpp: the mouse over the timeline this frame, and what is under it
  TimelineMouse timeline_mouse() const;
  void zoom_timeline(const TimelineMouse& ms);
  void hit_test_tiers(TimelineMouse& ms) const;
  void start_timeline_drag(const TimelineMouse& ms);
  void continue_timeline_drag(const TimelineMouse& ms);
  void finish_timeline_drag();
  void show_timeline_tooltip(const TimelineMouse& ms);
  void upload_heat_textures();
  void render_to_cache(const std::function<void(ImDrawList*)>& draw);
  void release_cache();

  // Edits are queued while the UI is built and applied once at the end of the frame.
  void defer(std::function<void()> action);
  void run_deferred();
  void autosave_if_due();
  std::optional<long> current_ipu() const;
  void toggle_play();
  void step_frames(int n);

  ViewerOptions options_;
  FrameProfile profile_;
  std::unique_ptr<Playback> playback_;
  std::unique_ptr<SessionData> data_;
  std::unique_ptr<edit::Editor> editor_;
  // Min/max summaries for drawing a pixel column at a time: the waveform (a view of the audio), F0
  // (voiced frames, NaN where unvoiced), interpolated F0 and intensity (views of data_), built at open.
  MinMaxEnvelope wave_env_, f0_env_, f0i_env_, int_env_;
  std::vector<float> f0_voiced_;
  // Each curve set's channels, copied and summarised when the document or the compared set changes.
  struct CurveEnvelopes {
    unsigned long revision = 0;
    const float* data = nullptr;
    long frames = -1;
    std::vector<float> values;  // channel-major copy: channel c at [c * frames, (c + 1) * frames)
    std::array<MinMaxEnvelope, kNumChannels> env;
  };
  mutable std::array<CurveEnvelopes, 3> curve_env_;  // ground truth, prediction, compared
  // Zoomed-out curve lanes painted on the CPU into one texture per lane (software GL pays per
  // vertex; a lane's envelope is thousands of them): GL textures and the pixels being painted.
  std::array<unsigned, kNumChannels> lane_tex_{};
  std::array<std::pair<int, int>, kNumChannels> lane_tex_size_{};
  std::vector<unsigned char> lane_px_;
  bool paint_lane(ImDrawList* dl, ImVec2 a, ImVec2 b, int c, float vlo, float vhi);
  const CurveEnvelopes& curve_envelopes(const Curves& c, int slot) const;
  std::unique_ptr<SpectrogramView> spec_;
  std::unique_ptr<VideoPanel> video_;
  bool session_dirty_ = false;  // the video offset changed since the last save
  double offset_buf_ = 0;
  int spec_band_ = 1;  // the View menu's choice: 0 off, 1 wide-band, 2 narrow-band
  float spec_range_db_ = 50.0f, spec_max_hz_ = 5000.0f;
  std::optional<BinProbabilities> probs_;
  std::array<unsigned, kNumChannels> heat_tex_{};  // GL textures, bins x frames
  bool heat_dirty_ = false;
  unsigned cache_fbo_ = 0, cache_tex_ = 0;  // the timeline panels, drawn when they change
  int cache_w_ = 0, cache_h_ = 0;
  std::string cache_key_;
  bool cache_enabled_ = true;
  TimeAxis axis_;
  PanelRects rects_;
  Drag drag_;
  std::array<bool, kNumChannels> visible_;
  Tool tool_ = Tool::kSelect;
  edit::CurveSet edit_target_ = edit::CurveSet::kGroundTruth;
  std::vector<edit::CurvePoint> keys_;  // keyframes being placed (Tool::kKeyframe)
  int key_channel_ = -1;
  bool smooth_keys_ = true;
  bool side_by_side_ = true;
  bool loop_ipu_ = false;
  bool follow_playhead_ = true;
  double sel_a_ = 0, sel_b_ = 0;  // time selection (sel_b_ <= sel_a_: none)
  std::optional<std::pair<edit::TierId, long>> selected_;
  std::string status_;
  std::vector<std::function<void()>> deferred_;
  bool quit_ = false;
  bool confirm_close_ = false;
  bool rename_open_ = false;
  std::string rename_buf_;
  std::string path_buf_;
  std::vector<std::filesystem::path> recent_;
  std::string export_buf_;
  bool export_open_ = false;
  std::optional<edit::Document> recovered_;
  unsigned long autosaved_revision_ = 0;
  double last_autosave_ = 0;
  float hover_t_ = -1;                   // time under the mouse in the timeline (< 0: none)
  Orbit orbit_;                          // camera of the head view
  bool head_lod_shown_ = false;          // what head_tex_ shows
  std::unique_ptr<HeadView> head_view_;  // the 3D head; null: the 2D schematic stands in
  std::string head_error_;
  std::string head_key_;  // what the head texture shows (redrawn when it changes)
  unsigned head_tex_ = 0;
  bool use_3d_head_ = true;
  std::unique_ptr<InferenceJob> job_;
  std::optional<LoadedPrediction> compare_;
  HeadLayout head_layout_ = HeadLayout::kPredictionAndTruth;
  std::vector<SpanMetrics> metrics_;
  std::string metrics_key_;
  bool show_metrics_ = true;
  std::unique_ptr<VideoExportJob> export_job_;
  std::string export_result_;
  bool video_open_ = false;
  std::string video_buf_;
  int video_layout_ = 0;  // 0 predicted | ground truth, 1 one head, 2 source video | predicted | ground truth
  int video_size_ = 1;    // index into the sizes of the dialog
  bool drop_speech_ = false, drop_text_ = false;
  bool predict_open_ = false;
  std::string model_buf_;
  int decode_mode_ = 0;  // Decoding: 0 the checkpoint's own, 1 greedy, 2 sampled
  float temperature_ = 1.0f;
  int seed_ = 1;
};

}  // namespace upperface::viewer
