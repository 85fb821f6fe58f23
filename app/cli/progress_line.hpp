// A terminal progress line with rate and ETA for long CLI work, and a Ctrl-C stop flag.
#pragma once
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>

#include "upperface/base/progress.hpp"

namespace upperface::cli {

// Set by SIGINT/SIGTERM once installed; long work stops at its next safe point.
inline std::atomic<bool>& stop_flag() {
  static std::atomic<bool> f{false};
  return f;
}
inline void install_stop_handler() {
  auto h = [](int) { stop_flag().store(true); };
  std::signal(SIGINT, h);
  std::signal(SIGTERM, h);
}

// Prints "label  done/total  rate/s  ETA mm:ss  what" to stderr, at most a few times a second.
class ProgressLine {
 public:
  explicit ProgressLine(std::string label)
      : label_(std::move(label)), start_(clock::now()), tty_(::isatty(2) == 1) {}
  void operator()(long done, long total, std::string_view what) {
    auto now = clock::now();
    // On a terminal, redraw one line often; in a log (CI, pipes), print a full line every 5 s, or
    // every UPPERFACE_PROGRESS_INTERVAL_MS (a program following the progress, e.g. the viewer's export).
    auto every = tty_ ? std::chrono::milliseconds(250) : std::chrono::milliseconds(interval_ms_);
    if (done < total && last_ != clock::time_point{} && now - last_ < every) return;
    last_ = now;
    double el = std::chrono::duration<double>(now - start_).count();
    double rate = el > 0 ? double(done) / el : 0.0;
    double eta = (rate > 0 && total > done) ? double(total - done) / rate : 0.0;
    std::fprintf(stderr, "%s%s %ld/%ld  %.1f/s  ETA %02d:%02d  %.*s%s", tty_ ? "\r" : "", label_.c_str(),
                 done, total, rate, int(eta) / 60, int(eta) % 60, int(what.size()), what.data(),
                 tty_ ? "\x1b[K" : "\n");
    if (tty_ && done >= total) std::fprintf(stderr, "\n");
    std::fflush(stderr);
  }
  Progress sink() {
    return Progress{[this](long d, long t, std::string_view w) { (*this)(d, t, w); }, &stop_flag()};
  }

 private:
  using clock = std::chrono::steady_clock;
  std::string label_;
  clock::time_point start_, last_{};
  bool tty_;
  long interval_ms_ = [] {
    const char* e = std::getenv("UPPERFACE_PROGRESS_INTERVAL_MS");
    const long v = e ? std::strtol(e, nullptr, 10) : 0;
    return v > 0 ? v : 5000L;
  }();
};

}  // namespace upperface::cli
