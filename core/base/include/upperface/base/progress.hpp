// Progress and cancellation sinks that long-running core calls accept (the core never prints).
#pragma once
#include <atomic>
#include <functional>
#include <string_view>

namespace upperface {

struct Progress {
  // done of total units finished; `what` names the current item. May be empty.
  std::function<void(long done, long total, std::string_view what)> report;
  // Set (e.g. by a SIGINT handler) to ask the work to stop at the next safe point.
  const std::atomic<bool>* stop = nullptr;

  void operator()(long done, long total, std::string_view what = {}) const {
    if (report) report(done, total, what);
  }
  bool stop_requested() const { return stop && stop->load(std::memory_order_relaxed); }
};

// Thrown by long work that stopped because Progress::stop was set; its state is resumable.
struct Interrupted {};

}  // namespace upperface
