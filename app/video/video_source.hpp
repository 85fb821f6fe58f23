// Source videos of real recordings, decoded with OpenCV's VideoCapture (FFmpeg backend): opening
// with one clear error per kind of bad file, frame-accurate reads by index, and the session's
// offset check. Used by `session new --video`, `render --layout video-pred-gt` and the viewer.
//
//   upperface::video::VideoReader v("talk.mp4");         // FileError: missing, undecodable, no frames
//   cv::Mat bgr;
//   v.read(v.frame_at(12.5 - offset_s), bgr);           // the frame shown at recording time 12.5 s
#pragma once
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

namespace upperface::video {

struct VideoInfo {
  int width = 0, height = 0;
  double fps = 0;
  long frames = 0;  // as the container states it (FFmpeg's frame count), at least 1
  double duration_s() const { return fps > 0 ? double(frames) / fps : 0.0; }
};

class VideoReader {
 public:
  // Opens the file and decodes its first frame. Throws FileError(path, ...): "no such file",
  // "cannot be decoded as a video (...)", "has no video frames".
  explicit VideoReader(const std::filesystem::path& path);
  const VideoInfo& info() const { return info_; }
  const std::filesystem::path& path() const { return path_; }
  // Frame k (0-based) into `bgr` (8-bit BGR): the next frame is read on; any other is a seek.
  // False when k is outside [0, frames) or the decoder has no more frames.
  bool read(long k, cv::Mat& bgr);
  // The frame on screen at video time v: frame k covers [k / fps, (k + 1) / fps). -1 before 0.
  long frame_at(double v) const;
  long seeks() const { return seeks_; }  // how many reads needed a seek (for tests and the bench)

 private:
  std::filesystem::path path_;
  cv::VideoCapture cap_;
  VideoInfo info_;
  long next_ = 0;  // the frame a plain read() returns
  long seeks_ = 0;
};

// The session's offset must leave the video and the recording overlapping: FileError(where, ...)
// naming both durations when |offset| is not shorter than the recording, or the video starts after
// the recording ends / ends before it starts.
void check_video_offset(double offset_s, double recording_s, const VideoInfo& video,
                        const std::filesystem::path& where);

}  // namespace upperface::video
