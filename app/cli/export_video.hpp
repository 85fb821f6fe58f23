// One video export (render, blur/label, H.264 + AAC), shared by `render`, `stimuli` and the bench:
// the GL thread draws frame k while an encoding thread post-processes and pipes frame k - 1.
#pragma once
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "compose.hpp"
#include "upperface/base/progress.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/render/video.hpp"

namespace upperface::cli {

// Frame k shows the curves at start_s + k / fps (video.fps); the audio is video.audio from
// video.audio_offset_s for video.audio_duration_s, muxed as AAC.
struct ExportJob {
  std::vector<const Curves*> panels;  // one per Compositor panel
  double start_s = 0;                 // curve time shown by frame 0
  long frames = 0;
  std::filesystem::path frames_dir;  // non-empty: also write every frame as PNG
  bool pipelined = true;             // false: draw, read back, post and encode in turn (the bench's baseline)
  // Called for frame k on the encoding thread before the labels are drawn, in frame order (the
  // video_pred_gt layout pastes the source video's frame into panel 0). Needs `pipelined`.
  std::function<void(long k, cv::Mat& rgba)> overlay;
};

// Frames for a cut of `duration_s` seconds at `fps`: round(duration * fps), at least one.
long frames_for(double duration_s, double fps);

// Renders and encodes `job` into `out` (temporary file, renamed at the end). Throws Error /
// FileError on failure and Interrupted when progress.stop is set; nothing is left behind then.
void export_video(Compositor& comp, const ExportJob& job, const render::VideoOptions& video,
                  const std::filesystem::path& out, const Progress& progress = {});

// The x264 preset used when none is given: superfast up to 640x480, ultrafast above, where
// superfast cannot keep 2x real time on two cores (docs/benchmarks.md gives the size/quality cost).
std::string default_preset(int width, int height);

}  // namespace upperface::cli
