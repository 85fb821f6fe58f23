// Layer normalisation over the last dimension (PyTorch nn.LayerNorm, biased variance).
#pragma once

namespace upperface::nn {

inline constexpr float kLayerNormEps = 1e-5f;

// out (N,C) = (inp - mean) * rstd * g + b per row; `out` may alias `inp`.
// mean, rstd (N) are saved for the backward pass when non-null.
void layernorm_forward(float* out, const float* inp, const float* g, const float* b, int N, int C,
                       float* mean = nullptr, float* rstd = nullptr);

// Backward from the forward's saved mean, rstd (N) and its input inp (N,C) (so not an in-place forward's
// overwritten buffer). ADDS: dinp (N,C), dg (C), db (C); dinp may be null.
void layernorm_backward(float* dinp, float* dg, float* db, const float* dout, const float* inp,
                        const float* g, const float* mean, const float* rstd, int N, int C);

}  // namespace upperface::nn
