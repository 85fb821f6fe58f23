// Multi-head attention: forward (scores, masked softmax, weighted sum of values, per head) and backward;
// with probs kept (training) on AVX-512, both as products of the register-blocked GEMM.
#include "upperface/nn/attention.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "simd.hpp"
#include "simd_exp.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/tensor.hpp"

namespace upperface::nn {

namespace {
// Query rows per block of the GEMM paths: the register tile's height, so that a causal block needs
// only the keys up to its last query, and key blocks of the same width line up with it.
constexpr int kRows = 12;

#ifdef UPPERFACE_X86
using simd::lanes;

// Row i of S (its first n of M columns computed): scaled, softmax over the first `vis` columns whose
// key_mask > 0.5 (null: all), weight 0 for the others and for columns n..M. All zeros when no key
// is visible.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void softmax_row_any(float* s, int n, int M, int vis,
                                                                          float scale,
                                                                          const float* key_mask) {
  simd::softmax_row(s, n, vis, scale, key_mask);
  std::fill(s + n, s + M, 0.f);
}

// The softmax's backward on one row, in place: dp (n) holds dL/dP (plus dprobs' row when not null)
// and receives dS = scale * P * (dP - sum_j P_j dP_j). Keys with P = 0 get 0.
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void softmax_backward_row_any(float* dp, const float* p,
                                                                                   const float* dprob, int n,
                                                                                   float scale) {
  __m512 acc = _mm512_setzero_ps();
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = lanes(n - j);
    __m512 g = _mm512_maskz_loadu_ps(m, dp + j);
    if (dprob) {
      g = _mm512_add_ps(g, _mm512_maskz_loadu_ps(m, dprob + j));
      _mm512_mask_storeu_ps(dp + j, m, g);
    }
    acc = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(m, p + j), g, acc);
  }
  const __m512 rs = _mm512_set1_ps(_mm512_reduce_add_ps(acc)), sc = _mm512_set1_ps(scale);
  for (int j = 0; j < n; j += 16) {
    const __mmask16 m = lanes(n - j);
    const __m512 pv = _mm512_maskz_loadu_ps(m, p + j);
    const __m512 g = _mm512_sub_ps(_mm512_maskz_loadu_ps(m, dp + j), rs);
    _mm512_mask_storeu_ps(dp + j, m, _mm512_mul_ps(_mm512_mul_ps(pv, g), sc));
  }
}

// The same two with a row of up to 16 * NV columns held in NV registers: one load and one store
// per value instead of three passes over memory. The same operations in the same order, so the
// results equal the general versions' bit for bit.
template <int NV>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void softmax_row_nv(float* s, int n, int M, int vis,
                                                                         float scale, const float* key_mask) {
  const __m512 sc = _mm512_set1_ps(scale), ninf = _mm512_set1_ps(-std::numeric_limits<float>::infinity());
  __m512 y[NV], mv = ninf;
  for (int t = 0; t < NV; ++t) {
    const int j = 16 * t;
    const __mmask16 m = lanes(n - j);
    const __mmask16 v = simd::visible_keys(vis, j, key_mask);
    y[t] = _mm512_mask_blend_ps(v, ninf, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, s + j), sc));
    mv = _mm512_max_ps(mv, y[t]);
  }
  std::fill(s + n, s + M, 0.f);
  const float mx = _mm512_reduce_max_ps(mv);
  if (mx == -std::numeric_limits<float>::infinity()) {
    std::fill(s, s + n, 0.f);
    return;
  }
  const __m512 mxv = _mm512_set1_ps(mx);
  __m512 sum = _mm512_setzero_ps();
  for (int t = 0; t < NV; ++t) {
    const __mmask16 fin = _mm512_mask_cmp_ps_mask(lanes(n - 16 * t), y[t], ninf, _CMP_NEQ_OQ);
    y[t] = _mm512_maskz_mov_ps(fin, simd::exp_neg(_mm512_sub_ps(y[t], mxv)));
    sum = _mm512_add_ps(sum, y[t]);
  }
  const __m512 inv = _mm512_set1_ps(1.0f / _mm512_reduce_add_ps(sum));
  for (int t = 0; t < NV; ++t) _mm512_mask_storeu_ps(s + 16 * t, lanes(n - 16 * t), _mm512_mul_ps(y[t], inv));
}

template <int NV>
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void softmax_backward_row_nv(float* dp, const float* p,
                                                                                  const float* dprob, int n,
                                                                                  float scale) {
  __m512 g[NV], pv[NV], acc = _mm512_setzero_ps();
  for (int t = 0; t < NV; ++t) {
    const __mmask16 m = lanes(n - 16 * t);
    g[t] = _mm512_maskz_loadu_ps(m, dp + 16 * t);
    if (dprob) g[t] = _mm512_add_ps(g[t], _mm512_maskz_loadu_ps(m, dprob + 16 * t));
    pv[t] = _mm512_maskz_loadu_ps(m, p + 16 * t);
    acc = _mm512_fmadd_ps(pv[t], g[t], acc);
  }
  const __m512 rs = _mm512_set1_ps(_mm512_reduce_add_ps(acc)), sc = _mm512_set1_ps(scale);
  for (int t = 0; t < NV; ++t)
    _mm512_mask_storeu_ps(dp + 16 * t, lanes(n - 16 * t),
                          _mm512_mul_ps(_mm512_mul_ps(pv[t], _mm512_sub_ps(g[t], rs)), sc));
}

void softmax_row_train(float* s, int n, int M, int vis, float scale, const float* key_mask) {
  switch ((n + 15) / 16) {
    case 1:
      return softmax_row_nv<1>(s, n, M, vis, scale, key_mask);
    case 2:
      return softmax_row_nv<2>(s, n, M, vis, scale, key_mask);
    case 3:
      return softmax_row_nv<3>(s, n, M, vis, scale, key_mask);
    case 4:
      return softmax_row_nv<4>(s, n, M, vis, scale, key_mask);
    case 5:
      return softmax_row_nv<5>(s, n, M, vis, scale, key_mask);
    case 6:
      return softmax_row_nv<6>(s, n, M, vis, scale, key_mask);
    case 7:
      return softmax_row_nv<7>(s, n, M, vis, scale, key_mask);
    case 8:
      return softmax_row_nv<8>(s, n, M, vis, scale, key_mask);
    default:
      return softmax_row_any(s, n, M, vis, scale, key_mask);
  }
}

void softmax_backward_row(float* dp, const float* p, const float* dprob, int n, float scale) {
  switch ((n + 15) / 16) {
    case 1:
      return softmax_backward_row_nv<1>(dp, p, dprob, n, scale);
    case 2:
      return softmax_backward_row_nv<2>(dp, p, dprob, n, scale);
    case 3:
      return softmax_backward_row_nv<3>(dp, p, dprob, n, scale);
    case 4:
      return softmax_backward_row_nv<4>(dp, p, dprob, n, scale);
    case 5:
      return softmax_backward_row_nv<5>(dp, p, dprob, n, scale);
    case 6:
      return softmax_backward_row_nv<6>(dp, p, dprob, n, scale);
    case 7:
      return softmax_backward_row_nv<7>(dp, p, dprob, n, scale);
    case 8:
      return softmax_backward_row_nv<8>(dp, p, dprob, n, scale);
    default:
      return softmax_backward_row_any(dp, p, dprob, n, scale);
  }
}
#endif

inline void one_query(float* o, const float* qi, const float* k, int ldk, const float* v, int ldv,
                      int visible, int d, int H, const float* key_mask, float* att_all, int M) {
  const int dh = d / H;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  for (int h = 0; h < H; ++h) {
    float* att = att_all + static_cast<long>(h) * M;
    attend_head(o + h * dh, att, qi + h * dh, k + h * dh, ldk, v + h * dh, ldv, visible, dh, scale, key_mask);
    for (int j = visible; j < M; ++j) att[j] = 0.f;
  }
}
}  // namespace

void attention_forward(float* out, const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,
                       int N, int M, int d, int H, const float* key_mask, bool causal, float* probs) {
#ifdef UPPERFACE_X86
  if (probs && kernels_use_avx512() && N > 0 && M > 0) {
    // Training: each head's scores straight into probs through the GEMM (keys transposed once),
    // the softmax on each row, then out_h = P_h V_h. Causal query blocks stop at their last key.
    const int dh = d / H;
    const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
    thread_local std::vector<float> kt;
    if (kt.size() < size_t(d) * M) kt.resize(size_t(d) * M);
    for (int j = 0; j < M; ++j)
      for (int e = 0; e < d; ++e) kt[size_t(e) * M + j] = k[long(j) * ldk + e];
    for (int h = 0; h < H; ++h) {
      float* P = probs + long(h) * N * M;
      for (int r0 = 0; r0 < N; r0 += kRows) {
        const int m = std::min(kRows, N - r0), n = causal ? std::min(M, r0 + m) : M;
        float* s = P + long(r0) * M;
        gemm_nn(s, M, q + long(r0) * ldq + h * dh, ldq, kt.data() + long(h) * dh * M, M, m, n, dh, false);
        for (int i = 0; i < m; ++i)
          softmax_row_train(s + long(i) * M, n, M, causal ? std::min(n, r0 + i + 1) : n, scale, key_mask);
        gemm_nn(out + long(r0) * d + h * dh, d, s, M, v + h * dh, ldv, m, dh, n, false);
      }
    }
    return;
  }
#endif
  std::vector<float> row(static_cast<size_t>(H) * M);
  for (int i = 0; i < N; ++i) {
    const int visible = causal ? std::min(M, i + 1) : M;
    one_query(out + static_cast<long>(i) * d, q + static_cast<long>(i) * ldq, k, ldk, v, ldv, visible, d, H,
              key_mask, row.data(), M);
    if (probs)
      for (int h = 0; h < H; ++h)
        for (int j = 0; j < M; ++j)
          probs[(static_cast<long>(h) * N + i) * M + j] = row[static_cast<size_t>(h) * M + j];
  }
}

void attention_backward(float* dq, float* dk, float* dv, const float* dout, const float* q, int ldq,
                        const float* k, int ldk, const float* v, int ldv, const float* probs, int N, int M,
                        int d, int H, const float* dprobs, bool causal, bool accumulate) {
  using SMap = Eigen::Map<RowMat, 0, Eigen::OuterStride<>>;
  using CSMap = Eigen::Map<const RowMat, 0, Eigen::OuterStride<>>;
  const int dh = d / H;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
#ifdef UPPERFACE_X86
  if (kernels_use_avx512() && N > 0 && M > 0) {
    // The four products through the register-blocked GEMM (Eigen here is SSE2), the softmax's
    // backward fused per row. Causal: query block [r0, r0+m) needs keys < r0+m (dP, dQ), and key
    // block [j0, j0+mj) gets gradient from queries >= j0 only (dK, dV): the triangle above the
    // diagonal blocks, where P and dS are 0, is never computed.
    thread_local std::vector<float> ds, vt;
    if (ds.size() < size_t(N) * M) ds.resize(size_t(N) * M);
    if (vt.size() < size_t(d) * M) vt.resize(size_t(d) * M);
    for (int j = 0; j < M; ++j)
      for (int e = 0; e < d; ++e) vt[size_t(e) * M + j] = v[long(j) * ldv + e];
    for (int h = 0; h < H; ++h) {
      const float* Ph = probs + static_cast<long>(h) * N * M;
      const float* dPh = dprobs ? dprobs + static_cast<long>(h) * N * M : nullptr;
      const float* dO = dout + h * dh;
      for (int r0 = 0; r0 < N; r0 += kRows) {
        const int m = std::min(kRows, N - r0), n = causal ? std::min(M, r0 + m) : M;
        float* s = ds.data() + long(r0) * M;
        gemm_nn(s, M, dO + long(r0) * d, d, vt.data() + long(h) * dh * M, M, m, n, dh, false);  // dP = dO V^T
        for (int i = 0; i < m; ++i)
          softmax_backward_row(s + long(i) * M, Ph + long(r0 + i) * M, dPh ? dPh + long(r0 + i) * M : nullptr,
                               n, scale);  // dS, scaled
        gemm_nn(dq + long(r0) * ldq + h * dh, ldq, s, M, k + h * dh, ldk, m, dh, n,
                accumulate);  // dQ += dS K
      }
      // Each block of dq, dk and dv is one product's output, so without accumulate it is written.
      if (!causal) {
        gemm_tn(dv + h * dh, ldv, Ph, M, dO, d, M, dh, N, accumulate);                   // dV += P^T dO
        gemm_tn(dk + h * dh, ldk, ds.data(), M, q + h * dh, ldq, M, dh, N, accumulate);  // dK += dS^T Q
        continue;
      }
      for (int j0 = 0; j0 < std::min(M, N); j0 += kRows) {
        const int mj = std::min(kRows, std::min(M, N) - j0), rows = N - j0;
        gemm_tn(dv + long(j0) * ldv + h * dh, ldv, Ph + long(j0) * M + j0, M, dO + long(j0) * d, d, mj, dh,
                rows, accumulate);
        gemm_tn(dk + long(j0) * ldk + h * dh, ldk, ds.data() + long(j0) * M + j0, M,
                q + long(j0) * ldq + h * dh, ldq, mj, dh, rows, accumulate);
      }
      if (!accumulate)  // keys after the last query (M > N) get nothing
        for (int j = N; j < M; ++j) {
          std::fill(dk + long(j) * ldk + h * dh, dk + long(j) * ldk + (h + 1) * dh, 0.f);
          std::fill(dv + long(j) * ldv + h * dh, dv + long(j) * ldv + (h + 1) * dh, 0.f);
        }
    }
    return;
  }
#endif
  if (!accumulate) {
    for (int i = 0; i < N; ++i) std::fill(dq + long(i) * ldq, dq + long(i) * ldq + d, 0.f);
    for (int j = 0; j < M; ++j) {
      std::fill(dk + long(j) * ldk, dk + long(j) * ldk + d, 0.f);
      std::fill(dv + long(j) * ldv, dv + long(j) * ldv + d, 0.f);
    }
  }
  RowMat dP(N, M);
  for (int h = 0; h < H; ++h) {
    const CSMap Q(q + h * dh, N, dh, Eigen::OuterStride<>(ldq)),
        K(k + h * dh, M, dh, Eigen::OuterStride<>(ldk)), Vv(v + h * dh, M, dh, Eigen::OuterStride<>(ldv)),
        dO(dout + h * dh, N, dh, Eigen::OuterStride<>(d));
    const CMatMap P(probs + static_cast<long>(h) * N * M, N, M);
    SMap dQ(dq + h * dh, N, dh, Eigen::OuterStride<>(ldq)), dK(dk + h * dh, M, dh, Eigen::OuterStride<>(ldk)),
        dV(dv + h * dh, M, dh, Eigen::OuterStride<>(ldv));
    dV.noalias() += P.transpose() * dO;
    dP.noalias() = dO * Vv.transpose();
    if (dprobs) dP += CMatMap(dprobs + static_cast<long>(h) * N * M, N, M);
    // Softmax backward per row: dS = P * (dP - sum_j P dP); masked keys have P = 0 and get nothing.
    const Eigen::VectorXf rs = (P.array() * dP.array()).rowwise().sum();
    dP = (P.array() * (dP.colwise() - rs).array()) * scale;
    dQ.noalias() += dP * K;
    dK.noalias() += dP.transpose() * Q;
  }
}

void attention_step(float* out, const float* q, const float* k, int ldk, const float* v, int ldv, int M,
                    int d, int H, const float* key_mask, float* scratch) {
  // scratch is reused per head: each head finishes with its weights before the next starts.
  const int dh = d / H;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  for (int h = 0; h < H; ++h)
    attend_head(out + h * dh, scratch, q + h * dh, k + h * dh, ldk, v + h * dh, ldv, M, dh, scale, key_mask);
}

}  // namespace upperface::nn
