// Runs `upperface render` for the GUI's video export and follows its progress lines.
#include "video_export.hpp"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

#include "playback.hpp"
#include "upperface/base/error.hpp"

extern char** environ;

namespace upperface::viewer {

namespace fs = std::filesystem;

fs::path default_cli_path() {
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const fs::path sibling = self.parent_path() / "upperface";
    if (fs::exists(sibling, ec)) return sibling;
  }
  return "upperface";
}

std::vector<std::string> render_command(const VideoExportRequest& r) {
  std::vector<std::string> a = {
      r.cli.string(), "render",  r.session.string(),      "-o",       r.output.string(),       "--layout",
      r.layout,       "--width", std::to_string(r.width), "--height", std::to_string(r.height)};
  char fps[32];
  std::snprintf(fps, sizeof fps, "%g", r.fps);
  a.insert(a.end(), {"--fps", fps});
  if (!r.prediction.empty()) a.insert(a.end(), {"--prediction", r.prediction});
  if (!r.show.empty() && r.layout == "single") a.insert(a.end(), {"--show", r.show});
  return a;
}

bool parse_render_progress(const std::string& line, long& done, long& total) {
  long d = 0, t = 0;
  int used = 0;
  if (std::sscanf(line.c_str(), "render %ld/%ld%n", &d, &t, &used) != 2 || used == 0 || t <= 0 || d < 0)
    return false;
  done = d;
  total = t;
  return true;
}

VideoExportJob::VideoExportJob(VideoExportRequest r) : req_(std::move(r)) {
  const std::vector<std::string> args = render_command(req_);
  std::vector<char*> argv;
  for (const auto& s : args) argv.push_back(const_cast<char*>(s.c_str()));
  argv.push_back(nullptr);
  // The child's environment: ours, plus frequent progress lines (its stderr is a pipe, not a tty).
  std::vector<std::string> env_s;
  for (char** e = environ; *e; ++e)
    if (std::strncmp(*e, "UPPERFACE_PROGRESS_INTERVAL_MS=", 31) != 0) env_s.emplace_back(*e);
  env_s.emplace_back("UPPERFACE_PROGRESS_INTERVAL_MS=200");
  std::vector<char*> envp;
  for (auto& s : env_s) envp.push_back(s.data());
  envp.push_back(nullptr);

  int fds[2];
  if (pipe2(fds, O_CLOEXEC) != 0) throw Error(std::string("cannot create a pipe: ") + std::strerror(errno));
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, fds[1], 2);  // stderr: progress and the error message
  posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
  const int rc = posix_spawnp(&pid_, argv[0], &fa, nullptr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&fa);
  close(fds[1]);
  if (rc != 0) {
    close(fds[0]);
    throw Error("cannot start '" + req_.cli.string() + "' (" + std::strerror(rc) + ")");
  }
  fd_ = fds[0];
  t0_ = wall_seconds();
  reader_ = std::thread([this] { read_output(); });
}

VideoExportJob::~VideoExportJob() {
  if (!finished_) cancel();
  if (reader_.joinable()) reader_.join();
}

void VideoExportJob::cancel() {
  cancelled_ = true;
  if (pid_ > 0 && !finished_) kill(pid_, SIGTERM);
}

void VideoExportJob::read_output() {
  std::string buf, line;
  char chunk[4096];
  auto take_line = [&](const std::string& l) {
    if (l.empty()) return;
    long d = 0, t = 0;
    if (parse_render_progress(l, d, t)) {
      done_ = d;
      total_ = t;
      return;
    }
    // main prints one "upperface render: [error: ]WHAT" line (a usage error adds the usage text).
    std::lock_guard lk(mu_);
    if (l.rfind("upperface render: ", 0) == 0 && last_message_.rfind("upperface render: ", 0) != 0)
      last_message_ = l;
    else if (last_message_.empty())
      last_message_ = l;
  };
  for (;;) {
    const ssize_t n = read(fd_, chunk, sizeof chunk);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    for (ssize_t i = 0; i < n; ++i) {
      const char c = chunk[i];
      if (c == '\n' || c == '\r') {
        take_line(line);
        line.clear();
      } else {
        line += c;
      }
    }
  }
  take_line(line);
  close(fd_);
  int status = 0;
  while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  {
    std::lock_guard lk(mu_);
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
    t1_ = wall_seconds();
  }
  finished_ = true;
}

double VideoExportJob::fraction() const {
  const long t = total_.load();
  return t > 0 ? double(done_.load()) / double(t) : 0.0;
}

double VideoExportJob::elapsed_s() const {
  std::lock_guard lk(mu_);
  return (finished_ ? t1_ : wall_seconds()) - t0_;
}

bool VideoExportJob::ok() const {
  std::lock_guard lk(mu_);
  return finished_ && exit_code_ == 0;
}

std::string VideoExportJob::error() const {
  std::lock_guard lk(mu_);
  if (exit_code_ == 0) return "";
  if (cancelled_) return "stopped";
  std::string m = last_message_;
  for (const char* prefix : {"upperface render: error: ", "upperface render: "})
    if (m.rfind(prefix, 0) == 0) {
      m = m.substr(std::strlen(prefix));
      break;
    }
  return m.empty() ? "upperface render exited with code " + std::to_string(exit_code_) : m;
}

}  // namespace upperface::viewer
