// Video export from the GUI: `upperface render` as a child process, its progress read from its stderr.
//
// Why a child process: `upperface render` renders through OSMesa, and OSMesa and libGL must not be
// linked into one binary (both define the GL entry points); the viewer links libGL. Running the
// real command means the video is made by exactly the code of `upperface render` (compositor,
// mouth blur, labels, ffmpeg mux), the viewer's GL context is never shared with a long job, a
// crash of the export cannot take unsaved edits down with it, and Cancel is a SIGTERM that the
// command handles at its next frame.
#pragma once
#include <sys/types.h>

#include <atomic>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace upperface::viewer {

struct VideoExportRequest {
  std::filesystem::path cli;          // the `upperface` program
  std::filesystem::path session;      // saved session file (the child reads it from disk)
  std::filesystem::path output;       // .mp4
  std::string layout = "pred-vs-gt";  // or "single", "video-pred-gt"
  std::string prediction;             // session prediction name ("" = the newest)
  std::string show;                   // single layout: "pred" | "gt" | "" (render's default)
  int width = 1280, height = 720;
  double fps = 25;
};

// The `upperface` program next to this executable (the build tree and an install keep them side by
// side), else "upperface" to be found on PATH.
std::filesystem::path default_cli_path();

// The argument vector of the child: `upperface render SESSION -o OUT --layout ... --width ...`.
std::vector<std::string> render_command(const VideoExportRequest& r);

// Parses one progress line of `upperface render` ("render 12/250  30.1/s  ETA 00:07  out.mp4"):
// returns true and sets done/total when it is one.
bool parse_render_progress(const std::string& line, long& done, long& total);

class VideoExportJob {
 public:
  explicit VideoExportJob(VideoExportRequest r);  // starts the child; throws Error when it cannot
  ~VideoExportJob();                              // stops the child (SIGTERM) and waits
  VideoExportJob(const VideoExportJob&) = delete;
  VideoExportJob& operator=(const VideoExportJob&) = delete;

  void cancel();
  bool finished() const { return finished_.load(); }
  double fraction() const;
  long frames_done() const { return done_.load(); }
  long frames_total() const { return total_.load(); }
  double elapsed_s() const;
  // After finished(): true when the video was written; else error() says why (the child's message).
  bool ok() const;
  std::string error() const;
  const VideoExportRequest& request() const { return req_; }

 private:
  void read_output();
  VideoExportRequest req_;
  pid_t pid_ = -1;
  int fd_ = -1;
  std::atomic<bool> finished_{false}, cancelled_{false};
  std::atomic<long> done_{0}, total_{0};
  mutable std::mutex mu_;
  std::string last_message_;
  int exit_code_ = -1;
  double t0_ = 0, t1_ = 0;
  std::thread reader_;
};

}  // namespace upperface::viewer
