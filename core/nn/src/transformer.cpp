// Post-norm transformer encoder and decoder layers composed from the nn layers: eval forwards, and the
// batched training forwards with dropout beside their backwards.
#include "upperface/nn/transformer.hpp"

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "upperface/nn/activation.hpp"
#include "upperface/nn/attention.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layernorm.hpp"
#include "upperface/nn/layers.hpp"
#include "upperface/nn/linear.hpp"

namespace upperface::nn {

namespace {
using Buf = std::vector<float>;
using std::size_t;

// x = LN(x + OutProj(Attention(x Wq, kv))) where kv (M, 2d) holds keys then values per row.
void attention_block(float* x, int N, const float* kv, int M, const float* key_mask, bool causal,
                     const AttentionW& w, const LayerNormW& norm, const LayerDims& dims) {
  const int d = dims.d;
  Buf q(static_cast<size_t>(N) * d), a(q.size()), o(q.size());
  linear_forward(q.data(), x, w.in_w, w.in_b, N, d, d);
  attention_forward(a.data(), q.data(), d, kv, 2 * d, kv + d, 2 * d, N, M, d, dims.heads, key_mask, causal);
  linear_forward(o.data(), a.data(), w.out_w, w.out_b, N, d, d);
  residual_forward(x, x, o.data(), static_cast<long>(N) * d);
  layernorm_forward(x, x, norm.g, norm.b, N, d);
}

void self_attention_block(float* x, int N, const float* key_mask, bool causal, const AttentionW& w,
                          const LayerNormW& norm, const LayerDims& dims) {
  const int d = dims.d;
  Buf qkv(static_cast<size_t>(N) * 3 * d), a(static_cast<size_t>(N) * d), o(a.size());
  linear_forward(qkv.data(), x, w.in_w, w.in_b, N, d, 3 * d);
  attention_forward(a.data(), qkv.data(), 3 * d, qkv.data() + d, 3 * d, qkv.data() + 2 * d, 3 * d, N, N, d,
                    dims.heads, key_mask, causal);
  linear_forward(o.data(), a.data(), w.out_w, w.out_b, N, d, d);
  residual_forward(x, x, o.data(), static_cast<long>(N) * d);
  layernorm_forward(x, x, norm.g, norm.b, N, d);
}
}  // namespace

void ffn_block_forward(float* x, int N, const LinearW& l1, const LinearW& l2, const LayerNormW& norm,
                       const LayerDims& dims, float* hidden, float* tmp) {
  linear_forward(hidden, x, l1.w, l1.b, N, dims.d, dims.d_ff);
  relu_forward(hidden, static_cast<long>(N) * dims.d_ff);
  linear_forward(tmp, hidden, l2.w, l2.b, N, dims.d_ff, dims.d);
  residual_forward(x, x, tmp, static_cast<long>(N) * dims.d);
  layernorm_forward(x, x, norm.g, norm.b, N, dims.d);
}

void cross_kv_forward(float* kv, const float* mem, int M, const AttentionW& w, int d) {
  linear_forward(kv, mem, w.in_w + static_cast<long>(d) * d, w.in_b + d, M, d, 2 * d);
}

void encoder_layer_forward(float* x, int N, const float* key_mask, const EncoderLayerW& w,
                           const LayerDims& dims) {
  self_attention_block(x, N, key_mask, false, w.self_attn, w.norm1, dims);
  Buf hidden(static_cast<size_t>(N) * dims.d_ff), tmp(static_cast<size_t>(N) * dims.d);
  ffn_block_forward(x, N, w.linear1, w.linear2, w.norm2, dims, hidden.data(), tmp.data());
}

void decoder_layer_forward(float* x, int N, const float* self_mask, bool causal, const float* mem, int M,
                           const float* mem_mask, const DecoderLayerW& w, const LayerDims& dims) {
  self_attention_block(x, N, self_mask, causal, w.self_attn, w.norm1, dims);
  Buf kv(static_cast<size_t>(M) * 2 * dims.d);
  cross_kv_forward(kv.data(), mem, M, w.cross_attn, dims.d);
  attention_block(x, N, kv.data(), M, mem_mask, false, w.cross_attn, w.norm2, dims);
  Buf hidden(static_cast<size_t>(N) * dims.d_ff), tmp(static_cast<size_t>(N) * dims.d);
  ffn_block_forward(x, N, w.linear1, w.linear2, w.norm3, dims, hidden.data(), tmp.data());
}

// [SECTION] training forwards and backwards

namespace {
// Per-thread scratch that only grows (fresh large buffers per block would cost page faults and zeroing).
struct Scratch {
  Buf o, dout, da, dq, dkv;
};
Scratch& scratch() {
  thread_local Scratch s;
  return s;
}
float* grow(Buf& v, long n) {
  if (long(v.size()) < n) v.resize(size_t(n));
  return v.data();
}
// linear_backward with dinp (N,C) WRITTEN rather than added to: the GEMM overwrites it, where the
// adding form would first need it zeroed.
void linear_backward_set(float* dinp, float* dw, float* db, const float* dout, const float* inp,
                         const float* w, int N, int C, int OC) {
  if (gemm_nn(dinp, C, dout, OC, w, C, N, C, OC, false)) {
    linear_backward(nullptr, dw, db, dout, inp, w, N, C, OC);
    return;
  }
  std::fill(dinp, dinp + long(N) * C, 0.f);
  linear_backward(dinp, dw, db, dout, inp, w, N, C, OC);
}

void dropout_inplace(float* x, std::vector<float>& keep, long n, const Dropout& drop) {
  if (!drop.on()) {
    keep.clear();
    return;
  }
  keep.resize(size_t(n));
  dropout_forward(x, keep.data(), x, size_t(n), drop.p, *drop.rng);
}

// The tail every block shares: o = dropout(o); r = in + o; x = LN(r).
void residual_norm_forward(float* x, float* o, BlockCache& c, const LayerNormW& norm, long R, int d,
                           const Dropout& drop) {
  dropout_inplace(o, c.keep, R * d, drop);
  c.r.resize(size_t(R * d));
  c.mean.resize(size_t(R));
  c.rstd.resize(size_t(R));
  residual_layernorm_forward(x, c.r.data(), c.in.data(), o, norm.g, norm.b, int(R), d, c.mean.data(),
                             c.rstd.data());
}

// Backward of that tail: dx holds dL/dy; returns do (R,d) in `dout` and leaves dL/d(in) from the residual
// path in dx.
void residual_norm_backward(float* dx, Buf& dout, const BlockCache& c, const LayerNormW& g,
                            const LayerNormW& w, long R, int d) {
  residual_layernorm_backward(dx, grow(dout, R * d), c.keep.empty() ? nullptr : c.keep.data(), g.g, g.b,
                              c.r.data(), w.g, c.mean.data(), c.rstd.data(), int(R), d);
}

void self_block_train(float* x, int B, int N, const float* mask, bool causal, const AttentionW& w,
                      const LayerNormW& norm, const LayerDims& dims, BlockCache& c, const Dropout& drop) {
  const int d = dims.d, H = dims.heads;
  const long R = long(B) * N;
  c.in.assign(x, x + R * d);
  c.causal = causal;
  c.proj.resize(size_t(R * 3 * d));
  linear_forward(c.proj.data(), x, w.in_w, w.in_b, int(R), d, 3 * d);
  c.probs.resize(size_t(long(B) * H * N * N));
  c.a.resize(size_t(R * d));
  for (int b = 0; b < B; ++b) {
    const float* qkv = c.proj.data() + long(b) * N * 3 * d;
    attention_forward(c.a.data() + long(b) * N * d, qkv, 3 * d, qkv + d, 3 * d, qkv + 2 * d, 3 * d, N, N, d,
                      H, mask ? mask + long(b) * N : nullptr, causal, c.probs.data() + long(b) * H * N * N);
  }
  float* o = grow(scratch().o, R * d);
  linear_forward(o, c.a.data(), w.out_w, w.out_b, int(R), d, d);
  residual_norm_forward(x, o, c, norm, R, d, drop);
}

void self_block_backward(float* dx, const AttentionW& g, const AttentionW& w, const LayerNormW& gn,
                         const LayerNormW& wn, const LayerDims& dims, const BlockCache& c, int B, int N) {
  const int d = dims.d, H = dims.heads;
  const long R = long(B) * N;
  Scratch& s = scratch();
  residual_norm_backward(dx, s.dout, c, gn, wn, R, d);
  float* da = grow(s.da, R * d);
  float* dqkv = grow(s.dq, R * 3 * d);
  linear_backward_set(da, g.out_w, g.out_b, s.dout.data(), c.a.data(), w.out_w, int(R), d, d);
  for (int b = 0; b < B; ++b) {
    const long o3 = long(b) * N * 3 * d;
    attention_backward(dqkv + o3, dqkv + o3 + d, dqkv + o3 + 2 * d, da + long(b) * N * d, c.proj.data() + o3,
                       3 * d, c.proj.data() + o3 + d, 3 * d, c.proj.data() + o3 + 2 * d, 3 * d,
                       c.probs.data() + long(b) * H * N * N, N, N, d, H, nullptr, c.causal, false);
  }
  linear_backward(dx, g.in_w, g.in_b, dqkv, c.in.data(), w.in_w, int(R), d, 3 * d);
}

void cross_block_train(float* x, int B, int N, const float* mem, int M, const float* mem_mask,
                       const AttentionW& w, const LayerNormW& norm, const LayerDims& dims, BlockCache& c,
                       const Dropout& drop) {
  const int d = dims.d, H = dims.heads;
  const long R = long(B) * N;
  c.in.assign(x, x + R * d);
  c.proj.resize(size_t(R * d));
  linear_forward(c.proj.data(), x, w.in_w, w.in_b, int(R), d, d);
  c.kv.resize(size_t(long(B) * M * 2 * d));
  cross_kv_forward(c.kv.data(), mem, B * M, w, d);
  c.probs.resize(size_t(long(B) * H * N * M));
  c.a.resize(size_t(R * d));
  for (int b = 0; b < B; ++b) {
    const float* kv = c.kv.data() + long(b) * M * 2 * d;
    attention_forward(c.a.data() + long(b) * N * d, c.proj.data() + long(b) * N * d, d, kv, 2 * d, kv + d,
                      2 * d, N, M, d, H, mem_mask ? mem_mask + long(b) * M : nullptr, false,
                      c.probs.data() + long(b) * H * N * M);
  }
  float* o = grow(scratch().o, R * d);
  linear_forward(o, c.a.data(), w.out_w, w.out_b, int(R), d, d);
  residual_norm_forward(x, o, c, norm, R, d, drop);
}

void cross_block_backward(float* dx, float* dmem, const float* mem, int M, const AttentionW& g,
                          const AttentionW& w, const LayerNormW& gn, const LayerNormW& wn,
                          const LayerDims& dims, const BlockCache& c, int B, int N) {
  const int d = dims.d, H = dims.heads;
  const long R = long(B) * N;
  Scratch& s = scratch();
  residual_norm_backward(dx, s.dout, c, gn, wn, R, d);
  float* da = grow(s.da, R * d);
  float* dq = grow(s.dq, R * d);
  float* dkv = grow(s.dkv, long(B) * M * 2 * d);
  linear_backward_set(da, g.out_w, g.out_b, s.dout.data(), c.a.data(), w.out_w, int(R), d, d);
  for (int b = 0; b < B; ++b) {
    const long okv = long(b) * M * 2 * d;
    attention_backward(dq + long(b) * N * d, dkv + okv, dkv + okv + d, da + long(b) * N * d,
                       c.proj.data() + long(b) * N * d, d, c.kv.data() + okv, 2 * d, c.kv.data() + okv + d,
                       2 * d, c.probs.data() + long(b) * H * N * M, N, M, d, H,
                       c.dprobs.empty() ? nullptr : c.dprobs.data() + long(b) * H * N * M, false, false);
  }
  linear_backward(dx, g.in_w, g.in_b, dq, c.in.data(), w.in_w, int(R), d, d);
  const long dd = long(d) * d;
  linear_backward(dmem, g.in_w + dd, g.in_b + d, dkv, mem, w.in_w + dd, B * M, d, 2 * d);
}

void ffn_block_train(float* x, long R, const LinearW& l1, const LinearW& l2, const LayerNormW& norm,
                     const LayerDims& dims, BlockCache& c, const Dropout& drop) {
  const int d = dims.d, F = dims.d_ff;
  c.in.assign(x, x + R * d);
  c.proj.resize(size_t(R * F));
  linear_forward(c.proj.data(), x, l1.w, l1.b, int(R), d, F);
  relu_forward(c.proj.data(), R * F);
  const float* hidden = c.proj.data();
  if (drop.on()) {
    c.a.resize(c.proj.size());
    c.keep_h.resize(c.proj.size());
    dropout_forward(c.a.data(), c.keep_h.data(), c.proj.data(), c.proj.size(), drop.p, *drop.rng);
    hidden = c.a.data();
  } else {
    c.a.clear();
    c.keep_h.clear();
  }
  float* o = grow(scratch().o, R * d);
  linear_forward(o, hidden, l2.w, l2.b, int(R), F, d);
  residual_norm_forward(x, o, c, norm, R, d, drop);
}

void ffn_block_backward(float* dx, const LinearW& g1, const LinearW& g2, const LinearW& l1, const LinearW& l2,
                        const LayerNormW& gn, const LayerNormW& wn, const LayerDims& dims,
                        const BlockCache& c, long R) {
  const int d = dims.d, F = dims.d_ff;
  Scratch& s = scratch();
  residual_norm_backward(dx, s.dout, c, gn, wn, R, d);
  const float* hidden = c.keep_h.empty() ? c.proj.data() : c.a.data();
  float* dh = grow(s.da, R * F);
  linear_backward_set(dh, g2.w, g2.b, s.dout.data(), hidden, l2.w, int(R), F, d);
  relu_dropout_backward(dh, c.proj.data(), c.keep_h.empty() ? nullptr : c.keep_h.data(), R * F);
  linear_backward(dx, g1.w, g1.b, dh, c.in.data(), l1.w, int(R), d, F);
}
}  // namespace

void encoder_layer_forward_train(float* x, int B, int N, const float* key_mask, const EncoderLayerW& w,
                                 const LayerDims& dims, EncoderLayerCache& cache, const Dropout& drop) {
  self_block_train(x, B, N, key_mask, false, w.self_attn, w.norm1, dims, cache.self, drop);
  ffn_block_train(x, long(B) * N, w.linear1, w.linear2, w.norm2, dims, cache.ffn, drop);
}

void encoder_layer_backward(float* dx, const EncoderLayerW& g, const EncoderLayerW& w, const LayerDims& dims,
                            const EncoderLayerCache& cache, int B, int N) {
  ffn_block_backward(dx, g.linear1, g.linear2, w.linear1, w.linear2, g.norm2, w.norm2, dims, cache.ffn,
                     long(B) * N);
  self_block_backward(dx, g.self_attn, w.self_attn, g.norm1, w.norm1, dims, cache.self, B, N);
}

void decoder_layer_forward_train(float* x, int B, int N, const float* self_mask, bool causal,
                                 const float* mem, int M, const float* mem_mask, const DecoderLayerW& w,
                                 const LayerDims& dims, DecoderLayerCache& cache, const Dropout& drop) {
  self_block_train(x, B, N, self_mask, causal, w.self_attn, w.norm1, dims, cache.self, drop);
  cross_block_train(x, B, N, mem, M, mem_mask, w.cross_attn, w.norm2, dims, cache.cross, drop);
  ffn_block_train(x, long(B) * N, w.linear1, w.linear2, w.norm3, dims, cache.ffn, drop);
}

void decoder_layer_backward(float* dx, float* dmem, const float* mem, int M, const DecoderLayerW& g,
                            const DecoderLayerW& w, const LayerDims& dims, const DecoderLayerCache& cache,
                            int B, int N) {
  ffn_block_backward(dx, g.linear1, g.linear2, w.linear1, w.linear2, g.norm3, w.norm3, dims, cache.ffn,
                     long(B) * N);
  cross_block_backward(dx, dmem, mem, M, g.cross_attn, w.cross_attn, g.norm2, w.norm2, dims, cache.cross, B,
                       N);
  self_block_backward(dx, g.self_attn, w.self_attn, g.norm1, w.norm1, dims, cache.self, B, N);
}

}  // namespace upperface::nn
