// 1-D convolution: im2col into (T, IC*K) then a GEMM with the (OC, IC*K) weight; backward by col2im;
// the masked mean over each word's frames.
#include "upperface/nn/conv1d.hpp"

#include <algorithm>

#include "upperface/nn/linear.hpp"

namespace upperface::nn {

void conv1d_im2col(float* cols, const float* inp, int T, int IC, int K, int pad_left, int seqs) {
  if (seqs > 1) {
    for (int s = 0; s < seqs; ++s)
      conv1d_im2col(cols + static_cast<long>(s) * T * IC * K, inp + static_cast<long>(s) * T * IC, T, IC, K,
                    pad_left);
    return;
  }
  for (int t = 0; t < T; ++t) {
    float* c = cols + static_cast<long>(t) * IC * K;
    for (int k = 0; k < K; ++k) {
      const int src = t + k - pad_left;
      if (src < 0 || src >= T) {
        for (int ic = 0; ic < IC; ++ic) c[ic * K + k] = 0.f;
      } else {
        const float* x = inp + static_cast<long>(src) * IC;
        for (int ic = 0; ic < IC; ++ic) c[ic * K + k] = x[ic];
      }
    }
  }
}

void conv1d_backward(float* dinp, float* dw, float* db, const float* dout, const float* cols, const float* w,
                     int T, int IC, int OC, int K, int pad_left, float* dcols, int seqs) {
  const long rows = static_cast<long>(seqs) * T;
  if (dinp) std::fill(dcols, dcols + rows * IC * K, 0.f);
  linear_backward(dinp ? dcols : nullptr, dw, db, dout, cols, w, int(rows), IC * K, OC);
  if (!dinp) return;
  // col2im: every column entry came from one input element of its own sequence (or the zero padding).
  for (int s = 0; s < seqs; ++s)
    for (int t = 0; t < T; ++t) {
      const float* c = dcols + (static_cast<long>(s) * T + t) * IC * K;
      for (int k = 0; k < K; ++k) {
        const int src = t + k - pad_left;
        if (src < 0 || src >= T) continue;
        float* x = dinp + (static_cast<long>(s) * T + src) * IC;
        for (int ic = 0; ic < IC; ++ic) x[ic] += c[ic * K + k];
      }
    }
}

void masked_mean_forward(float* out, const float* x, const float* mask, int W, int L, int C) {
  for (int w = 0; w < W; ++w) {
    float* o = out + static_cast<long>(w) * C;
    std::fill(o, o + C, 0.f);
    float n = 0.f;
    for (int i = 0; i < L; ++i) {
      const float mk = mask[static_cast<long>(w) * L + i];
      n += mk;
      if (mk == 0.f) continue;
      const float* xi = x + (static_cast<long>(w) * L + i) * C;
      for (int c = 0; c < C; ++c) o[c] += mk * xi[c];
    }
    const float inv = 1.0f / std::max(n, 1.0f);
    for (int c = 0; c < C; ++c) o[c] *= inv;
  }
}

void masked_mean_backward(float* dx, const float* dout, const float* mask, int W, int L, int C) {
  for (int w = 0; w < W; ++w) {
    float n = 0.f;
    for (int i = 0; i < L; ++i) n += mask[static_cast<long>(w) * L + i];
    const float inv = 1.0f / std::max(n, 1.0f);
    const float* g = dout + static_cast<long>(w) * C;
    for (int i = 0; i < L; ++i) {
      const float s = mask[static_cast<long>(w) * L + i] * inv;
      if (s == 0.f) continue;
      float* d = dx + (static_cast<long>(w) * L + i) * C;
      for (int c = 0; c < C; ++c) d[c] += s * g[c];
    }
  }
}

void conv1d_forward(float* out, const float* inp, const float* w, const float* b, int T, int IC, int OC,
                    int K, int pad_left, float* cols, int seqs) {
  conv1d_im2col(cols, inp, T, IC, K, pad_left, seqs);
  linear_forward(out, cols, w, b, seqs * T, IC * K, OC);
}

}  // namespace upperface::nn
