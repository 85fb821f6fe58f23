// parallel_for: the one thread pool of the core and the programs; a worker's exception reaches the caller.
#pragma once
#include <cstddef>
#include <functional>
#include <type_traits>

namespace upperface {

// Calls fn(i) for every i in [0, n) on up to `threads` threads (the calling thread is one of
// them; fewer when n is smaller; threads < 1 counts as 1). Indices are handed out in increasing
// order, one at a time, to whichever thread is free, so the order of calls is not fixed: for
// deterministic results write into per-index slots and combine them in index order afterwards.
// The first exception a call throws stops new indices from being handed out; once every thread
// has finished it is rethrown to the caller (the others are dropped).
// fn may also take (size_t i, int worker), worker in [0, threads), for per-thread scratch state.
//   std::vector<double> out(n);
//   parallel_for(n, 4, [&](size_t i) { out[i] = work(i); });
void parallel_for_workers(std::size_t n, int threads, const std::function<void(std::size_t, int)>& fn);

template <class Fn>
void parallel_for(std::size_t n, int threads, Fn&& fn) {
  if constexpr (std::is_invocable_v<Fn&, std::size_t, int>)
    parallel_for_workers(n, threads, std::function<void(std::size_t, int)>(std::ref(fn)));
  else
    parallel_for_workers(n, threads, [&fn](std::size_t i, int) { fn(i); });
}

}  // namespace upperface
