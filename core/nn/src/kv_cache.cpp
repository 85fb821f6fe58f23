// F16 self-attention caches for decoding: the store of one step's key and value, and the attention of
// one query over the cached steps with keys and values widened in registers (AVX-512 + F16C).
#include "upperface/nn/kv_cache.hpp"

#include <algorithm>
#include <limits>

#include "simd_exp.hpp"
#include "upperface/base/error.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/packed.hpp"

#include "simd.hpp"

namespace upperface::nn {

bool kv_f16_supported(int d, int H) {
#ifdef UPPERFACE_X86
  return kernels_use_avx512() && H >= 1 && H <= 8 && d == 16 * H;
#else
  (void)d, (void)H;
  return false;
#endif
}

#ifdef UPPERFACE_X86
#define UPPERFACE_AVX512 "avx512f,avx512dq,avx2,fma,f16c"
namespace {

using simd::exp_neg;
using simd::lanes;

__attribute__((target(UPPERFACE_AVX512))) inline __m512 load_f16(const uint16_t* p) {
  return _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
}

__attribute__((target(UPPERFACE_AVX512))) void store_avx512(uint16_t* kb, uint16_t* vrow, const float* k,
                                                            const float* v, int d) {
  alignas(64) uint16_t kh[128];
  for (int e = 0; e < d; e += 16) {
    const __m256i kk = _mm512_cvtps_ph(_mm512_loadu_ps(k + e), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    const __m256i vv = _mm512_cvtps_ph(_mm512_loadu_ps(v + e), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    _mm256_store_si256(reinterpret_cast<__m256i*>(kh + e), kk);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(vrow + e), vv);
  }
  for (int e = 0; e < d; ++e) kb[long(e) * 16] = kh[e];
}

// H heads of 16: the scores of a block of 16 steps for every head from its (H, 16, 16) halves in
// order, the softmax per head, then every value row once.
template <int H>
__attribute__((target(UPPERFACE_AVX512))) void attend_avx512(float* out, float* att, const float* q,
                                                             const uint16_t* kb, long ldb, const uint16_t* v,
                                                             int ldv, int M, float scale) {
  constexpr int dh = 16;
  const __m512 sc = _mm512_set1_ps(scale);
  __m512 mv[H];
  for (int h = 0; h < H; ++h) mv[h] = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int j = 0; j < M; j += 16) {
    const __mmask16 mk = lanes(M - j);
    const uint16_t* blk = kb + long(j / 16) * ldb;
    if (j + 16 < M) _mm_prefetch(reinterpret_cast<const char*>(kb + long(j / 16 + 1) * ldb), _MM_HINT_T0);
    __m512 s[H];
    for (int h = 0; h < H; ++h) s[h] = _mm512_setzero_ps();
    for (int e = 0; e < dh; ++e)
      for (int h = 0; h < H; ++h)
        s[h] = _mm512_fmadd_ps(_mm512_set1_ps(q[h * dh + e]), load_f16(blk + (h * dh + e) * 16), s[h]);
    for (int h = 0; h < H; ++h) {
      const __m512 y = _mm512_mul_ps(s[h], sc);
      _mm512_mask_storeu_ps(att + long(h) * M + j, mk, y);
      mv[h] = _mm512_mask_max_ps(mv[h], mk, mv[h], y);
    }
  }
  for (int h = 0; h < H; ++h) {
    float* ah = att + long(h) * M;
    const __m512 mx = _mm512_set1_ps(_mm512_reduce_max_ps(mv[h]));
    __m512 sv = _mm512_setzero_ps();
    for (int j = 0; j < M; j += 16) {
      const __mmask16 m = lanes(M - j);
      const __m512 e = _mm512_maskz_mov_ps(m, exp_neg(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, ah + j), mx)));
      _mm512_mask_storeu_ps(ah + j, m, e);
      sv = _mm512_add_ps(sv, e);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sv));
    for (int j = 0; j < M; j += 16) {
      const __mmask16 m = lanes(M - j);
      _mm512_mask_storeu_ps(ah + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, ah + j), inv));
    }
  }
  // out_h = sum_j att[h][j] v_j,h: two accumulators per head hide the FMA latency.
  __m512 a0[H], a1[H];
  for (int h = 0; h < H; ++h) a0[h] = a1[h] = _mm512_setzero_ps();
  int j = 0;
  for (; j + 2 <= M; j += 2) {
    const uint16_t* r0 = v + long(j) * ldv;
    const uint16_t* r1 = r0 + ldv;
    for (int h = 0; h < H; ++h) {
      a0[h] = _mm512_fmadd_ps(_mm512_set1_ps(att[long(h) * M + j]), load_f16(r0 + h * dh), a0[h]);
      a1[h] = _mm512_fmadd_ps(_mm512_set1_ps(att[long(h) * M + j + 1]), load_f16(r1 + h * dh), a1[h]);
    }
  }
  if (j < M) {
    const uint16_t* r0 = v + long(j) * ldv;
    for (int h = 0; h < H; ++h)
      a0[h] = _mm512_fmadd_ps(_mm512_set1_ps(att[long(h) * M + j]), load_f16(r0 + h * dh), a0[h]);
  }
  for (int h = 0; h < H; ++h) _mm512_storeu_ps(out + h * dh, _mm512_add_ps(a0[h], a1[h]));
}

// R queries of one cache, query i over the first M0 + i steps (the rows a channel runs ahead: each
// attends to its own step's key and those before), each key and value widened once for all R. Every
// query's operations are attend_avx512's for its own M, in the same order, so each result is bit for
// bit the one attend_avx512 gives it alone. att holds R blocks of H * (M0 + R - 1) floats.
template <int H, int R>
__attribute__((target(UPPERFACE_AVX512))) void attend_rows_avx512(float* out, int ldo, float* att, const float* q,
                                                                  int ldq, const uint16_t* kb, long ldb,
                                                                  const uint16_t* v, int ldv, int M0,
                                                                  float scale) {
  constexpr int dh = 16;
  const int Mx = M0 + R - 1;
  const __m512 sc = _mm512_set1_ps(scale);
  __m512 mv[R][H];
  for (int i = 0; i < R; ++i)
    for (int h = 0; h < H; ++h) mv[i][h] = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int j = 0; j < Mx; j += 16) {
    const uint16_t* blk = kb + long(j / 16) * ldb;
    __m512 s[R][H];
    for (int i = 0; i < R; ++i)
      for (int h = 0; h < H; ++h) s[i][h] = _mm512_setzero_ps();
    for (int e = 0; e < dh; ++e)
      for (int h = 0; h < H; ++h) {
        const __m512 k = load_f16(blk + (h * dh + e) * 16);
        for (int i = 0; i < R; ++i)
          s[i][h] = _mm512_fmadd_ps(_mm512_set1_ps(q[long(i) * ldq + h * dh + e]), k, s[i][h]);
      }
    for (int i = 0; i < R; ++i) {
      const int M = M0 + i;
      if (j >= M) continue;
      const __mmask16 mk = lanes(M - j);
      float* ai = att + long(i) * H * Mx;
      for (int h = 0; h < H; ++h) {
        const __m512 y = _mm512_mul_ps(s[i][h], sc);
        _mm512_mask_storeu_ps(ai + long(h) * M + j, mk, y);
        mv[i][h] = _mm512_mask_max_ps(mv[i][h], mk, mv[i][h], y);
      }
    }
  }
  for (int i = 0; i < R; ++i) {
    const int M = M0 + i;
    float* ai = att + long(i) * H * Mx;
    for (int h = 0; h < H; ++h) {
      float* ah = ai + long(h) * M;
      const __m512 mx = _mm512_set1_ps(_mm512_reduce_max_ps(mv[i][h]));
      __m512 sv = _mm512_setzero_ps();
      for (int j = 0; j < M; j += 16) {
        const __mmask16 m = lanes(M - j);
        const __m512 e = _mm512_maskz_mov_ps(m, exp_neg(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, ah + j), mx)));
        _mm512_mask_storeu_ps(ah + j, m, e);
        sv = _mm512_add_ps(sv, e);
      }
      const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sv));
      for (int j = 0; j < M; j += 16) {
        const __mmask16 m = lanes(M - j);
        _mm512_mask_storeu_ps(ah + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, ah + j), inv));
      }
    }
  }
  // Query i: even steps into a0, odd ones into a1, as attend_avx512 pairs them.
  __m512 a0[R][H], a1[R][H];
  for (int i = 0; i < R; ++i)
    for (int h = 0; h < H; ++h) a0[i][h] = a1[i][h] = _mm512_setzero_ps();
  for (int j = 0; j < Mx; j += 2) {
    const uint16_t* r0 = v + long(j) * ldv;
    const uint16_t* r1 = r0 + ldv;
    for (int h = 0; h < H; ++h) {
      const __m512 v0 = load_f16(r0 + h * dh);
      const __m512 v1 = j + 1 < Mx ? load_f16(r1 + h * dh) : _mm512_setzero_ps();
      for (int i = 0; i < R; ++i) {
        const int M = M0 + i;
        const float* ah = att + long(i) * H * Mx + long(h) * M;
        if (j + 2 <= M) {
          a0[i][h] = _mm512_fmadd_ps(_mm512_set1_ps(ah[j]), v0, a0[i][h]);
          a1[i][h] = _mm512_fmadd_ps(_mm512_set1_ps(ah[j + 1]), v1, a1[i][h]);
        } else if (j < M) {
          a0[i][h] = _mm512_fmadd_ps(_mm512_set1_ps(ah[j]), v0, a0[i][h]);
        }
      }
    }
  }
  for (int i = 0; i < R; ++i)
    for (int h = 0; h < H; ++h) _mm512_storeu_ps(out + long(i) * ldo + h * dh, _mm512_add_ps(a0[i][h], a1[i][h]));
}

template <int H>
__attribute__((target(UPPERFACE_AVX512))) void attend_rows_h(float* out, int ldo, float* att, const float* q,
                                                             int ldq, const uint16_t* kb, long ldb,
                                                             const uint16_t* v, int ldv, int M0, int R,
                                                             float scale) {
  // Pairs of queries (their score accumulators, running maxima and value sums stay in registers for
  // up to 4 heads; three at once spill and gain nothing), one at a time beyond 4 heads.
  constexpr int G = H <= 4 ? 2 : 1;
  for (int i = 0; i < R;) {
    const int n = std::min(G, R - i);
    float* o = out + long(i) * ldo;
    const float* qi = q + long(i) * ldq;
    if (n == 2)
      attend_rows_avx512<H, G>(o, ldo, att, qi, ldq, kb, ldb, v, ldv, M0 + i, scale);
    else
      attend_avx512<H>(o, att, qi, kb, ldb, v, ldv, M0 + i, scale);
    i += n;
  }
}

}  // namespace
#endif

void kv_store_f16(uint16_t* kb, uint16_t* vrow, const float* k, const float* v, int d) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512() && d % 16 == 0 && d <= 128) return store_avx512(kb, vrow, k, v, d);
#endif
  for (int e = 0; e < d; ++e) {
    kb[long(e) * 16] = float_to_f16(k[e]);
    vrow[e] = float_to_f16(v[e]);
  }
}

void attend_heads_f16(float* out, float* att, const float* q, const uint16_t* kb, long ldb, const uint16_t* v,
                      int ldv, int M, int d, int H, float scale) {
  if (!kv_f16_supported(d, H) || M < 1) throw Error("attend_heads_f16: unsupported shape or machine");
#ifdef UPPERFACE_X86
  switch (H) {
    case 1:
      return attend_avx512<1>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 2:
      return attend_avx512<2>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 3:
      return attend_avx512<3>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 4:
      return attend_avx512<4>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 5:
      return attend_avx512<5>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 6:
      return attend_avx512<6>(out, att, q, kb, ldb, v, ldv, M, scale);
    case 7:
      return attend_avx512<7>(out, att, q, kb, ldb, v, ldv, M, scale);
    default:
      return attend_avx512<8>(out, att, q, kb, ldb, v, ldv, M, scale);
  }
#else
  (void)out, (void)att, (void)q, (void)kb, (void)ldb, (void)v, (void)ldv, (void)scale;
#endif
}

void attend_rows_f16(float* out, int ldo, float* att, const float* q, int ldq, const uint16_t* kb, long ldb,
                     const uint16_t* v, int ldv, int M0, int R, int d, int H, float scale) {
  if (!kv_f16_supported(d, H) || M0 < 1 || R < 1) throw Error("attend_rows_f16: unsupported shape or machine");
#ifdef UPPERFACE_X86
  switch (H) {
    case 1:
      return attend_rows_h<1>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 2:
      return attend_rows_h<2>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 3:
      return attend_rows_h<3>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 4:
      return attend_rows_h<4>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 5:
      return attend_rows_h<5>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 6:
      return attend_rows_h<6>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    case 7:
      return attend_rows_h<7>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
    default:
      return attend_rows_h<8>(out, ldo, att, q, ldq, kb, ldb, v, ldv, M0, R, scale);
  }
#else
  (void)out, (void)ldo, (void)att, (void)q, (void)ldq, (void)kb, (void)ldb, (void)v, (void)ldv, (void)scale;
#endif
}

}  // namespace upperface::nn
