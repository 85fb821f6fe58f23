// Post-norm transformer layers (PyTorch nn.TransformerEncoderLayer / nn.TransformerDecoderLayer with
// batch_first=True, norm_first=False, activation="relu") over plain buffers: the eval-mode forwards that
// inference uses, and training forwards over B padded sequences at once that keep their activations,
// with dropout, beside their backwards.
#pragma once
#include <vector>

namespace upperface {
class Rng;  // upperface/base/rng.hpp
}

namespace upperface::nn {

// Views into the model's one parameter buffer (PyTorch layouts).
struct LinearW {
  float* w = nullptr;  // (out, in)
  float* b = nullptr;  // (out)
};
struct LayerNormW {
  float* g = nullptr;  // (d)
  float* b = nullptr;  // (d)
};
struct AttentionW {
  float* in_w = nullptr;   // (3d, d): rows q, k, v stacked
  float* in_b = nullptr;   // (3d)
  float* out_w = nullptr;  // (d, d)
  float* out_b = nullptr;  // (d)
};
struct EncoderLayerW {
  AttentionW self_attn;
  LinearW linear1, linear2;  // (d_ff, d), (d, d_ff)
  LayerNormW norm1, norm2;
};
struct DecoderLayerW {
  AttentionW self_attn, cross_attn;  // cross_attn is PyTorch's `multihead_attn`
  LinearW linear1, linear2;
  LayerNormW norm1, norm2, norm3;
};
struct LayerDims {
  int d = 64, heads = 4, d_ff = 400;
};

// x (N,d), in place: x = LN1(x + SelfAttn(x)); x = LN2(x + FFN(x)). key_mask (N) or null.
void encoder_layer_forward(float* x, int N, const float* key_mask, const EncoderLayerW& w,
                           const LayerDims& dims);

// x (N,d), in place: x = LN1(x + SelfAttn(x)); x = LN2(x + CrossAttn(x, mem)); x = LN3(x + FFN(x)).
// self_mask (N) or null; causal masks future frames; mem (M,d) with mem_mask (M).
void decoder_layer_forward(float* x, int N, const float* self_mask, bool causal, const float* mem, int M,
                           const float* mem_mask, const DecoderLayerW& w, const LayerDims& dims);

// kv (M, 2d) = mem (M,d) projected by the k and v rows of attention w's in_proj: the cross-attention
// keys and values, which a decoder computes once per memory and reuses at every step.
void cross_kv_forward(float* kv, const float* mem, int M, const AttentionW& w, int d);

// x (N,d), in place: x = LN(x + FFN(x)), FFN = linear2(relu(linear1(x))). hidden (N, d_ff) scratch.
void ffn_block_forward(float* x, int N, const LinearW& l1, const LinearW& l2, const LayerNormW& norm,
                       const LayerDims& dims, float* hidden, float* tmp);

// ---- training ----

// Inverted dropout with probability p drawn from rng; off when rng is null or p is 0. Where PyTorch's
// layers apply it: on each attention block's output before its residual, on the FFN's hidden units after
// the ReLU, and on the FFN's output before its residual (not on the attention weights).
struct Dropout {
  Rng* rng = nullptr;
  double p = 0.0;
  bool on() const { return rng && p > 0.0; }
};

// One post-norm block's activations over R = B*N rows, kept for its backward.
struct BlockCache {
  std::vector<float> in;          // (R, d) the block's input (its residual)
  std::vector<float> proj;        // self: qkv (R, 3d); cross: q (R, d); FFN: hidden after ReLU (R, d_ff)
  std::vector<float> kv;          // cross: the memory's keys and values (B*M, 2d)
  std::vector<float> probs;       // attention: softmax weights (B, H, N, M)
  std::vector<float> dprobs;      // cross-attention: a loss's gradient on probs (empty: none)
  std::vector<float> a;           // attention: concatenated heads (R, d); FFN: hidden after dropout
  std::vector<float> keep_h;      // FFN: the hidden units' dropout mask (empty: none)
  std::vector<float> keep;        // dropout mask of the sublayer output (empty: none)
  std::vector<float> r;           // (R, d) residual sum, the LayerNorm's input
  std::vector<float> mean, rstd;  // (R) LayerNorm statistics
  bool causal = false;            // self-attention: query i saw keys j <= i only
};
struct EncoderLayerCache {
  BlockCache self, ffn;
};
struct DecoderLayerCache {
  BlockCache self, cross, ffn;
};

// x (B*N, d), in place, B sequences of N rows: the forward of encoder_layer_forward per sequence.
// key_mask (B*N) or null. Gradients have the weights' layout: `g` views the gradient buffer.
void encoder_layer_forward_train(float* x, int B, int N, const float* key_mask, const EncoderLayerW& w,
                                 const LayerDims& dims, EncoderLayerCache& cache, const Dropout& drop);
// dx (B*N, d): on entry dL/d(output), on return dL/d(input). ADDS into g.
void encoder_layer_backward(float* dx, const EncoderLayerW& g, const EncoderLayerW& w, const LayerDims& dims,
                            const EncoderLayerCache& cache, int B, int N);

// x (B*N, d), in place; mem (B*M, d) with mem_mask (B*M): sequence b attends to memory rows b*M...
void decoder_layer_forward_train(float* x, int B, int N, const float* self_mask, bool causal,
                                 const float* mem, int M, const float* mem_mask, const DecoderLayerW& w,
                                 const LayerDims& dims, DecoderLayerCache& cache, const Dropout& drop);
// As encoder_layer_backward; dmem (B*M, d) += the gradient reaching the memory.
void decoder_layer_backward(float* dx, float* dmem, const float* mem, int M, const DecoderLayerW& g,
                            const DecoderLayerW& w, const LayerDims& dims, const DecoderLayerCache& cache,
                            int B, int N);

}  // namespace upperface::nn
