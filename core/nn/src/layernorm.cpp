// Layer normalisation forward and backward over plain buffers.
#include "upperface/nn/layernorm.hpp"

#include <algorithm>
#include <cmath>

#include "simd.hpp"
#include "upperface/nn/kernels.hpp"

namespace upperface::nn {

#ifdef UPPERFACE_X86
namespace {
// Rows of C = 16 * NV floats held in NV registers.
template <int NV>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void res_ln_fwd_avx512(float* out, float* r,
                                                                            const float* a, const float* o,
                                                                            const float* g, const float* b,
                                                                            int N, float* mean, float* rstd) {
  constexpr int C = 16 * NV;
  for (int n = 0; n < N; ++n) {
    const long off = long(n) * C;
    __m512 v[NV];
    for (int i = 0; i < NV; ++i) {
      v[i] = _mm512_add_ps(_mm512_loadu_ps(a + off + 16 * i), _mm512_loadu_ps(o + off + 16 * i));
      _mm512_storeu_ps(r + off + 16 * i, v[i]);
    }
    __m512 s = v[0];
    for (int i = 1; i < NV; ++i) s = _mm512_add_ps(s, v[i]);
    const float m = _mm512_reduce_add_ps(s) / float(C);
    const __m512 mv = _mm512_set1_ps(m);
    __m512 q = _mm512_setzero_ps();
    for (int i = 0; i < NV; ++i) {
      v[i] = _mm512_sub_ps(v[i], mv);
      q = _mm512_fmadd_ps(v[i], v[i], q);
    }
    const float sd = 1.0f / std::sqrt(_mm512_reduce_add_ps(q) / float(C) + kLayerNormEps);
    const __m512 sv = _mm512_set1_ps(sd);
    for (int i = 0; i < NV; ++i)
      _mm512_storeu_ps(
          out + off + 16 * i,
          _mm512_fmadd_ps(_mm512_mul_ps(v[i], sv), _mm512_loadu_ps(g + 16 * i), _mm512_loadu_ps(b + 16 * i)));
    mean[n] = m;
    rstd[n] = sd;
  }
}

// dg and db stay in registers over all N rows.
template <int NV>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void res_ln_bwd_avx512(float* dy, float* dsub,
                                                                            const float* keep, float* dg,
                                                                            float* db, const float* r,
                                                                            const float* g, const float* mean,
                                                                            const float* rstd, int N) {
  constexpr int C = 16 * NV;
  const __m512 inv_c = _mm512_set1_ps(1.0f / float(C));
  __m512 gv[NV], dgv[NV], dbv[NV];
  for (int i = 0; i < NV; ++i) {
    gv[i] = _mm512_loadu_ps(g + 16 * i);
    dgv[i] = _mm512_loadu_ps(dg + 16 * i);
    dbv[i] = _mm512_loadu_ps(db + 16 * i);
  }
  for (int n = 0; n < N; ++n) {
    const long off = long(n) * C;
    const __m512 m = _mm512_set1_ps(mean[n]), s = _mm512_set1_ps(rstd[n]);
    __m512 nrm[NV], dn[NV], sd = _mm512_setzero_ps(), sdn = _mm512_setzero_ps();
    for (int i = 0; i < NV; ++i) {
      const __m512 d = _mm512_loadu_ps(dy + off + 16 * i);
      nrm[i] = _mm512_mul_ps(_mm512_sub_ps(_mm512_loadu_ps(r + off + 16 * i), m), s);
      dn[i] = _mm512_mul_ps(d, gv[i]);
      sd = _mm512_add_ps(sd, dn[i]);
      sdn = _mm512_fmadd_ps(dn[i], nrm[i], sdn);
      dgv[i] = _mm512_fmadd_ps(d, nrm[i], dgv[i]);
      dbv[i] = _mm512_add_ps(dbv[i], d);
    }
    const __m512 md = _mm512_mul_ps(_mm512_set1_ps(_mm512_reduce_add_ps(sd)), inv_c);
    const __m512 mdn = _mm512_mul_ps(_mm512_set1_ps(_mm512_reduce_add_ps(sdn)), inv_c);
    for (int i = 0; i < NV; ++i) {
      // dr = rstd * (dnorm - mean(dnorm) - norm * mean(dnorm * norm))
      const __m512 dr = _mm512_mul_ps(s, _mm512_sub_ps(_mm512_sub_ps(dn[i], md), _mm512_mul_ps(nrm[i], mdn)));
      _mm512_storeu_ps(dy + off + 16 * i, dr);
      _mm512_storeu_ps(dsub + off + 16 * i,
                       keep ? _mm512_mul_ps(dr, _mm512_loadu_ps(keep + off + 16 * i)) : dr);
    }
  }
  for (int i = 0; i < NV; ++i) {
    _mm512_storeu_ps(dg + 16 * i, dgv[i]);
    _mm512_storeu_ps(db + 16 * i, dbv[i]);
  }
}
}  // namespace
#endif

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

void residual_layernorm_forward(float* out, float* r, const float* a, const float* o, const float* g,
                                const float* b, int N, int C, float* mean, float* rstd) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) switch (C) {
      case 32:
        return res_ln_fwd_avx512<2>(out, r, a, o, g, b, N, mean, rstd);
      case 64:
        return res_ln_fwd_avx512<4>(out, r, a, o, g, b, N, mean, rstd);
      case 128:
        return res_ln_fwd_avx512<8>(out, r, a, o, g, b, N, mean, rstd);
      case 256:
        return res_ln_fwd_avx512<16>(out, r, a, o, g, b, N, mean, rstd);
      default:
        break;
    }
#endif
  const long n = long(N) * C;
  for (long i = 0; i < n; ++i) r[i] = a[i] + o[i];
  layernorm_forward(out, r, g, b, N, C, mean, rstd);
}

void residual_layernorm_backward(float* dy, float* dsub, const float* keep, float* dg, float* db,
                                 const float* r, const float* g, const float* mean, const float* rstd, int N,
                                 int C) {
#ifdef UPPERFACE_X86
  if (kernels_use_avx512()) switch (C) {
      case 32:
        return res_ln_bwd_avx512<2>(dy, dsub, keep, dg, db, r, g, mean, rstd, N);
      case 64:
        return res_ln_bwd_avx512<4>(dy, dsub, keep, dg, db, r, g, mean, rstd, N);
      case 128:
        return res_ln_bwd_avx512<8>(dy, dsub, keep, dg, db, r, g, mean, rstd, N);
      case 256:
        return res_ln_bwd_avx512<16>(dy, dsub, keep, dg, db, r, g, mean, rstd, N);
      default:
        break;
    }
#endif
  const long n = long(N) * C;
  std::fill(dsub, dsub + n, 0.f);
  layernorm_backward(dsub, dg, db, dy, r, g, mean, rstd, N, C);
  std::copy(dsub, dsub + n, dy);
  if (keep)
    for (long i = 0; i < n; ++i) dsub[i] *= keep[i];
}

}  // namespace upperface::nn
