// parallel_for over std::thread: dynamic hand-out of indices, first exception rethrown after the join.
#include "upperface/base/parallel.hpp"

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace upperface {

void parallel_for_workers(std::size_t n, int threads, const std::function<void(std::size_t, int)>& fn) {
  if (n == 0) return;
  const int nthreads = int(std::min<std::size_t>(std::size_t(std::max(1, threads)), n));
  std::atomic<std::size_t> next{0};
  std::atomic<bool> failed{false};
  std::exception_ptr failure;
  std::mutex mu;
  auto worker = [&](int w) {
    while (!failed.load(std::memory_order_relaxed)) {
      const std::size_t i = next.fetch_add(1);
      if (i >= n) return;
      try {
        fn(i, w);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mu);
        if (!failure) failure = std::current_exception();
        failed.store(true);
        return;
      }
    }
  };
  std::vector<std::thread> pool;
  pool.reserve(std::size_t(nthreads - 1));
  try {
    for (int t = 1; t < nthreads; ++t) pool.emplace_back(worker, t);
  } catch (...) {  // no more threads: run with those that started
  }
  worker(0);
  for (auto& t : pool) t.join();
  if (failure) std::rethrow_exception(failure);
}

}  // namespace upperface
