// Inference kernels: residual + LayerNorm in registers, and the frames' attention through the GEMM
// of training (nn/kernels gemm_nn) with a vectorised row softmax.
#include "upperface/nn/infer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "simd_exp.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layernorm.hpp"

#include "simd.hpp"

namespace upperface::nn {

#ifdef UPPERFACE_X86
namespace {
// Rows of C = 16 * NV floats: the sums as pairwise trees of the NV vectors, then one reduction.
template <int NV>
__attribute__((target("avx512f,avx512dq,avx2,fma,f16c"))) void add_ln_avx512(float* x, const float* o,
                                                                             const float* g, const float* b,
                                                                             int N) {
  constexpr int C = 16 * NV;
  const __m512 inv_c = _mm512_set1_ps(1.0f / float(C));
  for (int n = 0; n < N; ++n) {
    float* xr = x + long(n) * C;
    const float* orow = o + long(n) * C;
    __m512 v[NV];
    for (int i = 0; i < NV; ++i)
      v[i] = _mm512_add_ps(_mm512_loadu_ps(xr + 16 * i), _mm512_loadu_ps(orow + 16 * i));
    __m512 s = v[0];
    for (int i = 1; i < NV; ++i) s = _mm512_add_ps(s, v[i]);
    const __m512 m = _mm512_mul_ps(_mm512_set1_ps(_mm512_reduce_add_ps(s)), inv_c);
    __m512 q = _mm512_setzero_ps();
    for (int i = 0; i < NV; ++i) {
      v[i] = _mm512_sub_ps(v[i], m);
      q = _mm512_fmadd_ps(v[i], v[i], q);
    }
    const float var = _mm512_reduce_add_ps(q) / float(C);
    const __m512 r = _mm512_set1_ps(1.0f / std::sqrt(var + kLayerNormEps));
    for (int i = 0; i < NV; ++i)
      _mm512_storeu_ps(xr + 16 * i, _mm512_fmadd_ps(_mm512_mul_ps(v[i], r), _mm512_loadu_ps(g + 16 * i),
                                                    _mm512_loadu_ps(b + 16 * i)));
  }
}

}  // namespace
#endif

void add_layernorm(float* x, const float* o, const float* g, const float* b, int N, int C) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) switch (C) {
      case 32:
        return add_ln_avx512<2>(x, o, g, b, N);
      case 64:
        return add_ln_avx512<4>(x, o, g, b, N);
      case 128:
        return add_ln_avx512<8>(x, o, g, b, N);
      case 256:
        return add_ln_avx512<16>(x, o, g, b, N);
      default:
        break;
    }
#endif
  residual_forward(x, x, o, long(N) * C);
  layernorm_forward(x, x, g, b, N, C);
}

bool attention_frames(float* out, int ldo, const float* q, int ldq, const float* k, int ldk, const float* v,
                      int ldv, int N, int M, int d, int H, float scale, bool causal, const float* key_mask,
                      std::vector<float>& scratch) {
#ifdef UPPERFACE_X86
  if (!kernels_use_avx512() || N <= 0 || M <= 0 || d % H != 0) return false;
  const int dh = d / H, M16 = (M + 15) / 16 * 16;
#ifndef KROWS
#define KROWS 12
#endif
  constexpr int kRows = KROWS;  // query rows per block: a causal block needs only the keys up to its end
  scratch.resize(size_t(d) * M16 + size_t(kRows) * M16);
  float* kt = scratch.data();  // keys transposed, (d, M16)
  float* s = kt + size_t(d) * M16;
  for (int j = 0; j < M; ++j)
    for (int e = 0; e < d; ++e) kt[long(e) * M16 + j] = k[long(j) * ldk + e];
  for (int h = 0; h < H; ++h)
    for (int r0 = 0; r0 < N; r0 += kRows) {
      const int m = std::min(kRows, N - r0), n = causal ? std::min(M, r0 + m) : M;
      gemm_nn(s, M16, q + long(r0) * ldq + h * dh, ldq, kt + long(h) * dh * M16, M16, m, n, dh, false);
      for (int i = 0; i < m; ++i)
        simd::softmax_row(s + long(i) * M16, n, causal ? std::min(n, r0 + i + 1) : n, scale, key_mask);
      gemm_nn(out + long(r0) * ldo + h * dh, ldo, s, M16, v + h * dh, ldv, m, dh, n, false);
    }
  return true;
#else
  (void)out, (void)ldo, (void)q, (void)ldq, (void)k, (void)ldk, (void)v, (void)ldv, (void)N, (void)M, (void)d,
      (void)H, (void)scale, (void)causal, (void)key_mask, (void)scratch;
  return false;
#endif
}

}  // namespace upperface::nn
