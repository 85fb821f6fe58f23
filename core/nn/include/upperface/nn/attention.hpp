// Multi-head scaled dot-product attention on projected q, k, v (PyTorch nn.MultiheadAttention's core).
#pragma once

namespace upperface::nn {

// q (N, ldq) holds the N queries in its first d columns, k and v (M, ldk / ldv) the M keys and
// values; head h uses columns [h*d/H, (h+1)*d/H). Scores are scaled by 1/sqrt(d/H).
// key_mask (M): key j is attended only where key_mask[j] > 0.5 (null: all keys).
// causal: query i sees keys j <= i (query i is at the same time step as key i).
// out (N, d) gets the concatenated heads. probs (H, N, M), when non-null, receives the softmax
// weights for the backward pass. A query that sees no key gets zeros.
void attention_forward(float* out, const float* q, int ldq, const float* k, int ldk, const float* v, int ldv,
                       int N, int M, int d, int H, const float* key_mask, bool causal,
                       float* probs = nullptr);

// Backward of attention_forward from its probs (H,N,M). ADDS into dq, dk, dv, laid out as q, k, v (with
// the same strides, so one (N, 3d) buffer can take the gradient of a stacked qkv), or with
// accumulate false WRITES them (their first d columns; no zeroing needed). dout (N,d).
// dprobs (H,N,M), when non-null, is a gradient on the softmax weights themselves from a loss on them
// (guided attention), added to the one that comes through dout. causal: the forward was causal, so
// that the products skip the keys a query does not see (the result is the same either way).
void attention_backward(float* dq, float* dk, float* dv, const float* dout, const float* q, int ldq,
                        const float* k, int ldk, const float* v, int ldv, const float* probs, int N, int M,
                        int d, int H, const float* dprobs = nullptr, bool causal = false,
                        bool accumulate = true);

// One query against the first M keys (a decoding step): q (d), k/v rows of stride ldk / ldv.
// scratch holds M floats.
void attention_step(float* out, const float* q, const float* k, int ldk, const float* v, int ldv, int M,
                    int d, int H, const float* key_mask, float* scratch);

}  // namespace upperface::nn
