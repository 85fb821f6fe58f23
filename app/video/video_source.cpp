// VideoReader over cv::VideoCapture, and the offset check.
#include "video_source.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::video {

namespace fs = std::filesystem;

namespace {

// Whether FFmpeg's ffprobe reads `path` as media with no video stream (an audio-only file):
// OpenCV cannot tell that from an unreadable file.
bool media_without_video(const fs::path& path) {
  std::string q = "'";
  for (char c : path.string()) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  q += "'";
  const std::string cmd = "ffprobe -v quiet -show_entries stream=codec_type -of csv=p=0 " + q + " 2>/dev/null";
  FILE* f = popen(cmd.c_str(), "r");
  if (!f) return false;
  std::string out;
  char buf[256];
  while (size_t n = fread(buf, 1, sizeof buf, f)) out.append(buf, n);
  const int rc = pclose(f);
  return rc == 0 && !out.empty() && out.find("video") == std::string::npos;
}

std::string seconds(double s) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3f s", s);
  return b;
}
}  // namespace

VideoReader::VideoReader(const fs::path& path) : path_(path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw FileError(path, "no such file (the session's video)");
  if (!fs::is_regular_file(path, ec)) throw FileError(path, "is not a file");
  // FFmpeg's own messages ("moov atom not found") would go to stderr: the error below says it.
  setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", 0);
  if (!cap_.open(path.string(), cv::CAP_FFMPEG) || !cap_.isOpened()) {
    if (media_without_video(path))
      throw FileError(path, "has no video frames (an audio-only file, or an empty video stream)");
    throw FileError(path,
                    "cannot be decoded as a video (OpenCV's FFmpeg backend does not read it: not a video "
                    "file, a codec FFmpeg lacks, or a damaged file)");
  }
  info_.width = int(cap_.get(cv::CAP_PROP_FRAME_WIDTH));
  info_.height = int(cap_.get(cv::CAP_PROP_FRAME_HEIGHT));
  info_.fps = cap_.get(cv::CAP_PROP_FPS);
  info_.frames = long(std::llround(cap_.get(cv::CAP_PROP_FRAME_COUNT)));
  cv::Mat first;
  if (info_.width <= 0 || info_.height <= 0 || !cap_.read(first) || first.empty())
    throw FileError(path, "has no video frames (an audio-only file, or an empty video stream)");
  if (!(info_.fps > 0 && info_.fps < 1000))
    throw FileError(path, "states no usable frame rate (" + std::to_string(info_.fps) + " fps)");
  info_.frames = std::max(1L, info_.frames);
  next_ = 1;
}

long VideoReader::frame_at(double v) const {
  if (v < 0) return -1;
  return long(std::floor(v * info_.fps + 1e-6));
}

bool VideoReader::read(long k, cv::Mat& bgr) {
  if (k < 0 || k >= info_.frames) return false;
  if (k != next_) {
    // OpenCV's FFmpeg backend seeks to the key frame before k and decodes forward to k.
    cap_.set(cv::CAP_PROP_POS_FRAMES, double(k));
    ++seeks_;
  }
  if (!cap_.read(bgr) || bgr.empty()) {
    next_ = -1;  // unknown position: the next read seeks
    return false;
  }
  next_ = k + 1;
  return true;
}

void check_video_offset(double offset_s, double recording_s, const VideoInfo& video, const fs::path& where) {
  if (!std::isfinite(offset_s)) throw FileError(where, "the video offset is not a number");
  if (std::abs(offset_s) >= recording_s)
    throw FileError(where, "the video offset " + seconds(offset_s) + " is longer than the recording (" +
                               seconds(recording_s) + "): no video frame would be shown with the audio");
  if (offset_s + video.duration_s() <= 0)
    throw FileError(where, "with the offset " + seconds(offset_s) + " the video (" +
                               seconds(video.duration_s()) + ") ends before the recording starts");
}

}  // namespace upperface::video
