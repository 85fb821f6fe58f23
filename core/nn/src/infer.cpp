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

// softmax_row without its last pass: row s (n columns, the first `vis` visible unless key_mask hides
// them) becomes exp(scale * s - max) on the visible keys and 0 elsewhere; returns 1 / the row's sum,
// by which the product P V is scaled afterwards (one pass over the dh outputs instead of over the n
// weights), or 0 when no key is visible (the row is then all zeros).
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline float softmax_row_unnormalised(float* s, int n, int vis,
                                                                                       float scale,
                                                                                       const float* key_mask) {
  const __m512 sc = _mm512_set1_ps(scale), ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  __m512 mv = ninf;
  for (int j = 0; j < n; j += 16) {
    const __mmask16 v = simd::visible_keys(vis, j, key_mask);
    mv = _mm512_mask_max_ps(mv, v, mv, _mm512_mul_ps(_mm512_maskz_loadu_ps(v, s + j), sc));
  }
  const float mx = _mm512_reduce_max_ps(mv);
  if (mx == -std::numeric_limits<float>::infinity()) {
    std::fill(s, s + n, 0.f);
    return 0.f;
  }
  const __m512 mxv = _mm512_set1_ps(mx);
  __m512 sum = _mm512_setzero_ps();
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = simd::lanes(n - j), v = simd::visible_keys(vis, j, key_mask);
    const __m512 y = _mm512_fmsub_ps(_mm512_maskz_loadu_ps(v, s + j), sc, mxv);
    const __m512 e = _mm512_maskz_mov_ps(v, simd::exp_neg(y));
    _mm512_mask_storeu_ps(s + j, m, e);
    sum = _mm512_add_ps(sum, e);
  }
  return 1.0f / _mm512_reduce_add_ps(sum);
}

// Row i of o (m rows of n columns, stride ldo) times f[i].
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void scale_rows(float* o, int ldo, int m, int n,
                                                                   const float* f) {
  for (int i = 0; i < m; ++i)
    for (int e = 0; e < n; e += 16) {
      const __mmask16 lm = simd::lanes(n - e);
      float* p = o + long(i) * ldo + e;
      _mm512_mask_storeu_ps(p, lm, _mm512_mul_ps(_mm512_maskz_loadu_ps(lm, p), _mm512_set1_ps(f[i])));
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
      float inv[kRows];
      for (int i = 0; i < m; ++i)
        inv[i] = softmax_row_unnormalised(s + long(i) * M16, n, causal ? std::min(n, r0 + i + 1) : n, scale,
                                          key_mask);
      float* o = out + long(r0) * ldo + h * dh;
      gemm_nn(o, ldo, s, M16, v + h * dh, ldv, m, dh, n, false);
      scale_rows(o, ldo, m, dh, inv);  // the softmax's normalisation, on the dh outputs of each row
    }
  return true;
#else
  (void)out, (void)ldo, (void)q, (void)ldq, (void)k, (void)ldk, (void)v, (void)ldv, (void)N, (void)M, (void)d,
      (void)H, (void)scale, (void)causal, (void)key_mask, (void)scratch;
  return false;
#endif
}

}  // namespace upperface::nn
