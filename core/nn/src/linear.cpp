// Linear layer forward over plain buffers: the dispatched dot-product kernel for the few rows of a
// decoding step, Eigen's packed GEMM for long sequences; the backward as two GEMMs.
#include "upperface/nn/linear.hpp"

#include <algorithm>
#include <vector>

#include "simd.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/tensor.hpp"

namespace upperface::nn {

namespace {
#ifdef UPPERFACE_X86
// db (OC) += the column sums of dy (N, OC): one pass over dy's rows, the sums in a row of OC
// floats that stays in L1, then added to db (the order of Eigen's colwise().sum() then +=).
__attribute__((target("avx512f,avx512dq,avx2,fma"))) void add_column_sums_avx512(float* db, const float* dy,
                                                                                 int N, int OC) {
  thread_local std::vector<float> acc;
  acc.assign(size_t(OC), 0.f);
  float* a = acc.data();
  for (int n = 0; n < N; ++n) {
    const float* row = dy + long(n) * OC;
    for (int j = 0; j < OC; j += 16) {
      const __mmask16 m = OC - j >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (OC - j)) - 1u);
      _mm512_mask_storeu_ps(
          a + j, m, _mm512_add_ps(_mm512_maskz_loadu_ps(m, a + j), _mm512_maskz_loadu_ps(m, row + j)));
    }
  }
  for (int j = 0; j < OC; j += 16) {
    const __mmask16 m = OC - j >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << (OC - j)) - 1u);
    _mm512_mask_storeu_ps(db + j, m,
                          _mm512_add_ps(_mm512_maskz_loadu_ps(m, db + j), _mm512_maskz_loadu_ps(m, a + j)));
  }
}
#endif

// Scratch that only grows: fresh large buffers per call would cost page faults and zeroing.
float* grow(std::vector<float>& v, long n) {
  if (long(v.size()) < n) v.resize(size_t(n));
  return v.data();
}
}  // namespace

void linear_forward(float* out, const float* inp, const float* w, const float* b, int N, int C, int OC) {
  if (N >= 64 && kernels_use_avx512()) {
    // Long sequences (training): the register-blocked GEMM on W^T, transposed once per call.
    thread_local std::vector<float> wt;
    MatMap(grow(wt, long(C) * OC), C, OC) = CMatMap(w, OC, C).transpose();
    if (b)
      for (int n = 0; n < N; ++n) std::copy(b, b + OC, out + long(n) * OC);
    gemm_nn(out, OC, inp, C, wt.data(), OC, N, OC, C, b != nullptr);
    return;
  }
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
  if (N > kLinearKernelMaxRows && kernels_use_avx512()) {
    if (dinp) gemm_nn(dinp, C, dout, OC, w, C, N, C, OC, true);  // dinp += dY (N,OC) * W (OC,C)
    if (dw) gemm_tn(dw, C, dout, OC, inp, C, OC, C, N, true);    // dw += dY^T (OC,N) * X (N,C)
#ifdef UPPERFACE_X86
    if (db) add_column_sums_avx512(db, dout, N, OC);
#endif
    return;
  }
  if (N > kLinearKernelMaxRows && kernels_use_avx2()) {
    // Both products as matmul_bt on transposed copies: its AVX paths are chosen at run time, while
    // Eigen's GEMM is compiled for the build's plain x86-64 (SSE2). Transposes cost O(N*(C+OC)),
    // the products O(N*C*OC).
    // Scratch that only grows: fresh large buffers per call would cost page faults and zeroing.
    thread_local std::vector<float> a, bm, prod;
    if (dinp) {  // dinp += dY (N,OC) * W (OC,C) = dY * (W^T)^T
      MatMap(grow(bm, long(C) * OC), C, OC) = CMatMap(w, OC, C).transpose();
      matmul_bt(grow(prod, long(N) * C), dout, bm.data(), nullptr, N, OC, C);
      MatMap(dinp, N, C) += CMatMap(prod.data(), N, C);
    }
    if (dw) {  // dw += dY^T (OC,N) * X (N,C) = dY^T * (X^T)^T
      MatMap(grow(a, long(OC) * N), OC, N) = dY.transpose();
      MatMap(grow(bm, long(C) * N), C, N) = CMatMap(inp, N, C).transpose();
      matmul_bt(grow(prod, long(OC) * C), a.data(), bm.data(), nullptr, OC, N, C);
      MatMap(dw, OC, C) += CMatMap(prod.data(), OC, C);
    }
    if (db) Eigen::Map<Eigen::RowVectorXf>(db, OC) += dY.colwise().sum();
    return;
  }
  if (dinp) MatMap(dinp, N, C).noalias() += dY * CMatMap(w, OC, C);
  if (dw) MatMap(dw, OC, C).noalias() += dY.transpose() * CMatMap(inp, N, C);
  if (db) Eigen::Map<Eigen::RowVectorXf>(db, OC) += dY.colwise().sum();
}

}  // namespace upperface::nn
