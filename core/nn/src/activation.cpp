// ReLU forward and backward, and the residual sum.
#include "upperface/nn/activation.hpp"

#include <bit>
#include <cstdint>

#include "simd.hpp"
#include "upperface/nn/kernels.hpp"

namespace upperface::nn {

#ifdef UPPERFACE_X86
namespace {
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void relu_dropout_backward_avx512(float* g,
                                                                                       const float* y,
                                                                                       const float* keep,
                                                                                       long n) {
  const __m512 zero = _mm512_setzero_ps();
  for (long i = 0; i < n; i += 16) {
    const __mmask16 m = n - i >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - i)) - 1u);
    const __mmask16 pos = _mm512_mask_cmp_ps_mask(m, _mm512_maskz_loadu_ps(m, y + i), zero, _CMP_GT_OQ);
    __m512 v = _mm512_maskz_loadu_ps(pos, g + i);
    if (keep) v = _mm512_mul_ps(v, _mm512_maskz_loadu_ps(pos, keep + i));
    _mm512_mask_storeu_ps(g + i, m, _mm512_maskz_mov_ps(pos, v));
  }
}
}  // namespace
#endif

void relu_forward(float* x, long n) {
  for (long i = 0; i < n; ++i) x[i] = x[i] > 0.f ? x[i] : 0.f;
}

void relu_backward(float* dx, const float* dout, const float* y, long n) {
  // dout where y > 0, +0 elsewhere, as a bit mask: the loop vectorises instead of branching.
  for (long i = 0; i < n; ++i)
    dx[i] += std::bit_cast<float>(std::bit_cast<uint32_t>(dout[i]) & uint32_t(-int32_t(y[i] > 0.f)));
}

void relu_dropout_backward(float* g, const float* y, const float* keep, long n) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) return relu_dropout_backward_avx512(g, y, keep, n);
#endif
  // The select is a bit mask (the value where y > 0, +0 elsewhere), so the loop vectorises
  // instead of branching on the sign of every unit (mispredicted on about half of them).
  for (long i = 0; i < n; ++i) {
    const uint32_t m = uint32_t(-int32_t(y[i] > 0.f));
    const float v = keep ? g[i] * keep[i] : g[i];
    g[i] = std::bit_cast<float>(std::bit_cast<uint32_t>(v) & m);
  }
}

void residual_forward(float* out, const float* a, const float* b, long n) {
  for (long i = 0; i < n; ++i) out[i] = a[i] + b[i];
}

}  // namespace upperface::nn
