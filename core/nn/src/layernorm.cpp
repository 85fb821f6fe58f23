// Layer normalisation forward and backward over plain buffers.
#include "upperface/nn/layernorm.hpp"

#include <cmath>

namespace upperface::nn {

void layernorm_forward(float* out, const float* inp, const float* g, const float* b, int N, int C,
                       float* mean, float* rstd) {
  for (int n = 0; n < N; ++n) {
    const float* x = inp + static_cast<long>(n) * C;
    float* y = out + static_cast<long>(n) * C;
    float m = 0.f;
    for (int i = 0; i < C; ++i) m += x[i];
    m /= static_cast<float>(C);
    float v = 0.f;
    for (int i = 0; i < C; ++i) v += (x[i] - m) * (x[i] - m);
    v /= static_cast<float>(C);
    const float s = 1.0f / std::sqrt(v + kLayerNormEps);
    for (int i = 0; i < C; ++i) y[i] = (x[i] - m) * s * g[i] + b[i];
    if (mean) mean[n] = m;
    if (rstd) rstd[n] = s;
  }
}

void layernorm_backward(float* dinp, float* dg, float* db, const float* dout, const float* inp,
                        const float* g, const float* mean, const float* rstd, int N, int C) {
  for (int n = 0; n < N; ++n) {
    const float* x = inp + static_cast<long>(n) * C;
    const float* dy = dout + static_cast<long>(n) * C;
    const float m = mean[n], s = rstd[n];
    // llm.c's formulation: dx = rstd * (dnorm - mean(dnorm) - norm * mean(dnorm * norm)).
    float mean_d = 0.f, mean_dn = 0.f;
    for (int i = 0; i < C; ++i) {
      const float nrm = (x[i] - m) * s, dn = dy[i] * g[i];
      mean_d += dn;
      mean_dn += dn * nrm;
      dg[i] += dy[i] * nrm;
      db[i] += dy[i];
    }
    mean_d /= static_cast<float>(C);
    mean_dn /= static_cast<float>(C);
    if (!dinp) continue;
    float* dx = dinp + static_cast<long>(n) * C;
    for (int i = 0; i < C; ++i) {
      const float nrm = (x[i] - m) * s;
      dx[i] += s * (dy[i] * g[i] - mean_d - nrm * mean_dn);
    }
  }
}

}  // namespace upperface::nn
