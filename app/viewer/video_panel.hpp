// The source-video panel beside the heads: the session's video decoded on a worker thread (a seek
// for a jump, plain reads ahead while playing, a small cache of frames), the frame of the playhead
// uploaded as a texture when it is ready. The UI thread never decodes.
#pragma once
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "upperface/formats/session.hpp"
#include "video_source.hpp"

namespace upperface::viewer {

class VideoPanel {
 public:
  VideoPanel();
  ~VideoPanel();  // stops the worker; call release_gl() first while the GL context lives
  VideoPanel(const VideoPanel&) = delete;
  VideoPanel& operator=(const VideoPanel&) = delete;

  // Opens the session's video; a bad one (missing, undecodable, no frames, an offset longer than
  // the recording) is not an exception but error(): the session opens without its video.
  void open(const std::optional<SessionVideo>& video, double recording_s);
  void close();
  bool has_video() const { return reader_info_.frames > 0; }
  const std::string& error() const { return error_; }
  const video::VideoInfo& info() const { return reader_info_; }
  const std::filesystem::path& path() const { return path_; }
  double offset_s() const { return offset_s_; }
  // Changes the offset; FileError when it is longer than the recording (the offset stays).
  void set_offset(double offset_s);

  // UI thread, once per frame: the frame for recording time t is wanted (and, while playing, the
  // ones after it); a newly decoded wanted frame is uploaded.
  void update(double t, bool playing);
  long wanted() const { return wanted_; }  // frame index for the playhead; -1 outside the video
  long shown() const { return shown_; }    // the frame in the texture; -1 none (or none wanted)
  unsigned texture() const { return tex_; }
  int texture_width() const { return tex_w_; }
  int texture_height() const { return tex_h_; }
  // The shown frame's pixel at source coordinates (x, y) as RGB; false without a frame.
  bool pixel(int x, int y, int rgb[3]) const;
  long decoded() const;  // frames the worker decoded so far
  long seeks() const;
  void release_gl();

 private:
  void worker();
  std::filesystem::path path_;
  std::string error_;
  video::VideoInfo reader_info_;
  double offset_s_ = 0, recording_s_ = 0;
  long wanted_ = -1, shown_ = -1;
  unsigned tex_ = 0;
  int tex_w_ = 0, tex_h_ = 0;
  double scale_ = 1;  // texture pixels per source pixel
  cv::Mat shown_rgba_;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::unique_ptr<video::VideoReader> reader_;  // the worker's
  std::map<long, cv::Mat> cache_;               // frame -> RGBA (scaled), at most kCacheFrames
  long request_ = -1;
  bool ahead_ = false, stop_ = false;
  unsigned long generation_ = 0;
  long decoded_ = 0;
  std::thread thread_;
};

}  // namespace upperface::viewer
