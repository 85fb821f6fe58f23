// Element-wise pieces: ReLU and the residual sum. (Dropout is dropout_forward/backward in
// upperface/nn/layers.hpp; the residual's backward is the identity on both inputs.)
#pragma once

namespace upperface::nn {

// x (n) = max(x, 0), in place.
void relu_forward(float* x, long n);
// dx (n) += dout where the ReLU's OUTPUT y > 0 (y = relu(x) tells the sign, so in-place forwards work).
void relu_backward(float* dx, const float* dout, const float* y, long n);
// Back through dropout then the ReLU (training's FFN hidden units), in place: g (n) = g * keep where
// the ReLU's output y > 0, +0 elsewhere (keep null: no dropout). AVX-512 when available.
void relu_dropout_backward(float* g, const float* y, const float* keep, long n);
// out (n) = a + b; out may alias a.
void residual_forward(float* out, const float* a, const float* b, long n);

}  // namespace upperface::nn
