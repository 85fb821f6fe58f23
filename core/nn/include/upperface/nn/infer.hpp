// Inference kernels of decoding and of the teacher-forced forward: the residual add fused with
// LayerNorm, and the attention of all frames at once through the register-blocked GEMM.
//
//   nn::add_layernorm(x, o, g, b, T, d);                    // x (T,d) = LN(x + o)
//   nn::attention_frames(out, d, q, 3 * d, k, 3 * d, v, 3 * d, T, T, d, H, scale, true, nullptr, buf);
#pragma once
#include <vector>

namespace upperface::nn {

// x (N, C) = LayerNorm(x + o) with gain g and bias b (C), eps as layernorm_forward's; in registers
// on AVX-512 for C of 32, 64, 128 or 256, otherwise residual_forward then layernorm_forward.
void add_layernorm(float* x, const float* o, const float* g, const float* b, int N, int C);

// Attention of N queries q (N, ldq) over M keys k (M, ldk) and values v (M, ldv), all H heads of
// d / H columns, head by head through gemm_nn: S = scale * Q_h K_h^T, a softmax over each row's
// visible keys (causal: key j <= query i; key_mask[j] > 0.5 when not null), out_h = P V_h into out
// (N, ldo). A query that sees no key gets zeros. scratch grows as needed. Returns false, touching
// nothing, where the GEMM does not run (no AVX-512, or the kernels limited below it).
bool attention_frames(float* out, int ldo, const float* q, int ldq, const float* k, int ldk, const float* v,
                      int ldv, int N, int M, int d, int H, float scale, bool causal, const float* key_mask,
                      std::vector<float>& scratch);

}  // namespace upperface::nn
