// The teacher-forced forward pass: F0 encoder, encoder, CMAM, nine channel decoders, AU/R decoder.
#include <algorithm>
#include <cmath>
#include <vector>

#include "decode_pack.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/attention.hpp"
#include "upperface/nn/conv1d.hpp"
#include "upperface/nn/embedding.hpp"
#include "upperface/nn/infer.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layernorm.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/packed.hpp"
#include "upperface/nn/transformer.hpp"

namespace upperface {

using nn::RowMat;

namespace {
// Per word: three masked "same" convolutions with ReLU, the mean over real frames. Out (W, 64).
// Only the frames whose mask is nonzero matter (the next convolution's input is multiplied by the mask,
// and the mean weights each frame by it), so each layer computes the outputs at those frames alone, from
// their gathered im2col rows; the others stay zero.
RowMat f0_encoder_forward(const ModelWeights& w, const IpuInputs& in, bool zero_f0) {
  const int W = in.words(), L = int(in.f0.cols()), F = kF0Filters;
  const long rows = long(W) * L;
  std::vector<long> live;  // rows wd * L + i with f0_mask(wd, i) != 0
  for (int wd = 0; wd < W; ++wd)
    for (int i = 0; i < L; ++i)
      if (in.f0_mask(wd, i) != 0.f) live.push_back(long(wd) * L + i);
  const long n = long(live.size());
  // Layer 0 input: (W*L, 1) masked F0.
  RowMat x(rows, 1), h(std::max(n, 1L), F), cols(std::max(n, 1L), 3 * F);
  for (int wd = 0; wd < W; ++wd)
    for (int i = 0; i < L; ++i) x(long(wd) * L + i, 0) = zero_f0 ? 0.f : in.f0(wd, i) * in.f0_mask(wd, i);
  int ic = 1;
  for (int layer = 0; layer < 3; ++layer) {
    for (long k = 0; k < n; ++k) {  // im2col rows (input e at tap t in column e * 3 + t), within the word
      const long r = live[size_t(k)];
      const int i = int(r % L);
      float* c = cols.data() + k * 3 * ic;
      for (int t = 0; t < 3; ++t) {
        const int src = i + t - 1;
        if (src < 0 || src >= L) {
          for (int e = 0; e < ic; ++e) c[e * 3 + t] = 0.f;
        } else {
          const float* xs = x.data() + (r + t - 1) * ic;
          for (int e = 0; e < ic; ++e) c[e * 3 + t] = xs[e];
        }
      }
    }
    if (n > 0) {
      nn::linear_forward(h.data(), cols.data(), w.f0_conv[size_t(layer)].w, w.f0_conv[size_t(layer)].b, int(n),
                         ic * 3, F);
      nn::relu_forward(h.data(), n * F);
    }
    RowMat next = RowMat::Zero(rows, F);
    for (long k = 0; k < n; ++k) {  // the next conv's input is multiplied by the mask
      const long r = live[size_t(k)];
      next.row(r) = layer < 2 ? RowMat(h.row(k) * in.f0_mask(int(r / L), int(r % L))) : RowMat(h.row(k));
    }
    x = std::move(next);
    ic = F;
  }
  RowMat out = RowMat::Zero(W, F);
  for (int wd = 0; wd < W; ++wd) {
    float m = 0.f;
    for (int i = 0; i < L; ++i) {
      const float mk = in.f0_mask(wd, i);
      if (mk != 0.f) out.row(wd) += mk * x.row(long(wd) * L + i);
      m += mk;
    }
    out.row(wd) /= std::max(m, 1.0f);  // padding words have no frame: keep them finite
  }
  return out;
}

// Buffers of one packed decoder layer over T rows.
struct LayerBuffers {
  std::vector<float> qkv, kb, a, o, hidden, kv, scratch;
  void size(int T, int W, int d, int H, int F) {
    const int T16 = (std::max(T, W) + 15) / 16 * 16;
    qkv.resize(size_t(T) * 3 * d);
    kb.resize(size_t(T16) * d);  // blocked keys: the self-attention's, then the cross-attention's
    a.resize(size_t(T) * d);
    o.resize(size_t(T) * d);
    hidden.resize(size_t(T) * F);
    kv.resize(size_t(W) * 2 * d);
    scratch.resize(size_t(H) * size_t(std::max(T, W)) + 16);
  }
};

// nn::decoder_layer_forward (causal self-attention, cross-attention to mem (W, d) with its mask, FFN)
// on x (T, d) in place, with the packed weights of a decoding step: the projections as packed
// products over all T rows; each attention of all T queries through the GEMM (nn::attention_frames),
// or, where that does not run, query by query over keys copied once into blocks of 16.
void decoder_layer_forward_packed(float* x, int T, const float* mem, int W, const float* mem_mask,
                                  const nn::DecoderLayerW& lw, const DecoderLayerPack& pk,
                                  const nn::LayerDims& dims, LayerBuffers& b) {
  const int d = dims.d, H = dims.heads, dh = d / H, F = pk.ff1.OC;
  const float scale = 1.0f / std::sqrt(float(dh));
  const long blk = 16L * d;
  auto add_norm = [&](const nn::LayerNormW& n) { nn::add_layernorm(x, b.o.data(), n.g, n.b, T, d); };
  nn::packed_linear_forward(b.qkv.data(), 3 * d, x, d, T, pk.qkv);
  const float* q = b.qkv.data();
  if (!nn::attention_frames(b.a.data(), d, q, 3 * d, q + d, 3 * d, q + 2 * d, 3 * d, T, T, d, H, scale, true,
                            nullptr, b.scratch)) {
    nn::block_keys(b.kb.data(), blk, q + d, 3 * d, T, d);
    for (int i = 0; i < T; ++i)
      nn::attend_heads_blocked(b.a.data() + long(i) * d, b.scratch.data(), q + long(i) * 3 * d, b.kb.data(),
                               blk, q + 2 * d, 3 * d, i + 1, d, H, scale);
  }
  nn::packed_linear_forward(b.o.data(), d, b.a.data(), d, T, pk.self_out);
  add_norm(lw.norm1);
  nn::packed_linear_forward(b.kv.data(), 2 * d, mem, d, W, pk.cross_kv);
  nn::packed_linear_forward(b.qkv.data(), d, x, d, T, pk.cross_q);
  if (!nn::attention_frames(b.a.data(), d, q, d, b.kv.data(), 2 * d, b.kv.data() + d, 2 * d, T, W, d, H,
                            scale, false, mem_mask, b.scratch)) {
    nn::block_keys(b.kb.data(), blk, b.kv.data(), 2 * d, W, d);  // the buffer again: self-attention is done
    for (int i = 0; i < T; ++i)
      nn::attend_heads_blocked(b.a.data() + long(i) * d, b.scratch.data(), q + long(i) * d, b.kb.data(), blk,
                               b.kv.data() + d, 2 * d, W, d, H, scale, mem_mask);
  }
  nn::packed_linear_forward(b.o.data(), d, b.a.data(), d, T, pk.cross_out);
  add_norm(lw.norm2);
  nn::packed_linear_forward(b.hidden.data(), F, x, d, T, pk.ff1, true);
  nn::packed_linear_forward(b.o.data(), d, b.hidden.data(), F, T, pk.ff2);
  add_norm(lw.norm3);
}
}  // namespace

RowMat forward_memory(const Model& m, const IpuInputs& in) {
  const auto& cfg = m.config();
  const auto& w = m.weights();
  const auto dims = m.dims();
  in.check(cfg);
  const int W = in.words(), d = cfg.d_model;
  const float* mask = in.word_mask.data();
  // Speech stream z (W, d).
  RowMat f0e = f0_encoder_forward(w, in, cfg.ablate_speech);
  RowMat z(W, d);
  nn::linear_forward(z.data(), f0e.data(), w.f0_proj.w, w.f0_proj.b, W, kF0Filters, d);
  nn::add_positional_encoding(z.data(), in.word_pos.data(), W, d);
  for (const auto& layer : w.encoder) nn::encoder_layer_forward(z.data(), W, mask, layer, dims);
  // Text stream t (W, d), the master of the CMAM.
  RowMat t(W, d);
  if (cfg.ablate_text || cfg.word_prior_only) {  // zeroed embeddings: the projection gives its bias
    t.rowwise() = Eigen::Map<const Eigen::RowVectorXf>(w.text_proj.b, d);
  } else if (cfg.word_prior_vocab > 0) {  // words the training never saw are read as unknown
    RowMat text = in.text;
    zero_unknown_words(text.data(), W, cfg.text_dim, w.frame);
    nn::linear_forward(t.data(), text.data(), w.text_proj.w, w.text_proj.b, W, cfg.text_dim, d);
  } else {
    nn::linear_forward(t.data(), in.text.data(), w.text_proj.w, w.text_proj.b, W, cfg.text_dim, d);
  }
  nn::add_positional_encoding(t.data(), in.word_pos.data(), W, d);
  if (cfg.ablate_cmam) return t + z;  // no cross-modality attention: the two streams summed
  for (const auto& layer : w.cmam)
    nn::decoder_layer_forward(t.data(), W, mask, false, z.data(), W, mask, layer, dims);
  return t;
}

RowMat forward_frame_logits(const Model& m, const IpuInputs& in, const RowMat& memory) {
  const auto& cfg = m.config();
  if (!cfg.frame_decoder()) throw Error("forward_frame_logits: the model has no frame_decoder extension");
  in.check(cfg);
  const int W = in.words(), T = in.frames, L = cfg.f0_frames_per_word;
  if (memory.rows() != W || memory.cols() != cfg.d_model) throw Error("memory shape does not match the IPU");
  FrameDecoderCache cache;
  frame_align(cfg, 1, W, L, T, in.word_pos.data(), in.word_mask.data(), in.f0.data(), in.f0_mask.data(), &T,
              cfg.ablate_speech, cache);
  RowMat logits(long(kNumChannels) * T, cfg.bins);
  RowMat text;  // frame_text: the embeddings as the text stream got them (zeros with ablate text)
  if (cfg.frame_text)
    text = cfg.ablate_text || cfg.word_prior_only ? RowMat(RowMat::Zero(W, cfg.text_dim)) : RowMat(in.text);
  if (cfg.frame_text && !cfg.ablate_text && !cfg.word_prior_only) zero_unknown_words(text.data(), W, cfg.text_dim, m.weights().frame);
  RowMat prior;  // word_prior: from the text as the text stream got it (zero rows give zeros)
  if (cfg.word_prior()) {
    const RowMat zeros = cfg.ablate_text ? RowMat(RowMat::Zero(W, cfg.text_dim)) : RowMat();
    prior.resize(W, kNumChannels);
    word_prior_forward(prior.data(), cfg.ablate_text ? zeros.data() : in.text.data(), W, cfg.text_dim,
                       m.weights().frame.prior);
  }
  frame_decoder_forward(logits.data(), memory.data(), cfg.frame_text ? text.data() : nullptr,
                        cfg.word_prior() ? prior.data() : nullptr, m.weights().frame, frame_dims(cfg), 1, T, cache);
  return logits;
}

RowMat forward_logits(const Model& m, const IpuInputs& in, const RowMat& memory, const Tokens& tokens_in) {
  const auto& cfg = m.config();
  if (cfg.frame_decoder()) {
    if (tokens_in.rows() != kNumChannels)
      throw Error("tokens_in has " + std::to_string(tokens_in.rows()) + " rows, expected 9");
    if (tokens_in.cols() != in.frames)
      throw Error("tokens_in has " + std::to_string(tokens_in.cols()) + " frames, the IPU " +
                  std::to_string(in.frames));
    return forward_frame_logits(m, in, memory);
  }
  const auto& w = m.weights();
  const auto dims = m.dims();
  const int C = kNumChannels, T = int(tokens_in.cols()), d = cfg.d_model, W = in.words(), V = cfg.bins;
  if (tokens_in.rows() != C)
    throw Error("tokens_in has " + std::to_string(tokens_in.rows()) + " rows, expected 9");
  if (memory.rows() != W || memory.cols() != d) throw Error("memory shape does not match the IPU");
  // Channel decoders: H (T, 9d), channel c in columns [c*d, (c+1)*d).
  // With the packed decoding weights (a loaded or random model whose parameters were not handed out
  // for writing) the layers run as a decoding step does over all T rows; otherwise through nn's layers.
  const DecodePack* pk = m.decode_pack();
  // With the packed weights H has two rows of zeros before frame 0 (the causal padding of the first
  // AU/R convolution: its tap-major weights read rows t-2, t-1, t back to back); hr = H's frame rows.
  const int pad = pk ? 2 : 0;
  RowMat H(T + pad, C * d), x(T, d);
  H.topRows(pad).setZero();
  auto hr = [&] { return H.bottomRows(T); };
  std::vector<float> pos(static_cast<size_t>(T));
  for (int t = 0; t < T; ++t) pos[size_t(t)] = float(t);
  RowMat pe = RowMat::Zero(T, d);  // the same rows for every channel: once
  nn::add_positional_encoding(pe.data(), pos.data(), T, d);
  LayerBuffers buf;
  if (pk) buf.size(T, W, d, cfg.n_heads, cfg.d_ff);
  for (int c = 0; c < C; ++c) {
    const auto& D = w.decoders[size_t(c)];
    nn::embedding_forward(x.data(), tokens_in.row(c).data(), D.embed, T, V + 1, d, std::sqrt(float(d)));
    x += pe;
    for (size_t l = 0; l < D.layers.size(); ++l) {
      if (pk)
        decoder_layer_forward_packed(x.data(), T, memory.data(), W, in.word_mask.data(), D.layers[l],
                                     pk->layers[size_t(c)][l], dims, buf);
      else
        nn::decoder_layer_forward(x.data(), T, nullptr, true, memory.data(), W, in.word_mask.data(),
                                  D.layers[l], dims);
    }
    hr().middleCols(c * d, d) = x;
  }
  RowMat logits(long(C) * T, V);
  if (cfg.ablate_aur) {  // a dense head on each channel decoder, no coupling convolutions
    for (int c = 0; c < C; ++c) {
      if (pk) {
        nn::packed_linear_forward(logits.data() + long(c) * T * V, V, H.data() + (long(pad) * C + c) * d, C * d,
                                  T, pk->heads[size_t(c)]);
        continue;
      }
      const RowMat Hc = hr().middleCols(c * d, d);
      nn::linear_forward(logits.data() + long(c) * T * V, Hc.data(), w.aur_heads[size_t(c)].w,
                         w.aur_heads[size_t(c)].b, T, d, V);
    }
    return logits;
  }
  // AU/R decoder: three causal convolutions (T, 9d) -> (T, 64), ReLU, then a head per channel.
  if (pk) {  // each convolution one packed product over rows that start 2 rows early (zeros)
    RowMat y1(T + 2, kAurFilters), y2(T + 2, kAurFilters), y3(T, kAurFilters);
    y1.topRows(2).setZero();
    y2.topRows(2).setZero();
    nn::packed_linear_forward(y1.data() + 2 * kAurFilters, kAurFilters, H.data(), C * d, T, pk->aur_conv[0], true);
    nn::packed_linear_forward(y2.data() + 2 * kAurFilters, kAurFilters, y1.data(), kAurFilters, T, pk->aur_conv[1],
                              true);
    nn::packed_linear_forward(y3.data(), kAurFilters, y2.data(), kAurFilters, T, pk->aur_conv[2], true);
    for (int c = 0; c < C; ++c)
      nn::packed_linear_forward(logits.data() + long(c) * T * V, V, y3.data(), kAurFilters, T, pk->heads[size_t(c)]);
    return logits;
  }
  RowMat a = H, b(T, kAurFilters), cols(T, 3 * C * d);
  int ic = C * d;
  for (int layer = 0; layer < 3; ++layer) {
    nn::conv1d_forward(b.data(), a.data(), w.aur_conv[size_t(layer)].w, w.aur_conv[size_t(layer)].b, T, ic,
                       kAurFilters, 3, 2, cols.data());
    nn::relu_forward(b.data(), long(T) * kAurFilters);
    a = b;
    ic = kAurFilters;
  }
  for (int c = 0; c < C; ++c)
    nn::linear_forward(logits.data() + long(c) * T * V, a.data(), w.aur_heads[size_t(c)].w,
                       w.aur_heads[size_t(c)].b, T, kAurFilters, V);
  return logits;
}

NormParams norm_params(const ModelConfig& cfg) {
  NormParams np;
  np.f0_min_hz = cfg.f0_min_hz;
  np.f0_max_hz = cfg.f0_max_hz;
  np.au_max = cfg.au_max;
  np.rot_range_rad = cfg.rot_range_rad;
  return np;
}

Curves tokens_to_curves(const ModelConfig& cfg, const Tokens& tokens, const RotationCentre& centre) {
  Curves out;
  out.fps = cfg.fps;
  out.values.resize(tokens.cols(), kNumChannels);
  const NormParams np = norm_params(cfg);
  for (int c = 0; c < kNumChannels; ++c) {
    const Channel ch = channel_at(c);
    const double ctr = is_au(ch) ? 0.0 : centre.rad[size_t(c - kNumAUs)];
    for (long t = 0; t < tokens.cols(); ++t)
      out.values(t, c) = float(denormalise(ch, dequantise(tokens(c, t), cfg.bins), ctr, np));
  }
  return out;
}

}  // namespace upperface
