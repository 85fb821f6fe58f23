// ReLU forward and backward, and the residual sum.
#include "upperface/nn/activation.hpp"

namespace upperface::nn {

void relu_forward(float* x, long n) {
  for (long i = 0; i < n; ++i) x[i] = x[i] > 0.f ? x[i] : 0.f;
}

void relu_backward(float* dx, const float* dout, const float* y, long n) {
  for (long i = 0; i < n; ++i) dx[i] += y[i] > 0.f ? dout[i] : 0.f;
}

void residual_forward(float* out, const float* a, const float* b, long n) {
  for (long i = 0; i < n; ++i) out[i] = a[i] + b[i];
}

}  // namespace upperface::nn
