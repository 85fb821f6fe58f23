// Linear layer (PyTorch nn.Linear layout): out = inp * W^T + b.
#pragma once

namespace upperface::nn {

// Up to this many rows the unpacked dot-product kernel beats a packed GEMM even without AVX2.
inline constexpr int kLinearKernelMaxRows = 8;

// out (N,OC) = inp (N,C) * w (OC,C)^T + b (OC); b may be null. `out` must not alias `inp`.
void linear_forward(float* out, const float* inp, const float* w, const float* b, int N, int C, int OC);

// Backward of linear_forward; ADDS into its outputs (callers zero them once per step), a null pointer
// skips that gradient: dinp (N,C) += dout (N,OC) * w; dw (OC,C) += dout^T * inp; db (OC) += sum_n dout.
void linear_backward(float* dinp, float* dw, float* db, const float* dout, const float* inp, const float* w,
                     int N, int C, int OC);

}  // namespace upperface::nn
