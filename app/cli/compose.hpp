// Composes exported frames: one or two heads (predicted | ground truth) rendered offscreen through
// OSMesa, read back, the mouth blurred or left still, labels drawn. Shared by render, pose and bench.
#pragma once
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/osmesa_context.hpp"
#include "upperface/render/renderer.hpp"

namespace upperface::cli {

// video_pred_gt: three panels, the source video (pasted by the export's per-frame overlay), the
// prediction and the ground truth.
enum class Layout { single, pred_vs_gt, video_pred_gt };
// Panels across the frame (video included) and the first one with a head.
int layout_panels(Layout l);
int first_head_panel(Layout l);
enum class MouthMode { blur, still };

Layout parse_layout(const std::string& s);  // "single" | "pred-vs-gt" | "video-pred-gt", else UsageError
MouthMode parse_mouth(const std::string& s);  // "blur" | "still", else UsageError

// The default head (assets/head.glb) and mapping, or the files given.
render::Head load_head_or_default(const std::string& path);
render::AuMapping load_mapping_or_default(const std::string& path);

struct ComposeOptions {
  int width = 640, height = 480;
  int msaa = -1;  // samples per pixel; -1: 4 up to 640x480, none above (llvmpipe's MSAA costs ~3x at 720p)
  Layout layout = Layout::single;
  MouthMode mouth = MouthMode::blur;
  render::FrameOptions frame;
  std::vector<std::string> labels;  // one per panel; empty = none
};

int default_msaa(int width, int height);

// What the CPU post-processing of one frame needs from its GL side: each panel's mouth on screen.
struct FrameMarks {
  std::vector<std::optional<render::ScreenEllipse>> mouths;  // [panel]
  bool fill_background = false;  // the renderer left the background to render::fill_background
};

// The CPU half of a frame: mouth blur and labels on read-back RGBA rows whose alpha is the
// renderer's mouth mask. Needs no GL context, so the export pipeline runs it on its encoding
// thread; one instance per thread (scratch buffers).
class FramePost {
 public:
  explicit FramePost(ComposeOptions opt);
  void apply(cv::Mat& rgba, const FrameMarks& marks);  // rgba: [height][width] CV_8UC4

 private:
  struct Label {
    cv::Rect rect;               // in the frame
    cv::Mat outline, fill;       // CV_8U coverage of the black outline and the light text
  };
  void blur_mouth(cv::Mat& rgba, int x0, const render::ScreenEllipse& e);
  void make_labels();
  static void stamp(cv::Mat& rgba, const Label& l);
  ComposeOptions opt_;
  int panel_w_;
  cv::Mat premult_, half_, blurred_, ellipse_, mask_;
  std::vector<Label> labels_;  // made by the constructor
};

class Compositor {
 public:
  Compositor(const render::Head& head, const render::AuMapping& mapping, ComposeOptions opt);
  // Heads drawn per frame (the video panel of video_pred_gt is not one).
  int panels() const { return layout_panels(opt_.layout) - first_head_panel(opt_.layout); }
  // values[p] = one row of channel values [kNumChannels] for panel p, at time t. Returns the frame
  // as RGBA rows (top first; alpha: the mouth mask, see Renderer::set_mouth_mask), valid until the
  // next call.
  const cv::Mat& compose(const std::vector<const float*>& values, double t);
  // Only draws (no read-back): the render-only baseline of the benchmark.
  void draw_only(const std::vector<const float*>& values, double t);
  // Pipelined export, two frames in flight: draw_frame draws into target buffer `buffer` (0 or 1)
  // and submits it; read_frame reads that buffer's frame into `rgba` ([height][width] CV_8UC4, top
  // row first), waiting for it alone, to be finished by FramePost::apply with draw_frame's marks.
  FrameMarks draw_frame(const std::vector<const float*>& values, double t, int buffer);
  void read_frame(int buffer, cv::Mat& rgba);
  render::OffscreenTarget& target() { return target_; }
  const ComposeOptions& options() const { return opt_; }
  const render::FrameState& last_state(int panel) const { return states_[size_t(panel)]; }

 private:
  void draw(const std::vector<const float*>& values, double t, int buffer = 0);
  FrameMarks marks() const;
  const render::Head& head_;
  ComposeOptions opt_;
  render::OsmesaContext gl_;
  render::Renderer renderer_;
  render::OffscreenTarget target_;
  render::FrameBuilder builder_;
  render::Camera camera_;
  std::vector<render::FrameState> states_;
  FramePost post_;
  cv::Mat frame_;
  int panel_w_;
};

}  // namespace upperface::cli
