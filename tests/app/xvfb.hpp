// One Xvfb per test process for the GUI tests: a display number no other server holds, a private
// auth file, ended with the process. Commands run with its DISPLAY and XAUTHORITY, so their exit
// code is the program's own (xvfb-run's clean-up can turn it into 5, and its `-a` races for display
// numbers when several test processes start at once).
#pragma once
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

namespace test {

class Xvfb {
 public:
  // The server, started on first use; nullptr (and `why`) when it cannot start.
  static const Xvfb* get(std::string* why = nullptr) {
    static std::string error;
    static const std::unique_ptr<Xvfb> server = start(error);
    if (!server && why) *why = error;
    return server.get();
  }
  // What goes before a command to run it on this display: "DISPLAY=:N XAUTHORITY=FILE ".
  std::string env() const { return "DISPLAY=:" + std::to_string(display_) + " XAUTHORITY=" + auth_ + " "; }

  ~Xvfb() {
    ::kill(pid_, SIGTERM);
    ::waitpid(pid_, nullptr, 0);
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);  // best effort: never part of a test's result
  }

 private:
  Xvfb() = default;
  pid_t pid_ = -1;
  int display_ = -1;
  std::string dir_, auth_;

  static std::string cookie() {
    unsigned char b[16] = {};
    std::ifstream("/dev/urandom", std::ios::binary).read(reinterpret_cast<char*>(b), sizeof b);
    std::string hex;
    char h[3];
    for (unsigned char c : b) std::snprintf(h, sizeof h, "%02x", c), hex += h;
    return hex;
  }

  static std::unique_ptr<Xvfb> start(std::string& why) {
    if (std::system("command -v Xvfb >/dev/null && command -v xauth >/dev/null") != 0) {
      why = "Xvfb or xauth is not installed (setup.sh installs xvfb and xauth)";
      return nullptr;
    }
    std::unique_ptr<Xvfb> x(new Xvfb);
    x->dir_ = std::string(UPPERFACE_TEST_TMP) + "/xvfb_" + std::to_string(::getpid());
    std::filesystem::create_directories(x->dir_);
    x->auth_ = x->dir_ + "/Xauthority";
    const std::string log = x->dir_ + "/Xvfb.log", key = cookie();
    // Display numbers from a spread that depends on the process, so parallel tests rarely collide;
    // Xvfb refuses a number another server holds, and the next one is tried.
    for (int attempt = 0; attempt < 40; ++attempt) {
      const int n = 100 + int((unsigned(::getpid()) * 7u + unsigned(attempt) * 131u) % 9000u);
      if (std::filesystem::exists("/tmp/.X" + std::to_string(n) + "-lock")) continue;
      std::remove(x->auth_.c_str());
      const std::string add = "xauth -q -f " + x->auth_ + " add :" + std::to_string(n) + " . " + key;
      if (std::system(add.c_str()) != 0) {
        why = "xauth could not write " + x->auth_;
        return nullptr;
      }
      if (x->launch(n, log)) return x;
    }
    why = "Xvfb did not start on any of 40 display numbers (see " + log + ")";
    return nullptr;
  }

  // Starts Xvfb on display n; true once it is ready for clients (-displayfd writes the number then).
  bool launch(int n, const std::string& log) {
    int fds[2];
    if (::pipe2(fds, O_CLOEXEC) != 0) return false;
    const std::string disp = ":" + std::to_string(n);
    const pid_t pid = ::fork();
    if (pid < 0) {
      ::close(fds[0]);
      ::close(fds[1]);
      return false;
    }
    if (pid == 0) {
      ::prctl(PR_SET_PDEATHSIG, SIGTERM);  // ends with the test process, even on a crash
      const int ready = ::dup(fds[1]);     // without close-on-exec
      const int out = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0600);
      const int in = ::open("/dev/null", O_RDONLY);
      ::dup2(in, 0), ::dup2(out, 1), ::dup2(out, 2);
      const std::string fd = std::to_string(ready);
      ::execlp("Xvfb", "Xvfb", disp.c_str(), "-screen", "0", "1280x1024x24", "-auth", auth_.c_str(),
               "-nolisten", "tcp", "-displayfd", fd.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
    ::close(fds[1]);
    std::string got;
    pollfd p{fds[0], POLLIN, 0};
    char c;
    while (got.find('\n') == std::string::npos && ::poll(&p, 1, 60000) > 0 && ::read(fds[0], &c, 1) == 1)
      got += c;
    ::close(fds[0]);
    if (got.find('\n') == std::string::npos) {  // it exited (number taken) or never became ready
      ::kill(pid, SIGTERM);
      ::waitpid(pid, nullptr, 0);
      return false;
    }
    pid_ = pid;
    display_ = n;
    return true;
  }
};

}  // namespace test
