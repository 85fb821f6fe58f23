// Hot loops with run-time dispatch: AVX2+FMA intrinsics inside target("avx2,fma") functions (no Eigen
// or inline code shared with the rest of the build, so nothing AVX leaks into the portable path).
#include "upperface/nn/kernels.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#endif
#include "simd.hpp"
#include "simd_exp.hpp"

namespace upperface::nn {

namespace {

// ---- portable ----
void matmul_bt_generic(float* out, const float* x, const float* w, const float* b, int N, int C, int OC) {
  for (int n = 0; n < N; ++n) {
    const float* xn = x + long(n) * C;
    float* on = out + long(n) * OC;
    for (int o = 0; o < OC; ++o) {
      const float* wo = w + long(o) * C;
      float s[4] = {0, 0, 0, 0};  // four partial sums: vectorisable without reassociation flags
      int c = 0;
      for (; c + 4 <= C; c += 4)
        for (int j = 0; j < 4; ++j) s[j] += xn[c + j] * wo[c + j];
      float t = (s[0] + s[1]) + (s[2] + s[3]);
      for (; c < C; ++c) t += xn[c] * wo[c];
      on[o] = t + (b ? b[o] : 0.f);
    }
  }
}

float dot_generic(const float* a, const float* b, int n) {
  float s = 0.f;
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

bool softmax_inplace(float* att, int M, const float* key_mask) {
  float mx = -std::numeric_limits<float>::infinity();
  for (int j = 0; j < M; ++j)
    if (!key_mask || key_mask[j] > 0.5f) mx = std::max(mx, att[j]);
  if (mx == -std::numeric_limits<float>::infinity()) {
    std::fill(att, att + M, 0.f);
    return false;
  }
  float sum = 0.f;
  for (int j = 0; j < M; ++j) {
    att[j] = (!key_mask || key_mask[j] > 0.5f) ? std::exp(att[j] - mx) : 0.f;
    sum += att[j];
  }
  const float inv = 1.0f / sum;
  for (int j = 0; j < M; ++j) att[j] *= inv;
  return true;
}

bool attend_head_generic(float* out, float* att, const float* q, const float* k, int ldk, const float* v,
                         int ldv, int M, int dh, float scale, const float* key_mask) {
  for (int j = 0; j < M; ++j) att[j] = dot_generic(q, k + long(j) * ldk, dh) * scale;
  std::fill(out, out + dh, 0.f);
  if (!softmax_inplace(att, M, key_mask)) return false;
  for (int j = 0; j < M; ++j) {
    const float p = att[j];
    if (p == 0.f) continue;
    const float* vj = v + long(j) * ldv;
    for (int e = 0; e < dh; ++e) out[e] += p * vj[e];
  }
  return true;
}

bool attend_head_blocked_generic(float* out, float* att, const float* q, const float* kb, long ldb,
                                 const float* v, int ldv, int M, int dh, float scale, const float* key_mask) {
  std::fill(att, att + M, 0.f);
  for (int j0 = 0; j0 < M; j0 += 16) {
    const float* blk = kb + long(j0 / 16) * ldb;
    const int n = std::min(16, M - j0);
    for (int e = 0; e < dh; ++e) {
      const float qe = q[e];
      for (int i = 0; i < n; ++i) att[j0 + i] += qe * blk[e * 16 + i];
    }
  }
  for (int j = 0; j < M; ++j) att[j] *= scale;
  std::fill(out, out + dh, 0.f);
  if (!softmax_inplace(att, M, key_mask)) return false;
  for (int j = 0; j < M; ++j) {
    const float p = att[j];
    const float* vj = v + long(j) * ldv;
    for (int e = 0; e < dh; ++e) out[e] += p * vj[e];
  }
  return true;
}

#ifdef UPPERFACE_X86
// ---- AVX2 + FMA ----
__attribute__((target("avx2,fma"))) inline __m128 hsum4(__m256 a0, __m256 a1, __m256 a2, __m256 a3) {
  const __m256 t0 = _mm256_hadd_ps(a0, a1), t1 = _mm256_hadd_ps(a2, a3);
  const __m256 t2 = _mm256_hadd_ps(t0, t1);  // [A B C D](low half) + [A B C D](high half)
  return _mm_add_ps(_mm256_castps256_ps128(t2), _mm256_extractf128_ps(t2, 1));
}

__attribute__((target("avx2,fma"))) inline float hsum1(__m256 a) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps(a, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
  return _mm_cvtss_f32(s);
}

__attribute__((target("avx2,fma"))) void matmul_bt_avx2(float* out, const float* x, const float* w,
                                                        const float* b, int N, int C, int OC, int ldo) {
  const int C8 = C & ~7;
  int n = 0;
  for (; n + 2 <= N; n += 2) {
    const float* x0 = x + long(n) * C;
    const float* x1 = x0 + C;
    float* o0 = out + long(n) * ldo;
    float* o1 = o0 + ldo;
    int o = 0;
    for (; o + 4 <= OC; o += 4) {
      const float* w0 = w + long(o) * C;
      const float *w1 = w0 + C, *w2 = w1 + C, *w3 = w2 + C;
      __m256 a00 = _mm256_setzero_ps(), a01 = a00, a02 = a00, a03 = a00;
      __m256 a10 = a00, a11 = a00, a12 = a00, a13 = a00;
      for (int c = 0; c < C8; c += 8) {
        const __m256 v0 = _mm256_loadu_ps(x0 + c), v1 = _mm256_loadu_ps(x1 + c);
        __m256 ww = _mm256_loadu_ps(w0 + c);
        a00 = _mm256_fmadd_ps(v0, ww, a00);
        a10 = _mm256_fmadd_ps(v1, ww, a10);
        ww = _mm256_loadu_ps(w1 + c);
        a01 = _mm256_fmadd_ps(v0, ww, a01);
        a11 = _mm256_fmadd_ps(v1, ww, a11);
        ww = _mm256_loadu_ps(w2 + c);
        a02 = _mm256_fmadd_ps(v0, ww, a02);
        a12 = _mm256_fmadd_ps(v1, ww, a12);
        ww = _mm256_loadu_ps(w3 + c);
        a03 = _mm256_fmadd_ps(v0, ww, a03);
        a13 = _mm256_fmadd_ps(v1, ww, a13);
      }
      __m128 r0 = hsum4(a00, a01, a02, a03), r1 = hsum4(a10, a11, a12, a13);
      alignas(16) float t0[4], t1[4];
      _mm_store_ps(t0, r0);
      _mm_store_ps(t1, r1);
      for (int c = C8; c < C; ++c)
        for (int j = 0; j < 4; ++j) {
          t0[j] += x0[c] * w0[long(j) * C + c];
          t1[j] += x1[c] * w0[long(j) * C + c];
        }
      for (int j = 0; j < 4; ++j) {
        const float bj = b ? b[o + j] : 0.f;
        o0[o + j] = t0[j] + bj;
        o1[o + j] = t1[j] + bj;
      }
    }
    for (; o < OC; ++o) {
      const float* wo = w + long(o) * C;
      __m256 a0 = _mm256_setzero_ps(), a1 = a0;
      for (int c = 0; c < C8; c += 8) {
        const __m256 ww = _mm256_loadu_ps(wo + c);
        a0 = _mm256_fmadd_ps(_mm256_loadu_ps(x0 + c), ww, a0);
        a1 = _mm256_fmadd_ps(_mm256_loadu_ps(x1 + c), ww, a1);
      }
      float s0 = hsum1(a0), s1 = hsum1(a1);
      for (int c = C8; c < C; ++c) {
        s0 += x0[c] * wo[c];
        s1 += x1[c] * wo[c];
      }
      o0[o] = s0 + (b ? b[o] : 0.f);
      o1[o] = s1 + (b ? b[o] : 0.f);
    }
  }
  for (; n < N; ++n) {  // the last odd row (or the one row of a single-IPU decoding step)
    const float* x0 = x + long(n) * C;
    float* o0 = out + long(n) * ldo;
    int o = 0;
    for (; o + 4 <= OC; o += 4) {
      const float* w0 = w + long(o) * C;
      const float *w1 = w0 + C, *w2 = w1 + C, *w3 = w2 + C;
      __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
      for (int c = 0; c < C8; c += 8) {
        const __m256 v0 = _mm256_loadu_ps(x0 + c);
        a0 = _mm256_fmadd_ps(v0, _mm256_loadu_ps(w0 + c), a0);
        a1 = _mm256_fmadd_ps(v0, _mm256_loadu_ps(w1 + c), a1);
        a2 = _mm256_fmadd_ps(v0, _mm256_loadu_ps(w2 + c), a2);
        a3 = _mm256_fmadd_ps(v0, _mm256_loadu_ps(w3 + c), a3);
      }
      alignas(16) float t0[4];
      _mm_store_ps(t0, hsum4(a0, a1, a2, a3));
      for (int c = C8; c < C; ++c)
        for (int j = 0; j < 4; ++j) t0[j] += x0[c] * w0[long(j) * C + c];
      for (int j = 0; j < 4; ++j) o0[o + j] = t0[j] + (b ? b[o + j] : 0.f);
    }
    for (; o < OC; ++o) {
      const float* wo = w + long(o) * C;
      __m256 a0 = _mm256_setzero_ps();
      for (int c = 0; c < C8; c += 8)
        a0 = _mm256_fmadd_ps(_mm256_loadu_ps(x0 + c), _mm256_loadu_ps(wo + c), a0);
      float s0 = hsum1(a0);
      for (int c = C8; c < C; ++c) s0 += x0[c] * wo[c];
      o0[o] = s0 + (b ? b[o] : 0.f);
    }
  }
}

// ---- AVX-512 (F + DQ): the same blocking, 16 lanes; tails through masked loads ----
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __m256 fold512(__m512 a) {
  return _mm256_add_ps(_mm512_castps512_ps256(a), _mm512_extractf32x8_ps(a, 1));
}

__attribute__((target("avx512f,avx512dq,avx2,fma"))) void matmul_bt_avx512(float* out, const float* x,
                                                                           const float* w, const float* b,
                                                                           int N, int C, int OC, int ldo) {
  const int C16 = C & ~15;
  const __mmask16 tail = __mmask16((1u << (C - C16)) - 1u);
  int n = 0;
  for (; n + 2 <= N; n += 2) {
    const float* x0 = x + long(n) * C;
    const float* x1 = x0 + C;
    float* o0 = out + long(n) * ldo;
    float* o1 = o0 + ldo;
    int o = 0;
    for (; o + 4 <= OC; o += 4) {
      const float* w0 = w + long(o) * C;
      const float *w1 = w0 + C, *w2 = w1 + C, *w3 = w2 + C;
      __m512 a00 = _mm512_setzero_ps(), a01 = a00, a02 = a00, a03 = a00;
      __m512 a10 = a00, a11 = a00, a12 = a00, a13 = a00;
#define UPPERFACE_BODY(LOAD)                   \
  {                                            \
    const __m512 v0 = LOAD(x0), v1 = LOAD(x1); \
    __m512 q = LOAD(w0);                       \
    a00 = _mm512_fmadd_ps(v0, q, a00);         \
    a10 = _mm512_fmadd_ps(v1, q, a10);         \
    q = LOAD(w1);                              \
    a01 = _mm512_fmadd_ps(v0, q, a01);         \
    a11 = _mm512_fmadd_ps(v1, q, a11);         \
    q = LOAD(w2);                              \
    a02 = _mm512_fmadd_ps(v0, q, a02);         \
    a12 = _mm512_fmadd_ps(v1, q, a12);         \
    q = LOAD(w3);                              \
    a03 = _mm512_fmadd_ps(v0, q, a03);         \
    a13 = _mm512_fmadd_ps(v1, q, a13);         \
  }
      for (int c = 0; c < C16; c += 16) {
#define UPPERFACE_LOAD_FULL(p) _mm512_loadu_ps((p) + c)
        UPPERFACE_BODY(UPPERFACE_LOAD_FULL)
      }
      if (tail) {
#define UPPERFACE_LOAD_TAIL(p) _mm512_maskz_loadu_ps(tail, (p) + C16)
        UPPERFACE_BODY(UPPERFACE_LOAD_TAIL)
      }
#undef UPPERFACE_BODY
#undef UPPERFACE_LOAD_FULL
#undef UPPERFACE_LOAD_TAIL
      __m128 r0 = hsum4(fold512(a00), fold512(a01), fold512(a02), fold512(a03));
      __m128 r1 = hsum4(fold512(a10), fold512(a11), fold512(a12), fold512(a13));
      const __m128 bb = b ? _mm_loadu_ps(b + o) : _mm_setzero_ps();
      _mm_storeu_ps(o0 + o, _mm_add_ps(r0, bb));
      _mm_storeu_ps(o1 + o, _mm_add_ps(r1, bb));
    }
    for (; o < OC; ++o) {
      const float* wo = w + long(o) * C;
      __m512 a0 = _mm512_setzero_ps(), a1 = a0;
      for (int c = 0; c < C16; c += 16) {
        const __m512 ww = _mm512_loadu_ps(wo + c);
        a0 = _mm512_fmadd_ps(_mm512_loadu_ps(x0 + c), ww, a0);
        a1 = _mm512_fmadd_ps(_mm512_loadu_ps(x1 + c), ww, a1);
      }
      if (tail) {
        const __m512 ww = _mm512_maskz_loadu_ps(tail, wo + C16);
        a0 = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(tail, x0 + C16), ww, a0);
        a1 = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(tail, x1 + C16), ww, a1);
      }
      o0[o] = _mm512_reduce_add_ps(a0) + (b ? b[o] : 0.f);
      o1[o] = _mm512_reduce_add_ps(a1) + (b ? b[o] : 0.f);
    }
  }
  for (; n < N; ++n) {
    const float* x0 = x + long(n) * C;
    float* o0 = out + long(n) * ldo;
    int o = 0;
    for (; o + 4 <= OC; o += 4) {
      const float* w0 = w + long(o) * C;
      const float *w1 = w0 + C, *w2 = w1 + C, *w3 = w2 + C;
      __m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
      for (int c = 0; c < C16; c += 16) {
        const __m512 v0 = _mm512_loadu_ps(x0 + c);
        a0 = _mm512_fmadd_ps(v0, _mm512_loadu_ps(w0 + c), a0);
        a1 = _mm512_fmadd_ps(v0, _mm512_loadu_ps(w1 + c), a1);
        a2 = _mm512_fmadd_ps(v0, _mm512_loadu_ps(w2 + c), a2);
        a3 = _mm512_fmadd_ps(v0, _mm512_loadu_ps(w3 + c), a3);
      }
      if (tail) {
        const __m512 v0 = _mm512_maskz_loadu_ps(tail, x0 + C16);
        a0 = _mm512_fmadd_ps(v0, _mm512_maskz_loadu_ps(tail, w0 + C16), a0);
        a1 = _mm512_fmadd_ps(v0, _mm512_maskz_loadu_ps(tail, w1 + C16), a1);
        a2 = _mm512_fmadd_ps(v0, _mm512_maskz_loadu_ps(tail, w2 + C16), a2);
        a3 = _mm512_fmadd_ps(v0, _mm512_maskz_loadu_ps(tail, w3 + C16), a3);
      }
      const __m128 bb = b ? _mm_loadu_ps(b + o) : _mm_setzero_ps();
      _mm_storeu_ps(o0 + o, _mm_add_ps(hsum4(fold512(a0), fold512(a1), fold512(a2), fold512(a3)), bb));
    }
    for (; o < OC; ++o) {
      const float* wo = w + long(o) * C;
      __m512 a0 = _mm512_setzero_ps();
      for (int c = 0; c < C16; c += 16)
        a0 = _mm512_fmadd_ps(_mm512_loadu_ps(x0 + c), _mm512_loadu_ps(wo + c), a0);
      if (tail)
        a0 =
            _mm512_fmadd_ps(_mm512_maskz_loadu_ps(tail, x0 + C16), _mm512_maskz_loadu_ps(tail, wo + C16), a0);
      o0[o] = _mm512_reduce_add_ps(a0) + (b ? b[o] : 0.f);
    }
  }
}

// exp(x) for x <= 0 (softmax arguments), Cephes-style: 2^n * p(r), relative error ~1e-7.
__attribute__((target("avx2,fma"))) inline __m256 exp256_neg(__m256 x) {
  x = _mm256_max_ps(x, _mm256_set1_ps(-87.0f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_set1_ps(1.9875691500e-4f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
  p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(e));
}

__attribute__((target("avx2,fma"))) bool softmax_avx2(float* att, int M, const float* key_mask) {
  if (key_mask) return softmax_inplace(att, M, key_mask);  // word masks: short rows, keep it simple
  if (M <= 0) return false;
  const int M8 = M & ~7;
  __m256 mv = _mm256_set1_ps(-std::numeric_limits<float>::infinity());
  for (int j = 0; j < M8; j += 8) mv = _mm256_max_ps(mv, _mm256_loadu_ps(att + j));
  alignas(32) float t[8];
  _mm256_store_ps(t, mv);
  float mx = t[0];
  for (int i = 1; i < 8; ++i) mx = std::max(mx, t[i]);
  for (int j = M8; j < M; ++j) mx = std::max(mx, att[j]);
  const __m256 m = _mm256_set1_ps(mx);
  __m256 sv = _mm256_setzero_ps();
  for (int j = 0; j < M8; j += 8) {
    const __m256 e = exp256_neg(_mm256_sub_ps(_mm256_loadu_ps(att + j), m));
    _mm256_storeu_ps(att + j, e);
    sv = _mm256_add_ps(sv, e);
  }
  float sum = hsum1(sv);
  for (int j = M8; j < M; ++j) {
    att[j] = std::exp(att[j] - mx);
    sum += att[j];
  }
  const float inv = 1.0f / sum;
  const __m256 iv = _mm256_set1_ps(inv);
  for (int j = 0; j < M8; j += 8) _mm256_storeu_ps(att + j, _mm256_mul_ps(_mm256_loadu_ps(att + j), iv));
  for (int j = M8; j < M; ++j) att[j] *= inv;
  return true;
}

// NV = dh / 8 vectors per head, a compile-time constant so the accumulators stay in registers.
template <int NV>
__attribute__((target("avx2,fma"))) bool attend_head_avx2_nv(float* out, float* att, const float* q,
                                                             const float* k, int ldk, const float* v, int ldv,
                                                             int M, float scale, const float* key_mask) {
  __m256 qv[NV];
  for (int i = 0; i < NV; ++i) qv[i] = _mm256_loadu_ps(q + 8 * i);
  int j = 0;
  for (; j + 4 <= M; j += 4) {  // four keys at a time share one horizontal reduction
    const float* k0 = k + long(j) * ldk;
    __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
    for (int i = 0; i < NV; ++i) {
      a0 = _mm256_fmadd_ps(qv[i], _mm256_loadu_ps(k0 + 8 * i), a0);
      a1 = _mm256_fmadd_ps(qv[i], _mm256_loadu_ps(k0 + ldk + 8 * i), a1);
      a2 = _mm256_fmadd_ps(qv[i], _mm256_loadu_ps(k0 + 2 * long(ldk) + 8 * i), a2);
      a3 = _mm256_fmadd_ps(qv[i], _mm256_loadu_ps(k0 + 3 * long(ldk) + 8 * i), a3);
    }
    _mm_storeu_ps(att + j, _mm_mul_ps(hsum4(a0, a1, a2, a3), _mm_set1_ps(scale)));
  }
  for (; j < M; ++j) {
    const float* kj = k + long(j) * ldk;
    __m256 a0 = _mm256_setzero_ps();
    for (int i = 0; i < NV; ++i) a0 = _mm256_fmadd_ps(qv[i], _mm256_loadu_ps(kj + 8 * i), a0);
    att[j] = hsum1(a0) * scale;
  }
  __m256 acc[NV];
  for (int i = 0; i < NV; ++i) acc[i] = _mm256_setzero_ps();
  const bool any = softmax_avx2(att, M, key_mask);
  if (any)
    for (j = 0; j < M; ++j) {  // masked keys have weight 0 and add nothing
      const __m256 p = _mm256_set1_ps(att[j]);
      const float* vj = v + long(j) * ldv;
      for (int i = 0; i < NV; ++i) acc[i] = _mm256_fmadd_ps(p, _mm256_loadu_ps(vj + 8 * i), acc[i]);
    }
  for (int i = 0; i < NV; ++i) _mm256_storeu_ps(out + 8 * i, acc[i]);
  return any;
}

__attribute__((target("avx2,fma"))) bool attend_head_avx2(float* out, float* att, const float* q,
                                                          const float* k, int ldk, const float* v, int ldv,
                                                          int M, int dh, float scale, const float* key_mask) {
  switch (dh) {
    case 8:
      return attend_head_avx2_nv<1>(out, att, q, k, ldk, v, ldv, M, scale, key_mask);
    case 16:
      return attend_head_avx2_nv<2>(out, att, q, k, ldk, v, ldv, M, scale, key_mask);
    case 32:
      return attend_head_avx2_nv<4>(out, att, q, k, ldk, v, ldv, M, scale, key_mask);
    case 64:
      return attend_head_avx2_nv<8>(out, att, q, k, ldk, v, ldv, M, scale, key_mask);
    default:
      return attend_head_generic(out, att, q, k, ldk, v, ldv, M, dh, scale, key_mask);
  }
}
#endif

#ifdef UPPERFACE_X86
// exp(x) for x <= 0 (the polynomial of exp256_neg on 16 lanes) and the first `left` lanes: shared
// with the inference kernels.
using simd::exp_neg;
using simd::lanes;

// The lanes of m whose key_mask[j + lane] > 0.5 (all of m without a mask).
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __mmask16 visible(__mmask16 m,
                                                                              const float* key_mask, int j) {
  if (!key_mask || !m) return m;
  return _mm512_mask_cmp_ps_mask(m, _mm512_maskz_loadu_ps(m, key_mask + j), _mm512_set1_ps(0.5f), _CMP_GT_OQ);
}

__attribute__((target("avx512f,avx512dq,avx2,fma"))) bool attend_head_blocked_avx512(
    float* out, float* att, const float* q, const float* kb, long ldb, const float* v, int ldv, int M, int dh,
    float scale, const float* key_mask) {
  // Scores, 64 keys (four blocks) at a time: four independent FMA chains.
  const __m512 sc = _mm512_set1_ps(scale);
  __m512 mv = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int j = 0; j < M; j += 64) {
    __mmask16 mk[4];
    __m512 s[4];
    for (int u = 0; u < 4; ++u) {
      mk[u] = lanes(M - (j + 16 * u));
      s[u] = _mm512_setzero_ps();
    }
    const float* blk = kb + long(j / 16) * ldb;
    for (int e = 0; e < dh; ++e) {
      const __m512 qe = _mm512_set1_ps(q[e]);
      for (int u = 0; u < 4; ++u)
        s[u] = _mm512_fmadd_ps(qe, _mm512_maskz_loadu_ps(mk[u], blk + u * ldb + e * 16), s[u]);
    }
    for (int u = 0; u < 4; ++u) {
      const __m512 y = _mm512_mul_ps(s[u], sc);
      _mm512_mask_storeu_ps(att + j + 16 * u, mk[u], y);
      mv = _mm512_mask_max_ps(mv, visible(mk[u], key_mask, j + 16 * u), mv, y);
    }
  }
  alignas(64) float lane_max[16];
  _mm512_store_ps(lane_max, mv);
  const float mxs = *std::max_element(lane_max, lane_max + 16);
  if (mxs == -std::numeric_limits<float>::infinity()) {  // no visible key
    std::fill(att, att + M, 0.f);
    std::fill(out, out + dh, 0.f);
    return false;
  }
  const __m512 mx = _mm512_set1_ps(mxs);
  __m512 sv = _mm512_setzero_ps();
  for (int j = 0; j < M; j += 16) {
    const __mmask16 m = lanes(M - j), vis = visible(m, key_mask, j);
    const __m512 e =
        _mm512_maskz_mov_ps(vis, exp_neg(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, att + j), mx)));
    _mm512_mask_storeu_ps(att + j, m, e);  // masked keys: exactly 0
    sv = _mm512_add_ps(sv, e);
  }
  const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sv));
  for (int j = 0; j < M; j += 16) {
    const __mmask16 m = lanes(M - j);
    _mm512_mask_storeu_ps(att + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, att + j), inv));
  }
  // out = sum_j att[j] v_j, four keys in flight.
  for (int e0 = 0; e0 < dh; e0 += 16) {
    const __mmask16 m = lanes(dh - e0);
    __m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
    const float* vp = v + e0;
    int j = 0;
    for (; j + 4 <= M; j += 4) {
      a0 = _mm512_fmadd_ps(_mm512_set1_ps(att[j]), _mm512_maskz_loadu_ps(m, vp + long(j) * ldv), a0);
      a1 = _mm512_fmadd_ps(_mm512_set1_ps(att[j + 1]), _mm512_maskz_loadu_ps(m, vp + long(j + 1) * ldv), a1);
      a2 = _mm512_fmadd_ps(_mm512_set1_ps(att[j + 2]), _mm512_maskz_loadu_ps(m, vp + long(j + 2) * ldv), a2);
      a3 = _mm512_fmadd_ps(_mm512_set1_ps(att[j + 3]), _mm512_maskz_loadu_ps(m, vp + long(j + 3) * ldv), a3);
    }
    for (; j < M; ++j)
      a0 = _mm512_fmadd_ps(_mm512_set1_ps(att[j]), _mm512_maskz_loadu_ps(m, vp + long(j) * ldv), a0);
    _mm512_mask_storeu_ps(out + e0, m, _mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)));
  }
  return true;
}

// attend_heads_blocked for 4 heads of 16: the scores of a block for all heads from its 4 KB in
// order, then every value row once; per head the same operations in the same order as
// attend_head_blocked_avx512.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) bool attend_4x16_avx512(float* out, float* att,
                                                                             const float* q, const float* kb,
                                                                             long ldb, const float* v,
                                                                             int ldv, int M, float scale,
                                                                             const float* key_mask) {
  constexpr int H = 4, dh = 16;
  const __m512 sc = _mm512_set1_ps(scale);
  __m512 mv[H];
  for (int h = 0; h < H; ++h) mv[h] = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  for (int j = 0; j < M; j += 16) {
    const __mmask16 mk = lanes(M - j), vis = visible(mk, key_mask, j);
    const float* blk = kb + long(j / 16) * ldb;
    __m512 s[H];
    for (int h = 0; h < H; ++h) s[h] = _mm512_setzero_ps();
    for (int e = 0; e < dh; ++e)
      for (int h = 0; h < H; ++h)
        s[h] = _mm512_fmadd_ps(_mm512_set1_ps(q[h * dh + e]),
                               _mm512_maskz_loadu_ps(mk, blk + (h * dh + e) * 16), s[h]);
    for (int h = 0; h < H; ++h) {
      const __m512 y = _mm512_mul_ps(s[h], sc);
      _mm512_mask_storeu_ps(att + long(h) * M + j, mk, y);
      mv[h] = _mm512_mask_max_ps(mv[h], vis, mv[h], y);
    }
  }
  for (int h = 0; h < H; ++h) {
    float* ah = att + long(h) * M;
    alignas(64) float lane_max[16];
    _mm512_store_ps(lane_max, mv[h]);
    const float mxs = *std::max_element(lane_max, lane_max + 16);
    if (mxs == -std::numeric_limits<float>::infinity()) {  // no visible key (the same for every head)
      std::fill(att, att + long(H) * M, 0.f);
      std::fill(out, out + H * dh, 0.f);
      return false;
    }
    const __m512 mx = _mm512_set1_ps(mxs);
    __m512 sv = _mm512_setzero_ps();
    for (int j = 0; j < M; j += 16) {
      const __mmask16 m = lanes(M - j), vis = visible(m, key_mask, j);
      const __m512 e =
          _mm512_maskz_mov_ps(vis, exp_neg(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, ah + j), mx)));
      _mm512_mask_storeu_ps(ah + j, m, e);
      sv = _mm512_add_ps(sv, e);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sv));
    for (int j = 0; j < M; j += 16) {
      const __mmask16 m = lanes(M - j);
      _mm512_mask_storeu_ps(ah + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, ah + j), inv));
    }
  }
  __m512 a[H][4];
  for (int h = 0; h < H; ++h)
    for (int u = 0; u < 4; ++u) a[h][u] = _mm512_setzero_ps();
  int j = 0;
  for (; j + 4 <= M; j += 4)
    for (int u = 0; u < 4; ++u) {
      const float* row = v + long(j + u) * ldv;
      for (int h = 0; h < H; ++h)
        a[h][u] =
            _mm512_fmadd_ps(_mm512_set1_ps(att[long(h) * M + j + u]), _mm512_loadu_ps(row + h * dh), a[h][u]);
    }
  for (; j < M; ++j) {
    const float* row = v + long(j) * ldv;
    for (int h = 0; h < H; ++h)
      a[h][0] = _mm512_fmadd_ps(_mm512_set1_ps(att[long(h) * M + j]), _mm512_loadu_ps(row + h * dh), a[h][0]);
  }
  for (int h = 0; h < H; ++h)
    _mm512_storeu_ps(out + h * dh,
                     _mm512_add_ps(_mm512_add_ps(a[h][0], a[h][1]), _mm512_add_ps(a[h][2], a[h][3])));
  return true;
}

// One tile of c: MR rows x (16 or 32) columns, masks k0 / k1 for a partial last column block.
// Row i of op(a) at k is a[i * lda + k], or a[k * lda + i] when TA (a stored transposed).
template <int MR, bool TWO, bool TA>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline void gemm_tile_avx512(float* c, int ldc,
                                                                                  const float* a, int lda,
                                                                                  const float* b, int ldb,
                                                                                  int K, __mmask16 k0,
                                                                                  __mmask16 k1, bool acc) {
  // The loops over the rows are unrolled (the pragmas): without that GCC keeps the
  // accumulator arrays in memory and stores all 2·MR of them on every k (twice the kernel's time).
  __m512 c0[MR], c1[MR];
#pragma GCC unroll 12
  for (int i = 0; i < MR; ++i) c0[i] = c1[i] = _mm512_setzero_ps();
  for (int k = 0; k < K; ++k) {
    const float* bk = b + long(k) * ldb;
    const __m512 b0 = _mm512_maskz_loadu_ps(k0, bk);
    const __m512 b1 = TWO ? _mm512_maskz_loadu_ps(k1, bk + 16) : _mm512_setzero_ps();
    const float* ak = TA ? a + long(k) * lda : a + k;
#pragma GCC unroll 12
    for (int i = 0; i < MR; ++i) {
      const __m512 ai = _mm512_set1_ps(TA ? ak[i] : ak[long(i) * lda]);
      c0[i] = _mm512_fmadd_ps(ai, b0, c0[i]);
      if (TWO) c1[i] = _mm512_fmadd_ps(ai, b1, c1[i]);
    }
  }
#pragma GCC unroll 12
  for (int i = 0; i < MR; ++i) {
    float* ci = c + long(i) * ldc;
    if (acc) c0[i] = _mm512_add_ps(c0[i], _mm512_maskz_loadu_ps(k0, ci));
    _mm512_mask_storeu_ps(ci, k0, c0[i]);
    if (TWO) {
      if (acc) c1[i] = _mm512_add_ps(c1[i], _mm512_maskz_loadu_ps(k1, ci + 16));
      _mm512_mask_storeu_ps(ci + 16, k1, c1[i]);
    }
  }
}

template <bool TWO, bool TA>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void gemm_rows_avx512(float* c, int ldc, const float* a,
                                                                           int lda, const float* b, int ldb,
                                                                           int M, int K, __mmask16 k0,
                                                                           __mmask16 k1, bool acc) {
  auto arow = [&](int m) { return TA ? a + m : a + long(m) * lda; };
  int m = 0;
  // Tiles of 12 rows: 12 accumulators with one column block (N <= 16, the attention heads' products),
  // which hide the FMA latency that 6 would expose, and 24 of the 32 registers with two, which
  // halve the loads of b per FMA (the LSTM's per-step products, M = 32 = 12 + 12 + 8, run 10-20 %
  // faster than with 6-row tiles).
  for (; m + 12 <= M; m += 12)
    gemm_tile_avx512<12, TWO, TA>(c + long(m) * ldc, ldc, arow(m), lda, b, ldb, K, k0, k1, acc);
  float* cm = c + long(m) * ldc;
  const float* am = arow(m);
  switch (M - m) {
    case 11:
      return gemm_tile_avx512<11, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 10:
      return gemm_tile_avx512<10, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 9:
      return gemm_tile_avx512<9, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 8:
      return gemm_tile_avx512<8, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 7:
      return gemm_tile_avx512<7, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 6:
      return gemm_tile_avx512<6, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 5:
      return gemm_tile_avx512<5, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 4:
      return gemm_tile_avx512<4, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 3:
      return gemm_tile_avx512<3, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 2:
      return gemm_tile_avx512<2, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    case 1:
      return gemm_tile_avx512<1, TWO, TA>(cm, ldc, am, lda, b, ldb, K, k0, k1, acc);
    default:
      return;
  }
}

template <bool TA>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void gemm_avx512(float* c, int ldc, const float* a,
                                                                      int lda, const float* b, int ldb, int M,
                                                                      int N, int K, bool acc) {
  auto mask = [](int n) { return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); };
  // With a stored transposed (the weight gradients dY^T X, K = the batch's rows, thousands), each k
  // reads one row of a and one of b, rows lda and ldb floats apart: over all of K the panels leave
  // L1 and the TLB, and the product runs at a quarter of the blocked speed. Blocks of 128 k keep
  // them in (c is then loaded and stored once per block).
  const int kc = TA ? 128 : K;
  for (int k0 = 0; k0 < K; k0 += kc) {
    const int kn = std::min(kc, K - k0);
    const float* ak = a + long(k0) * (TA ? lda : 1);
    const float* bk = b + long(k0) * ldb;
    const bool ac = acc || k0 > 0;
    // Column blocks of 32 outer: the (kn, 32) panel of b stays in cache while every row block passes.
    for (int n = 0; n < N; n += 32) {
      const int w = std::min(32, N - n);
      if (w > 16)
        gemm_rows_avx512<true, TA>(c + n, ldc, ak, lda, bk + n, ldb, M, kn, mask(16), mask(w - 16), ac);
      else
        gemm_rows_avx512<false, TA>(c + n, ldc, ak, lda, bk + n, ldb, M, kn, mask(w), 0, ac);
    }
  }
}
#endif

#ifdef UPPERFACE_X86
// CPUID leaf 1, ECX bit 29 (clang's __builtin_cpu_supports has no "f16c").
bool has_f16c() {
  unsigned a = 0, b = 0, c = 0, d = 0;
  return __get_cpuid(1, &a, &b, &c, &d) && (c & bit_F16C);
}
#endif

bool detect_avx512() {
#ifdef UPPERFACE_X86
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
         __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && has_f16c();
#else
  return false;
#endif
}

bool detect_avx2() {
#ifdef UPPERFACE_X86
  __builtin_cpu_init();
  // F16C too: the packed F16 kernels widen weights with it (every AVX2 processor has it).
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && has_f16c();
#else
  return false;
#endif
}
}  // namespace

namespace {
std::atomic<int> g_limit{int(KernelSet::best)};
}

void limit_kernels(KernelSet k) { g_limit.store(int(k)); }

bool kernels_use_avx2() {
  // UPPERFACE_NO_SIMD=1 forces the portable path (to compare it on a machine that has AVX2).
  static const bool v = detect_avx2() && !std::getenv("UPPERFACE_NO_SIMD");
  return v && g_limit.load(std::memory_order_relaxed) != int(KernelSet::portable);
}

bool kernels_use_avx512() {
  // UPPERFACE_NO_AVX512=1 forces the AVX2 path (to compare, or on machines that throttle on it).
  static const bool v =
      detect_avx512() && !std::getenv("UPPERFACE_NO_AVX512") && !std::getenv("UPPERFACE_NO_SIMD");
  return v && g_limit.load(std::memory_order_relaxed) == int(KernelSet::best);
}

void matmul_bt(float* out, const float* x, const float* w, const float* b, int N, int C, int OC) {
#ifdef UPPERFACE_X86
  const bool avx512 = kernels_use_avx512();
  if (avx512 || kernels_use_avx2()) {
    auto kernel = avx512 ? matmul_bt_avx512 : matmul_bt_avx2;
    if (N <= 2 || N > 64) return kernel(out, x, w, b, N, C, OC, OC);
    // A few rows (a lockstep decoding step): tile the outputs so each block of weight rows is read
    // from memory once and then reused from L1 by every row, instead of once per pair of rows.
    const int tile = std::max(4, int((16 * 1024) / (long(C) * 4)) & ~3);
    for (int o = 0; o < OC; o += tile) {
      const int n_out = std::min(tile, OC - o);
      kernel(out + o, x, w + long(o) * C, b ? b + o : nullptr, N, C, n_out, OC);
    }
    return;
  }
#endif
  matmul_bt_generic(out, x, w, b, N, C, OC);
}

namespace {
template <bool TA>
bool gemm(float* c, int ldc, const float* a, int lda, const float* b, int ldb, int M, int N, int K,
          bool accumulate) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) {
    if (!accumulate && K == 0)
      for (int m = 0; m < M; ++m) std::fill(c + long(m) * ldc, c + long(m) * ldc + N, 0.f);
    else
      gemm_avx512<TA>(c, ldc, a, lda, b, ldb, M, N, K, accumulate);
    return true;
  }
#endif
  (void)c, (void)ldc, (void)a, (void)lda, (void)b, (void)ldb, (void)M, (void)N, (void)K, (void)accumulate;
  return false;
}
}  // namespace

bool gemm_nn(float* c, int ldc, const float* a, int lda, const float* b, int ldb, int M, int N, int K,
             bool accumulate) {
  return gemm<false>(c, ldc, a, lda, b, ldb, M, N, K, accumulate);
}

bool gemm_tn(float* c, int ldc, const float* a, int lda, const float* b, int ldb, int M, int N, int K,
             bool accumulate) {
  return gemm<true>(c, ldc, a, lda, b, ldb, M, N, K, accumulate);
}

bool attend_heads_blocked(float* out, float* att, const float* q, const float* kb, long ldb, const float* v,
                          int ldv, int M, int d, int H, float scale, const float* key_mask) {
  const int dh = d / H;
#ifdef UPPERFACE_X86
  if (H == 4 && dh == 16 && kernels_use_avx512())
    return attend_4x16_avx512(out, att, q, kb, ldb, v, ldv, M, scale, key_mask);
#endif
  bool any = false;
  for (int h = 0; h < H; ++h)
    any = attend_head_blocked(out + h * dh, att + long(h) * M, q + h * dh, kb + h * dh * 16, ldb, v + h * dh,
                              ldv, M, dh, scale, key_mask);
  return any;
}

void block_keys(float* kb, long ldb, const float* k, int ldk, int M, int d) {
  for (int j = 0; j < M; ++j) {
    const float* kj = k + long(j) * ldk;
    float* dst = kb + long(j / 16) * ldb + j % 16;
    for (int e = 0; e < d; ++e) dst[e * 16] = kj[e];
  }
}

bool attend_head_blocked(float* out, float* att, const float* q, const float* kb, long ldb, const float* v,
                         int ldv, int M, int dh, float scale, const float* key_mask) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512())
    return attend_head_blocked_avx512(out, att, q, kb, ldb, v, ldv, M, dh, scale, key_mask);
#endif
  return attend_head_blocked_generic(out, att, q, kb, ldb, v, ldv, M, dh, scale, key_mask);
}

bool attend_head(float* out, float* att, const float* q, const float* k, int ldk, const float* v, int ldv,
                 int M, int dh, float scale, const float* key_mask) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx2()) return attend_head_avx2(out, att, q, k, ldk, v, ldv, M, dh, scale, key_mask);
#endif
  return attend_head_generic(out, att, q, k, ldk, v, ldv, M, dh, scale, key_mask);
}

// ---- LSTM cell ----

namespace {
float sigmoid1(float x) { return 1.f / (1.f + std::exp(-x)); }

void lstm_cell_generic(float* g, float* c, float* h, const float* cprev, int H) {
  for (int j = 0; j < H; ++j) {
    const float ig = sigmoid1(g[j]), fg = sigmoid1(g[H + j]), gg = std::tanh(g[2 * H + j]),
                og = sigmoid1(g[3 * H + j]);
    g[j] = ig, g[H + j] = fg, g[2 * H + j] = gg, g[3 * H + j] = og;
    c[j] = fg * (cprev ? cprev[j] : 0.f) + ig * gg;
    h[j] = og * std::tanh(c[j]);
  }
}

#ifdef UPPERFACE_X86
// exp(x) to about 2 ulp (Cephes' expf: x = n ln2 + r, a degree-5 polynomial in r, then 2^n), with x
// clamped to [-87.3, 88.3] so that the result stays a finite float.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __m512 exp_avx512(__m512 x) {
  x = _mm512_max_ps(_mm512_min_ps(x, _mm512_set1_ps(88.3f)), _mm512_set1_ps(-87.3f));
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
  const __m512 y = _mm512_add_ps(_mm512_fmadd_ps(_mm512_mul_ps(p, r), r, r), _mm512_set1_ps(1.f));
  return _mm512_scalef_ps(y, n);
}
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __m512 sigmoid_avx512(__m512 x) {
  const __m512 one = _mm512_set1_ps(1.f);
  return _mm512_div_ps(one, _mm512_add_ps(one, exp_avx512(_mm512_sub_ps(_mm512_setzero_ps(), x))));
}
// tanh(x) = 2 sigmoid(2x) - 1: absolute error about 1e-7 (relative error grows only near 0).
__attribute__((target("avx512f,avx512dq,avx2,fma"))) inline __m512 tanh_avx512(__m512 x) {
  const __m512 s = sigmoid_avx512(_mm512_add_ps(x, x));
  return _mm512_fmsub_ps(s, _mm512_set1_ps(2.f), _mm512_set1_ps(1.f));
}

__attribute__((target("avx512f,avx512dq,avx2,fma"))) void lstm_cell_avx512(float* g, float* c, float* h,
                                                                           const float* cprev, int H) {
  for (int j = 0; j < H; j += 16) {
    const __mmask16 m = H - j >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (H - j)) - 1u);
    const __m512 ig = sigmoid_avx512(_mm512_maskz_loadu_ps(m, g + j));
    const __m512 fg = sigmoid_avx512(_mm512_maskz_loadu_ps(m, g + H + j));
    const __m512 gg = tanh_avx512(_mm512_maskz_loadu_ps(m, g + 2 * H + j));
    const __m512 og = sigmoid_avx512(_mm512_maskz_loadu_ps(m, g + 3 * H + j));
    _mm512_mask_storeu_ps(g + j, m, ig);
    _mm512_mask_storeu_ps(g + H + j, m, fg);
    _mm512_mask_storeu_ps(g + 2 * H + j, m, gg);
    _mm512_mask_storeu_ps(g + 3 * H + j, m, og);
    const __m512 cp = cprev ? _mm512_maskz_loadu_ps(m, cprev + j) : _mm512_setzero_ps();
    const __m512 cj = _mm512_fmadd_ps(fg, cp, _mm512_mul_ps(ig, gg));
    _mm512_mask_storeu_ps(c + j, m, cj);
    _mm512_mask_storeu_ps(h + j, m, _mm512_mul_ps(og, tanh_avx512(cj)));
  }
}

__attribute__((target("avx512f,avx512dq,avx2,fma"))) void tanh_rows_avx512(float* out, const float* in, long n) {
  for (long j = 0; j < n; j += 16) {
    const __mmask16 m = n - j >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (n - j)) - 1u);
    _mm512_mask_storeu_ps(out + j, m, tanh_avx512(_mm512_maskz_loadu_ps(m, in + j)));
  }
}

// The backward of one cell step, the operations of lstm_cell_backward_generic in the same order
// (products and sums, no FMA: the same bits as the portable loop, but for tanh(c)).
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void lstm_cell_backward_avx512(
    float* dg, float* dc_next, const float* g, const float* c, const float* cprev, const float* dy,
    const float* dh_next, int H) {
  const __m512 one = _mm512_set1_ps(1.f);
  for (int j = 0; j < H; j += 16) {
    const __mmask16 m = H - j >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (H - j)) - 1u);
    const __m512 ig = _mm512_maskz_loadu_ps(m, g + j), fg = _mm512_maskz_loadu_ps(m, g + H + j);
    const __m512 gg = _mm512_maskz_loadu_ps(m, g + 2 * H + j), og = _mm512_maskz_loadu_ps(m, g + 3 * H + j);
    const __m512 dh = _mm512_add_ps(_mm512_maskz_loadu_ps(m, dy + j), _mm512_maskz_loadu_ps(m, dh_next + j));
    const __m512 tc = tanh_avx512(_mm512_maskz_loadu_ps(m, c + j));
    const __m512 dc = _mm512_add_ps(_mm512_maskz_loadu_ps(m, dc_next + j),
                                    _mm512_mul_ps(_mm512_mul_ps(dh, og), _mm512_sub_ps(one, _mm512_mul_ps(tc, tc))));
    const __m512 cp = cprev ? _mm512_maskz_loadu_ps(m, cprev + j) : _mm512_setzero_ps();
    _mm512_mask_storeu_ps(dg + j, m,
                          _mm512_mul_ps(_mm512_mul_ps(_mm512_mul_ps(dc, gg), ig), _mm512_sub_ps(one, ig)));
    _mm512_mask_storeu_ps(dg + H + j, m,
                          _mm512_mul_ps(_mm512_mul_ps(_mm512_mul_ps(dc, cp), fg), _mm512_sub_ps(one, fg)));
    _mm512_mask_storeu_ps(dg + 2 * H + j, m,
                          _mm512_mul_ps(_mm512_mul_ps(dc, ig), _mm512_sub_ps(one, _mm512_mul_ps(gg, gg))));
    _mm512_mask_storeu_ps(dg + 3 * H + j, m,
                          _mm512_mul_ps(_mm512_mul_ps(_mm512_mul_ps(dh, tc), og), _mm512_sub_ps(one, og)));
    _mm512_mask_storeu_ps(dc_next + j, m, _mm512_mul_ps(dc, fg));
  }
}
#endif
}  // namespace

void lstm_cell_forward(float* g, float* c, float* h, const float* cprev, int H) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) return lstm_cell_avx512(g, c, h, cprev, H);
#endif
  lstm_cell_generic(g, c, h, cprev, H);
}

namespace {
void lstm_cell_backward_generic(float* dg, float* dc_next, const float* g, const float* c, const float* cprev,
                                const float* dy, const float* dh_next, int H) {
  for (int j = 0; j < H; ++j) {
    const float ig = g[j], fg = g[H + j], gg = g[2 * H + j], og = g[3 * H + j];
    const float dh = dy[j] + dh_next[j];
    const float tc = std::tanh(c[j]);
    const float dc = dc_next[j] + dh * og * (1.f - tc * tc);
    const float cp = cprev ? cprev[j] : 0.f;
    dg[j] = dc * gg * ig * (1.f - ig);
    dg[H + j] = dc * cp * fg * (1.f - fg);
    dg[2 * H + j] = dc * ig * (1.f - gg * gg);
    dg[3 * H + j] = dh * tc * og * (1.f - og);
    dc_next[j] = dc * fg;
  }
}
}  // namespace

void lstm_cell_backward(float* dg, float* dc_next, const float* g, const float* c, const float* cprev,
                        const float* dy, const float* dh_next, int H) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) return lstm_cell_backward_avx512(dg, dc_next, g, c, cprev, dy, dh_next, H);
#endif
  lstm_cell_backward_generic(dg, dc_next, g, c, cprev, dy, dh_next, H);
}

void tanh_forward(float* out, const float* in, long n) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) return tanh_rows_avx512(out, in, n);
#endif
  for (long j = 0; j < n; ++j) out[j] = std::tanh(in[j]);
}

}  // namespace upperface::nn
