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

// The post-norm block's tail in one pass, for training: r (N,C) = a + o, out = LayerNorm(r) with
// its mean and rstd (N) saved. out may alias a or o; r may not. In registers on AVX-512 for C of
// 32, 64, 128 or 256; otherwise as residual_forward then layernorm_forward.
void residual_layernorm_forward(float* out, float* r, const float* a, const float* o, const float* g,
                                const float* b, int N, int C, float* mean, float* rstd);

// Its backward: dy (N,C) holds dL/d(out) and is replaced by dL/dr (WRITTEN, not added: the residual
// carries it to a unchanged); dsub (N,C) receives dL/dr * keep (keep null: dL/dr), the gradient of o
// through a dropout mask. ADDS into dg, db (C). r, mean, rstd from the forward.
void residual_layernorm_backward(float* dy, float* dsub, const float* keep, float* dg, float* db,
                                 const float* r, const float* g, const float* mean, const float* rstd, int N,
                                 int C);

}  // namespace upperface::nn
