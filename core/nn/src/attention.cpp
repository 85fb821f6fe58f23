// Multi-head attention: forward (scores, masked softmax, weighted sum of values, per head) and backward.
#include "upperface/nn/attention.hpp"

#include <cmath>
#include <limits>
#include <vector>

#include "upperface/nn/kernels.hpp"
#include "upperface/nn/tensor.hpp"

namespace upperface::nn {

namespace {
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
                        int d, int H, const float* dprobs) {
  using SMap = Eigen::Map<RowMat, 0, Eigen::OuterStride<>>;
  using CSMap = Eigen::Map<const RowMat, 0, Eigen::OuterStride<>>;
  const int dh = d / H;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh));
  if (kernels_use_avx512()) {
    // The four products through the register-blocked GEMM (Eigen here is SSE2); P^T and dS^T are
    // read in place by gemm_tn, V^T is a copy.
    thread_local RowMat dP, vt;
    thread_local Eigen::VectorXf rs;
    dP.resize(N, M), vt.resize(dh, M), rs.resize(N);
    for (int h = 0; h < H; ++h) {
      const float* Ph = probs + static_cast<long>(h) * N * M;
      const CMatMap P(Ph, N, M);
      const float* dO = dout + h * dh;
      gemm_tn(dv + h * dh, ldv, Ph, M, dO, d, M, dh, N, true);  // dV += P^T dO
      for (int j = 0; j < M; ++j)
        for (int i = 0; i < dh; ++i) vt(i, j) = v[static_cast<long>(j) * ldv + h * dh + i];
      gemm_nn(dP.data(), M, dO, d, vt.data(), M, N, M, dh, false);  // dP = dO V^T
      if (dprobs) dP += CMatMap(dprobs + static_cast<long>(h) * N * M, N, M);
      rs = (P.array() * dP.array()).rowwise().sum();
      dP = (P.array() * (dP.colwise() - rs).array()) * scale;                      // dS, scaled
      gemm_nn(dq + h * dh, ldq, dP.data(), M, k + h * dh, ldk, N, dh, M, true);    // dQ += dS K
      gemm_tn(dk + h * dh, ldk, dP.data(), M, q + h * dh, ldq, M, dh, N, true);    // dK += dS^T Q
    }
    return;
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
