// Token embedding lookup (nn.Embedding) scaled by a constant, and the sinusoidal position encoding.
#pragma once
#include <cstdint>

namespace upperface::nn {

// out (N,d) = table[tokens[n]] * scale; table (V,d). Tokens are checked against V (throws Error).
void embedding_forward(float* out, const int32_t* tokens, const float* table, int N, int V, int d,
                       float scale);
// dtable (V,d) += scale * dout[n] at row tokens[n] (tokens already checked by the forward).
void embedding_backward(float* dtable, const float* dout, const int32_t* tokens, int N, int d, float scale);

// out (N,d) += PE(pos[n]): PE[2i] = sin(p / 10000^(2i/d)), PE[2i+1] = cos(p / 10000^(2i/d)).
// Its backward is the identity (positions are inputs, not parameters): dout passes through unchanged.
void add_positional_encoding(float* out, const float* pos, int N, int d);

}  // namespace upperface::nn
