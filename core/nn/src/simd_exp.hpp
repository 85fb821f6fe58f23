// exp for softmax arguments (x <= 0) in AVX-512 registers (Cephes' expf), a mask of the first
// lanes and a masked softmax row: shared by the kernels (kernels.cpp, kv_cache.cpp, infer.cpp, attention.cpp). The target
// list is the smallest of their callers', so that every caller can inline them.
#pragma once
#include "simd.hpp"

#include <limits>
#ifdef UPPERFACE_X86

namespace upperface::nn::simd {

__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __m512 exp_neg(__m512 x) {
  x = _mm512_max_ps(x, _mm512_set1_ps(-87.0f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  __m512 p = _mm512_set1_ps(1.9875691500e-4f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
  p = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
  const __m512i e = _mm512_slli_epi32(_mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)), 23);
  return _mm512_mul_ps(p, _mm512_castsi512_ps(e));
}

__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __mmask16 lanes(int left) {
  return left >= 16 ? __mmask16(0xFFFF) : left > 0 ? __mmask16((1u << left) - 1u) : __mmask16(0);
}

// The visible keys among j .. j + 15: before `vis`, and key_mask[j] > 0.5 where there is a mask.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __mmask16 visible_keys(int vis, int j,
                                                                                 const float* key_mask) {
  __mmask16 v = lanes(vis - j);
  if (key_mask && v)
    v = _mm512_mask_cmp_ps_mask(v, _mm512_maskz_loadu_ps(v, key_mask + j), _mm512_set1_ps(0.5f), _CMP_GT_OQ);
  return v;
}

// A row of S (its first n columns; the first `vis` of them visible unless key_mask hides them, the
// others weight 0) scaled, then softmax in place; all zeros when no key is visible.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline void softmax_row(float* s, int n, int vis, float scale,
                                                                         const float* key_mask) {
  const __m512 sc = _mm512_set1_ps(scale), ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  __m512 mv = ninf;
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = lanes(n - j);
    const __mmask16 v = visible_keys(vis, j, key_mask);
    const __m512 y = _mm512_mask_blend_ps(v, ninf, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, s + j), sc));
    _mm512_mask_storeu_ps(s + j, m, y);
    mv = _mm512_max_ps(mv, y);
  }
  const float mx = _mm512_reduce_max_ps(mv);
  if (mx == -std::numeric_limits<float>::infinity()) {
    std::fill(s, s + n, 0.f);
    return;
  }
  const __m512 mxv = _mm512_set1_ps(mx);
  __m512 sum = _mm512_setzero_ps();
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = lanes(n - j);
    const __m512 y = _mm512_maskz_loadu_ps(m, s + j);
    // exp(-inf - mx) is 0 through the clamp only approximately: zero the invisible lanes exactly.
    const __mmask16 fin = _mm512_mask_cmp_ps_mask(m, y, ninf, _CMP_NEQ_OQ);
    const __m512 e = _mm512_maskz_mov_ps(fin, simd::exp_neg(_mm512_sub_ps(y, mxv)));
    _mm512_mask_storeu_ps(s + j, m, e);
    sum = _mm512_add_ps(sum, e);
  }
  const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sum));
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = lanes(n - j);
    _mm512_mask_storeu_ps(s + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, s + j), inv));
  }
}

}  // namespace upperface::nn::simd
#endif
