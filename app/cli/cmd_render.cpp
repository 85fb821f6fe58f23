// `upperface render`: exports a session as an H.264 video with its audio as AAC, rendered offscreen
// through OSMesa. Frame k shows time start + k / fps; the video has round(duration * fps) frames.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "command.hpp"
#include "compose.hpp"
#include "export_video.hpp"
#include "progress_line.hpp"
#include "session_curves.hpp"
#include "upperface/render/video.hpp"
#include "video_source.hpp"

namespace upperface::cli {
namespace {

std::string pred_label(const SessionCurves& sc) {
  return "predicted: " + sc.prediction_name +
         (sc.prediction && sc.prediction->synthetic ? " (synthetic)" : "");
}

double seconds_value(const char* name, const std::string& v) {
  try {
    size_t used = 0;
    const double x = std::stod(v, &used);
    if (used == v.size() && std::isfinite(x)) return x;
  } catch (const std::exception&) {
  }
  throw UsageError(std::string(name) + " takes a number of seconds, got '" + v + "'");
}

// Pastes the source video's frame for each exported frame into panel 0 (video-pred-gt), letterboxed;
// dark grey where the video has no frame (before it starts, after it ends, with the offset).
class VideoOverlay {
 public:
  VideoOverlay(const SessionVideo& v, double start_s, double fps, int panel_w, int height)
      : reader_(v.path), offset_s_(v.offset_s), start_s_(start_s), fps_(fps), w_(panel_w), h_(height) {}
  const video::VideoInfo& info() const { return reader_.info(); }
  void operator()(long k, cv::Mat& rgba) {
    cv::Mat panel = rgba(cv::Rect(0, 0, w_, h_));
    panel.setTo(cv::Scalar(24, 24, 28, 255));
    const long f = reader_.frame_at(start_s_ + double(k) / fps_ - offset_s_);
    if (f < 0 || f >= reader_.info().frames) return;
    if (f != have_ && !reader_.read(f, bgr_)) return;
    have_ = f;
    const double s = std::min(double(w_) / bgr_.cols, double(h_) / bgr_.rows);
    const int w = std::max(1, int(bgr_.cols * s)), h = std::max(1, int(bgr_.rows * s));
    cv::resize(bgr_, scaled_, cv::Size(w, h), 0, 0, cv::INTER_AREA);
    cv::cvtColor(scaled_, rgba_, cv::COLOR_BGR2RGBA);
    rgba_.copyTo(panel(cv::Rect((w_ - w) / 2, (h_ - h) / 2, w, h)));
  }

 private:
  video::VideoReader reader_;
  double offset_s_, start_s_, fps_;
  int w_, h_;
  long have_ = -1;
  cv::Mat bgr_, scaled_, rgba_;
};

int run_render(Args& args) {
  const std::string out = args.required({"-o", "--output"});
  ComposeOptions opt;
  opt.width = int(args.integer({"--width"}, 640));
  opt.height = int(args.integer({"--height"}, 480));
  opt.msaa = int(args.integer({"--msaa"}, -1));
  if (opt.msaa < -1 || opt.msaa > 16) throw UsageError("--msaa must be 0..16");
  const double fps = args.number({"--fps"}, 25.0);
  opt.layout = parse_layout(args.value_or({"--layout"}, "single"));
  opt.mouth = parse_mouth(args.value_or({"--mouth"}, "blur"));
  opt.frame.idle_blinks = args.flag({"--blinks"});
  const std::string head_path = args.value_or({"--head"}, "");
  const std::string mapping_path = args.value_or({"--mapping"}, "");
  const std::string frames_dir = args.value_or({"--frames"}, "");
  const std::string show = args.value_or({"--show"}, "");
  const std::string pred_name = args.value_or({"--prediction"}, "");
  const double start_s = args.number({"--start"}, 0.0);
  const auto end_opt = args.value({"--end"});
  const double end_s = end_opt ? seconds_value("--end", *end_opt) : 0.0;
  const std::string audio_path = args.value_or({"--audio"}, "");
  const auto offset_opt = args.value({"--audio-offset"});
  const bool no_labels = args.flag({"--no-labels"});
  render::VideoOptions vo;
  const std::string preset = args.value_or({"--preset"}, "");
  vo.crf = int(args.integer({"--crf"}, 20));
  const auto pos = args.positionals(1, 1);
  if (opt.width < 16 || opt.height < 16 || opt.width > 4096 || opt.height > 4096 || opt.width % 2 ||
      opt.height % 2)
    throw UsageError("--width and --height must be even numbers in 16..4096");
  if (opt.layout == Layout::pred_vs_gt && opt.width % 4)
    throw UsageError("pred-vs-gt needs --width divisible by 4");
  if (opt.layout == Layout::video_pred_gt && opt.width % 6)
    throw UsageError("video-pred-gt needs --width divisible by 6 (three even panels)");
  if (!(fps >= 1 && fps <= 120)) throw UsageError("--fps must be 1..120");
  if (vo.crf < 0 || vo.crf > 51) throw UsageError("--crf must be 0..51");
  if (!show.empty() && show != "pred" && show != "gt") throw UsageError("--show must be pred or gt");
  if (!(start_s >= 0)) throw UsageError("--start must be >= 0 seconds");
  if (end_opt && !(end_s > start_s)) throw UsageError("--end must be after --start");
  const double audio_offset =
      offset_opt ? seconds_value("--audio-offset", *offset_opt) : (audio_path.empty() ? start_s : 0.0);
  if (!(audio_offset >= 0)) throw UsageError("--audio-offset must be >= 0 seconds");
  if (offset_opt && audio_path.empty())
    throw UsageError("--audio-offset needs --audio (the session's audio is cut at --start)");

  const SessionCurves sc = load_session_curves(pos[0], pred_name);
  std::vector<const Curves*> panels;
  std::optional<VideoOverlay> overlay;
  if (opt.layout != Layout::single) {
    if (!sc.prediction) throw FileError(pos[0], "has no prediction to show next to the ground truth");
    if (!sc.ground_truth) throw FileError(pos[0], "has no ground truth to show next to the prediction");
    panels = {&*sc.prediction, &*sc.ground_truth};
    opt.labels = {pred_label(sc), sc.gt_synthetic ? "ground truth (synthetic)" : "ground truth"};
    if (opt.layout == Layout::video_pred_gt) {
      if (!sc.video)
        throw FileError(pos[0], "names no video for the video-pred-gt layout (session new --video)");
      overlay.emplace(*sc.video, start_s, fps, opt.width / 3, opt.height);  // missing, undecodable: one error
      opt.labels.insert(opt.labels.begin(), "source video");
    }
  } else {
    const bool use_gt = show == "gt" || (show.empty() && !sc.prediction);
    if (use_gt && !sc.ground_truth) throw FileError(pos[0], "has no ground truth curves");
    if (!use_gt && !sc.prediction) throw FileError(pos[0], "has no prediction curves");
    panels = {use_gt ? &*sc.ground_truth : &*sc.prediction};
    opt.labels = {use_gt ? (sc.gt_synthetic ? "ground truth (synthetic)" : "ground truth") : pred_label(sc)};
  }
  if (no_labels) opt.labels.clear();

  // The sound track: the session's audio from --start, or --audio FILE from --audio-offset.
  const std::filesystem::path audio = audio_path.empty() ? sc.audio : std::filesystem::path(audio_path);
  if (audio.empty()) throw UsageError("a curves CSV has no audio: pass --audio FILE");
  const double audio_s = render::probe_duration_s(audio);
  if (overlay) video::check_video_offset(sc.video->offset_s, audio_s, overlay->info(), pos[0]);
  const double avail_s = audio_s - audio_offset;
  if (!(avail_s > 0))
    throw FileError(audio, "lasts " + std::to_string(audio_s) + " s: nothing to play from " +
                               std::to_string(audio_offset) + " s");
  const double duration_s = end_opt ? end_s - start_s : avail_s;
  if (duration_s > avail_s + 0.5 / fps)
    throw FileError(audio, "holds only " + std::to_string(avail_s) + " s of audio after " +
                               std::to_string(audio_offset) + " s; the cut needs " +
                               std::to_string(duration_s) + " s");

  ExportJob job;
  job.panels = panels;
  job.start_s = start_s;
  job.frames = frames_for(duration_s, fps);
  job.frames_dir = frames_dir;
  if (overlay) job.overlay = [&overlay](long k, cv::Mat& rgba) { (*overlay)(k, rgba); };
  const render::Head head = load_head_or_default(head_path);
  Compositor comp(head, load_mapping_or_default(mapping_path), opt);
  vo.width = opt.width;
  vo.height = opt.height;
  vo.fps = fps;
  vo.audio = audio;
  vo.audio_offset_s = audio_offset;
  vo.audio_duration_s = duration_s;
  vo.preset = preset.empty() ? default_preset(opt.width, opt.height) : preset;
  install_stop_handler();
  ProgressLine progress("render");
  try {
    export_video(comp, job, vo, out, progress.sink());
  } catch (const Interrupted&) {
    throw Error("stopped: no video written (run the command again to redo it)");
  }
  std::printf("%s: %ld frames at %g fps from t = %g s (%.3f s; audio %.3f s from %g s of %s), %dx%d\n",
              out.c_str(), job.frames, fps, start_s, double(job.frames) / fps, duration_s, audio_offset,
              audio.filename().c_str(), opt.width, opt.height);
  return 0;
}

const Registration reg{
    {"render", "export a session as an H.264 video with its audio (offscreen, OSMesa)",
     "usage: upperface render SESSION.json -o OUT.mp4 [--head FILE.glb] [--mapping FILE.json]\n"
     "         [--width 640] [--height 480] [--fps 25] [--layout single|pred-vs-gt|video-pred-gt]\n"
     "         [--mouth blur|still] [--frames DIR] [--show pred|gt] [--prediction NAME]\n"
     "         [--msaa N] [--start S] [--end S] [--audio FILE] [--audio-offset S]\n"
     "         [--blinks] [--no-labels] [--preset P] [--crf 20]\n"
     "  Frame k shows the curves at t = k / fps; the video has round(audio seconds * fps) frames\n"
     "  and carries the session's audio as AAC, so it lasts as long as the audio to within a frame.\n"
     "  --start S --end S    cut: frame 0 shows the curves at S, the video lasts end - start (default:\n"
     "                       to the end of the audio); the session's audio is cut at the same times\n"
     "  --audio FILE         play another recording instead (e.g. a mismatched stimulus), from\n"
     "  --audio-offset S     S seconds into it (default 0); it must hold the whole cut\n"
     "  --layout single      one head: the prediction (or --show gt: the ground truth)\n"
     "  --layout pred-vs-gt  prediction (left) and ground truth (right), labelled\n"
     "  --layout video-pred-gt  the session's source video (with its offset), the prediction and the\n"
     "                       ground truth side by side (--width divisible by 6)\n"
     "  --mouth blur         blur the mouth (the heads have no lip motion); still: leave it closed\n"
     "  --frames DIR         also write every frame as DIR/frame_NNNNNN.png\n"
     "  --blinks             add idle blinks, labelled on the frame as not predicted\n"
     "  --prediction NAME    which prediction of the session (default: the last one)\n"
     "  --msaa N             anti-aliasing samples (default 4 up to 640x480, 0 above: speed)\n"
     "  --no-labels          no text on the frames (perception-study stimuli)\n"
     "  --preset P --crf Q   x264 settings (default superfast up to 640x480, ultrafast above; CRF 20)\n",
     &run_render}};

}  // namespace
}  // namespace upperface::cli
