// ReLU forward and backward, and the residual sum.
#include "upperface/nn/activation.hpp"

#include <bit>
#include <cstdint>

namespace upperface::nn {

void relu_forward(float* x, long n) {
  for (long i = 0; i < n; ++i) x[i] = x[i] > 0.f ? x[i] : 0.f;
}

void relu_backward(float* dx, const float* dout, const float* y, long n) {
  // dout where y > 0, +0 elsewhere, as a bit mask: the loop vectorises instead of branching.
  for (long i = 0; i < n; ++i)
    dx[i] += std::bit_cast<float>(std::bit_cast<uint32_t>(dout[i]) & uint32_t(-int32_t(y[i] > 0.f)));
}

void residual_forward(float* out, const float* a, const float* b, long n) {
  for (long i = 0; i < n; ++i) out[i] = a[i] + b[i];
}

}  // namespace upperface::nn
