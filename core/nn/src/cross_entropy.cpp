// Cross-entropy forward with a log-sum-exp per position.
#include "upperface/nn/cross_entropy.hpp"

#include <cmath>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::nn {

LossSum cross_entropy_forward(const float* logits, const int32_t* targets, const float* frame_mask, int C,
                              int T, int V) {
  LossSum r;
  for (int c = 0; c < C; ++c)
    for (int t = 0; t < T; ++t) {
      if (!(frame_mask[t] > 0.5f)) continue;
      const int32_t y = targets[static_cast<long>(c) * T + t];
      if (y < 0 || y >= V)
        throw Error("target token " + std::to_string(y) + " is outside 0.." + std::to_string(V - 1));
      const float* l = logits + (static_cast<long>(c) * T + t) * V;
      double mx = l[0];
      for (int v = 1; v < V; ++v) mx = std::max(mx, static_cast<double>(l[v]));
      double s = 0;
      for (int v = 0; v < V; ++v) s += std::exp(static_cast<double>(l[v]) - mx);
      r.sum += (std::log(s) + mx) - l[y];
      ++r.count;
    }
  return r;
}

}  // namespace upperface::nn
