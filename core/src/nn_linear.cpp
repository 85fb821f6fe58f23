// Linear layer forward over plain buffers: the dispatched dot-product kernel for the few rows of a
// decoding step, Eigen's packed GEMM for long sequences; the backward as two GEMMs.
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/tensor.hpp"

namespace upperface::nn {

void linear_forward(float* out, const float* inp, const float* w, const float* b, int N, int C, int OC) {
  if (N <= kLinearKernelMaxRows || kernels_use_avx2()) {
    matmul_bt(out, inp, w, b, N, C, OC);
    return;
  }
  MatMap o(out, N, OC);
  o.noalias() = CMatMap(inp, N, C) * CMatMap(w, OC, C).transpose();
  if (b) o.rowwise() += Eigen::Map<const Eigen::RowVectorXf>(b, OC);
}

void linear_backward(float* dinp, float* dw, float* db, const float* dout, const float* inp, const float* w,
                     int N, int C, int OC) {
  const CMatMap dY(dout, N, OC);
  if (dinp) MatMap(dinp, N, C).noalias() += dY * CMatMap(w, OC, C);
  if (dw) MatMap(dw, OC, C).noalias() += dY.transpose() * CMatMap(inp, N, C);
  if (db) Eigen::Map<Eigen::RowVectorXf>(db, OC) += dY.colwise().sum();
}

}  // namespace upperface::nn
