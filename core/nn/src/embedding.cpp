// Token embedding forward/backward and the sinusoidal position encoding.
#include "upperface/nn/embedding.hpp"

#include <cmath>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::nn {

void embedding_forward(float* out, const int32_t* tokens, const float* table, int N, int V, int d,
                       float scale) {
  for (int n = 0; n < N; ++n) {
    const int32_t tok = tokens[n];
    if (tok < 0 || tok >= V)
      throw Error("token " + std::to_string(tok) + " at position " + std::to_string(n) + " is outside 0.." +
                  std::to_string(V - 1));
    const float* e = table + static_cast<long>(tok) * d;
    float* o = out + static_cast<long>(n) * d;
    for (int i = 0; i < d; ++i) o[i] = e[i] * scale;
  }
}

void embedding_backward(float* dtable, const float* dout, const int32_t* tokens, int N, int d, float scale) {
  for (int n = 0; n < N; ++n) {
    float* e = dtable + static_cast<long>(tokens[n]) * d;
    const float* g = dout + static_cast<long>(n) * d;
    for (int i = 0; i < d; ++i) e[i] += scale * g[i];
  }
}

void add_positional_encoding(float* out, const float* pos, int N, int d) {
  for (int n = 0; n < N; ++n) {
    float* o = out + static_cast<long>(n) * d;
    for (int i = 0; 2 * i < d; ++i) {
      // Double precision: positions reach ~100 frames, where float phase error would show.
      const double a = static_cast<double>(pos[n]) * std::exp(-std::log(10000.0) * (2.0 * i) / d);
      o[2 * i] += static_cast<float>(std::sin(a));
      if (2 * i + 1 < d) o[2 * i + 1] += static_cast<float>(std::cos(a));
    }
  }
}

}  // namespace upperface::nn
