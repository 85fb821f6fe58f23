// The transformer as a TrainableModel: batched teacher-forced forward with dropout, backward, chunking
// (see upperface/train/transformer_model.hpp).
#include "upperface/train/transformer_model.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/model/frame_decoder.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/conv1d.hpp"
#include "upperface/nn/embedding.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/transformer.hpp"
#include "upperface/train/layers.hpp"
#include "upperface/train/text_neighbours.hpp"
#include "upperface/train/word_prior.hpp"

namespace upperface::train {

namespace {
using Buf = std::vector<float>;
constexpr int C = kNumChannels;

void dropout_inplace(Buf& x, Buf& keep, const nn::Dropout& drop) {
  if (!drop.on()) {
    keep.clear();
    return;
  }
  keep.resize(x.size());
  dropout_forward(x.data(), keep.data(), x.data(), x.size(), drop.p, *drop.rng);
}
void dropout_back_inplace(Buf& dx, const Buf& keep) {
  if (keep.empty()) return;
  for (size_t i = 0; i < dx.size(); ++i) dx[i] *= keep[i];
}
void add_into(Buf& a, const Buf& b) {
  for (size_t i = 0; i < a.size(); ++i) a[i] += b[i];
}
}  // namespace

TransformerModel::IpuCounts TransformerModel::count_ipus(const Batch& bt) {
  IpuCounts c;
  c.words.assign(size_t(bt.B), 0);
  c.frames.assign(size_t(bt.B), 0.0);
  for (int b = 0; b < bt.B; ++b) {
    for (int i = 0; i < bt.W; ++i) c.words[size_t(b)] += bt.word_mask[size_t(long(b) * bt.W + i)] > 0.5f;
    for (int t = 0; t < bt.T; ++t) c.frames[size_t(b)] += bt.frame_mask[size_t(long(b) * bt.T + t)];
  }
  return c;
}

// Activations of one chunk, kept for the backward.
struct TransformerModel::Work {
  // F0 encoder over R0 = B*W*L rows.
  std::array<Buf, 3> f0_in;    // layer inputs: masked F0 (R0,1), then masked ReLU outputs (R0,64)
  std::array<Buf, 3> f0_cols;  // im2col per layer (R0, 3*ic)
  std::array<Buf, 3> f0_h;     // ReLU outputs (R0,64)
  Buf f0_mean;                 // (B*W, 64)
  Buf z, z_keep;               // speech stream (B*W, d): after the encoder, the CMAM's memory
  std::vector<nn::EncoderLayerCache> enc;
  Buf text_in;    // (B*W, E): the text input (zeros with ablate text)
  Buf t, t_keep;  // text stream (B*W, d); after the CMAM, M
  std::vector<nn::DecoderLayerCache> cmam;
  Buf mem;                       // M (B*W, d)
  std::array<Buf, C> x, x_keep;  // channel decoders: their output H_c (B*T, d), input dropout mask
  std::array<std::vector<nn::DecoderLayerCache>, C> dec;
  Buf hcat;                              // (B*T, 9d)
  std::array<Buf, 3> aur_cols, aur_h;    // (B*T, 3*ic), ReLU outputs (B*T, 64)
  std::array<Buf, C> probs;              // softmax (B*T, V) per channel
  std::vector<int32_t> tokens, targets;  // (C, B*T) channel-major
  Buf weight;                            // (B*T) loss weight of a frame
  Buf pos;                               // (B*T) frame positions
  // Gradient buffers of the backward, kept so that their memory is reused across chunks and steps.
  FrameDecoderCache frame;                 // frame_decoder: alignment, features, activations
  Buf prior;                               // word_prior: (B*W, 9)
  std::array<Buf, C> dx;
  Buf logits, dlogits;                     // (C, B*T, V) channel-major
  Buf dhead, dcur, dpre, dcols, dmem, dmem_terms, dt, dz, dmean, dh, din;
  // The weights and gradients bound to their buffers: binding builds the parameter table and a
  // map of its names, which every stage of every chunk would otherwise redo.
  ModelWeights w, g;
  const float* w_base = nullptr;
  const float* g_base = nullptr;
};

namespace {
// The bound views of `buf`, rebound when the buffer is not the one they were bound to.
const ModelWeights& bound(ModelWeights& cache, const float*& base, const ModelConfig& cfg, std::vector<float>& buf) {
  if (base != buf.data()) {
    cache = bind_weights(cfg, buf.data());
    base = buf.data();
  }
  return cache;
}
}  // namespace

void TransformerModel::set_word_prior(std::shared_ptr<const WordPrior> wp, bool write_params) {
  if (!cfg_.word_prior()) throw Error("set_word_prior: the model has no word_prior extension");
  if (!wp || wp->dim() != cfg_.text_dim)
    throw Error("set_word_prior: the fit's text dimension differs from the model's text_dim " +
                std::to_string(cfg_.text_dim));
  if (cfg_.word_prior_vocab > 0 && cfg_.word_prior_vocab != wp->types())
    throw Error("set_word_prior: the fit has " + std::to_string(wp->types()) + " word types, the model's vocabulary " +
                std::to_string(cfg_.word_prior_vocab));
  if (write_params) {
    const ModelWeights w = bind_weights(cfg_, params_.data());
    std::copy(wp->weight().begin(), wp->weight().end(), w.frame.prior.w);
    std::copy(wp->bias().begin(), wp->bias().end(), w.frame.prior.b);
    if (cfg_.word_prior_vocab > 0) std::copy(wp->vocab().begin(), wp->vocab().end(), const_cast<float*>(w.frame.vocab));
  }
  prior_ = std::move(wp);
}

TransformerModel::TransformerModel(const ModelConfig& cfg, uint64_t seed)
    : cfg_(cfg), work_(std::make_shared<Work>()) {
  for (const auto& p : param_table(cfg_)) add_param(p.name, p.shape);
  finish_params();
  params_ = Model::random(cfg_, seed).params();
  // Config key "decoder_embed_init_sd" (training only): the channel decoders' token embeddings drawn
  // with this standard deviation instead of PyTorch's 1, so that Embedding * sqrt(d) starts at the
  // scale of PE and of the cross-attention's output rather than sqrt(d) times above them.
  if (cfg_.extra.contains("decoder_embed_init_sd") && !cfg_.frame_decoder()) {
    const float sd = cfg_.extra.value("decoder_embed_init_sd", 1.0f);
    const ModelWeights w = bind_weights(cfg_, params_.data());
    const size_t n = size_t(cfg_.bins + 1) * size_t(cfg_.d_model);
    for (const auto& dec : w.decoders)
      for (size_t i = 0; i < n; ++i) dec.embed[i] *= sd;
  }
}

std::unique_ptr<TransformerModel> TransformerModel::load(const std::filesystem::path& path) {
  const Model m = Model::load(path);
  auto t = std::make_unique<TransformerModel>(m.config(), 0);
  t->params_ = m.params();
  return t;
}

std::unique_ptr<TrainableModel> TransformerModel::clone() const {
  auto m = std::make_unique<TransformerModel>(*this);
  m->work_ = std::make_shared<Work>();  // own activations
  std::fill(m->grads_.begin(), m->grads_.end(), 0.f);
  return m;
}

void TransformerModel::check_batch(const Batch& b) const {
  b.check_fits(cfg_.f0_frames_per_word, cfg_.text_dim, cfg_.bins);
}

double TransformerModel::forward_backward(const Batch& batch, bool train, Rng& rng) {
  return run(batch, train, train, &rng, nullptr);
}

std::vector<float> TransformerModel::logits(const Batch& batch) { return outputs(batch).logits; }

TransformerModel::Outputs TransformerModel::outputs(const Batch& batch) {
  Outputs o;
  o.loss = run(batch, false, false, nullptr, &o);
  return o;
}

double TransformerModel::run(const Batch& batch, bool train, bool backward, Rng* rng, Outputs* out) {
  check_batch(batch);
  if (batch.B == 0) return 0.0;
  if (out) {
    out->memory.assign(size_t(batch.B) * batch.W * cfg_.d_model, 0.f);
    out->logits.assign(size_t(batch.B) * C * batch.T * cfg_.bins, 0.f);
  }
  const double terms = batch.loss_terms();
  double loss = 0;
  for (int b0 = 0; b0 < batch.B; b0 += kChunkIpus) {
    const int b1 = std::min(batch.B, b0 + kChunkIpus);
    const Batch chunk = batch.B <= kChunkIpus ? Batch() : batch.slice(b0, b1);
    loss += run_chunk(batch.B <= kChunkIpus ? batch : chunk, terms, train, backward, rng, out, b0, batch.W,
                      batch.T);
  }
  return loss;
}

// [SECTION] forward

void TransformerModel::constrain_params() {
  const int R = cfg_.extra.value("text_rank", 0);
  const int E = cfg_.text_dim;
  if (R <= 0 || R >= E || cfg_.ablate_text) return;
  // The rows that read the embedding: text_proj.weight [d, E], then the first frame convolution's
  // weight [H, din, K] at input channels words*d .. words*d+E, one row per (filter, tap).
  std::vector<float*> rows;  // row starts; the frame rows are strided by K
  std::vector<int> strides;
  float* P = params_.data();
  const ParamView& tp = view("text_proj.weight");
  for (int o = 0; o < int(tp.shape[0]); ++o) rows.push_back(P + tp.offset + size_t(o) * size_t(E)), strides.push_back(1);
  if (cfg_.frame_decoder() && cfg_.frame_text) {
    const FrameDims fd = frame_dims(cfg_);
    const ParamView& cv = view("frame_decoder.conv.0.weight");
    const size_t din = size_t(fd.din()), K = size_t(fd.K), off = size_t(fd.words) * size_t(fd.d);
    for (size_t o = 0; o < size_t(fd.H); ++o)
      for (size_t t = 0; t < K; ++t) rows.push_back(P + cv.offset + (o * din + off) * K + t), strides.push_back(int(K));
  }
  const long n = long(rows.size());
  Eigen::MatrixXd A(n, E);
  for (long i = 0; i < n; ++i)
    for (int e = 0; e < E; ++e) A(i, e) = rows[size_t(i)][size_t(e) * size_t(strides[size_t(i)])];
  // The top-R right singular vectors of A are the top-R eigenvectors of A^T A (ascending order).
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(A.transpose() * A);
  const Eigen::MatrixXd V = es.eigenvectors().rightCols(R);
  const Eigen::MatrixXd Ar = A * V * V.transpose();
  for (long i = 0; i < n; ++i)
    for (int e = 0; e < E; ++e) rows[size_t(i)][size_t(e) * size_t(strides[size_t(i)])] = float(Ar(i, e));
}

void TransformerModel::forward_memory(const Batch& bt, const nn::Dropout& drop, Rng* noise_rng) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const nn::LayerDims dims{cfg_.d_model, cfg_.n_heads, cfg_.d_ff};
  const int B = bt.B, W = bt.W, L = bt.L, E = bt.E, d = cfg_.d_model, F = kF0Filters;
  const long BW = long(B) * W, R0 = BW * L;
  const float* wmask = bt.word_mask.data();
  const float* fmask = bt.f0_mask.data();

  // F0 encoder: three masked "same" convs per word, ReLU, masked mean, projection. (B*W*L, 1) -> (B*W, 64)
  k.f0_in[0].resize(size_t(R0));
  for (long r = 0; r < R0; ++r)
    k.f0_in[0][size_t(r)] = cfg_.ablate_speech ? 0.f : bt.f0[size_t(r)] * fmask[r];
  for (int l = 0; l < 3; ++l) {
    const int ic = l == 0 ? 1 : F;
    k.f0_cols[size_t(l)].resize(size_t(R0 * 3 * ic));
    k.f0_h[size_t(l)].resize(size_t(R0 * F));
    nn::conv1d_forward(k.f0_h[size_t(l)].data(), k.f0_in[size_t(l)].data(), w.f0_conv[size_t(l)].w,
                       w.f0_conv[size_t(l)].b, L, ic, F, 3, 1, k.f0_cols[size_t(l)].data(), int(BW));
    nn::relu_forward(k.f0_h[size_t(l)].data(), R0 * F);
    if (l < 2) {  // the next conv's input is multiplied by the mask
      auto& nx = k.f0_in[size_t(l + 1)];
      nx = k.f0_h[size_t(l)];
      for (long r = 0; r < R0; ++r)
        for (int f = 0; f < F; ++f) nx[size_t(r * F + f)] *= fmask[r];
    }
  }
  k.f0_mean.resize(size_t(BW * F));
  nn::masked_mean_forward(k.f0_mean.data(), k.f0_h[2].data(), fmask, int(BW), L, F);

  // Speech stream z (B*W, d) and the encoder.
  k.z.resize(size_t(BW * d));
  nn::linear_forward(k.z.data(), k.f0_mean.data(), w.f0_proj.w, w.f0_proj.b, int(BW), F, d);
  nn::add_positional_encoding(k.z.data(), bt.word_pos.data(), int(BW), d);
  dropout_inplace(k.z, k.z_keep, drop);
  k.enc.resize(w.encoder.size());
  for (size_t i = 0; i < w.encoder.size(); ++i)
    nn::encoder_layer_forward_train(k.z.data(), B, W, wmask, w.encoder[i], dims, k.enc[i], drop);

  // Text stream t (B*W, d) and the CMAM: M (B*W, d).
  if (cfg_.ablate_text || cfg_.word_prior_only)  // word_prior_only: the words reach it through their prior
    k.text_in.assign(size_t(BW * E), 0.f);
  else
    k.text_in = bt.text;
  // A word_prior vocabulary: in evaluation, a word outside it is read as unknown, as at inference
  // (zero_unknown_words). Training's words are the fit's own, all in it, so training skips the search.
  if (!noise_rng && cfg_.word_prior_vocab > 0 && !cfg_.ablate_text) zero_unknown_words(k.text_in.data(), BW, E, w.frame);
  // Neighbour substitution (training only, config keys "text_swap" = P and "text_swap_k" = K): each
  // real word's embedding is replaced, with probability P, by that of one of its K nearest words in
  // the embedding table (uniformly), while its targets stay; see text_neighbours.hpp. Words without
  // neighbours (punctuation, padding) keep theirs. Drawn before the noise, from the same stream.
  const double swap_p = noise_rng && neighbours_ && !cfg_.ablate_text ? cfg_.extra.value("text_swap", 0.0) : 0.0;
  if (swap_p > 0) {
    const int K = neighbours_->k();
    for (long r = 0; r < BW; ++r) {
      if (wmask[r] <= 0) continue;
      const double u = noise_rng->uniform();
      const int j = std::min(K - 1, int(noise_rng->uniform() * K));
      if (u >= swap_p) continue;
      float* row = k.text_in.data() + size_t(r * E);
      if (const float* v = neighbours_->neighbour(bt.text.data() + size_t(r * E), j))
        std::copy(v, v + E, row);
    }
  }
  // Text noise (training only, config key "text_noise" = SD): N(0, SD^2) is added to every
  // dimension of every real word's embedding, so that the model answers a neighbourhood of the
  // embedding space rather than the exact vectors of the words it trained on, and a word it never
  // saw gets what its neighbours get. The frame decoder's own read of the embedding (frame_text)
  // sees the same noisy vector.
  const double text_sd = noise_rng && !cfg_.ablate_text ? cfg_.extra.value("text_noise", 0.0) : 0.0;
  if (text_sd > 0)
    for (long r = 0; r < BW; ++r)
      if (wmask[r] > 0)
        for (int e = 0; e < E; ++e) k.text_in[size_t(r * E + e)] += float(text_sd) * noise_rng->normal();
  // Word dropout (training only, config key "word_dropout" = P): each real word's embedding is zeroed
  // with probability P, in the text stream and the frame decoder's own read of it, while its
  // word_prior (read from the word as given, out-of-fold) stays. The model then learns to answer a
  // word it cannot identify from its prior (word dropout to an unknown token: Iyyer et al. 2015,
  // Lample et al. 2016). Drawn after the noise, from the same stream.
  const double drop_p = noise_rng && !cfg_.ablate_text ? cfg_.extra.value("word_dropout", 0.0) : 0.0;
  if (drop_p > 0)
    for (long r = 0; r < BW; ++r)
      if (wmask[r] > 0 && noise_rng->uniform() < drop_p) std::fill_n(k.text_in.data() + r * E, E, 0.f);
  k.t.resize(size_t(BW * d));
  nn::linear_forward(k.t.data(), k.text_in.data(), w.text_proj.w, w.text_proj.b, int(BW), E, d);
  nn::add_positional_encoding(k.t.data(), bt.word_pos.data(), int(BW), d);
  dropout_inplace(k.t, k.t_keep, drop);
  k.cmam.resize(w.cmam.size());
  if (cfg_.ablate_cmam) {
    k.mem = k.t;
    add_into(k.mem, k.z);
  } else {
    for (size_t i = 0; i < w.cmam.size(); ++i)
      nn::decoder_layer_forward_train(k.t.data(), B, W, wmask, false, k.z.data(), W, wmask, w.cmam[i], dims,
                                      k.cmam[i], drop);
    k.mem = k.t;
  }
}

void TransformerModel::prepare_targets(const Batch& bt, double loss_terms, bool train, Rng* rng) {
  Work& k = *work_;
  const int B = bt.B, T = bt.T, V = cfg_.bins;
  const long BT = long(B) * T;
  k.tokens.resize(size_t(C * BT));
  k.targets.resize(size_t(C * BT));
  k.pos.resize(size_t(BT));
  k.weight.resize(size_t(BT));
  // Token dropout (training only, config key "token_dropout"): a previous-frame input token becomes
  // BOS, so the decoder cannot predict from its own last frame alone and must use the memory.
  const double token_p = train && rng ? cfg_.extra.value("token_dropout", 0.0) : 0.0;
  for (int b = 0; b < B; ++b)
    for (int t = 0; t < T; ++t) {
      const long r = long(b) * T + t;
      k.pos[size_t(r)] = float(t);
      k.weight[size_t(r)] = loss_terms > 0 ? float(bt.frame_mask[size_t(r)] / loss_terms) : 0.f;
      for (int c = 0; c < C; ++c) {
        k.tokens[size_t(c * BT + r)] = bt.tokens_in[(size_t(b) * C + c) * T + t];
        if (token_p > 0 && t > 0 && rng->uniform() < token_p) k.tokens[size_t(c * BT + r)] = V;
        k.targets[size_t(c * BT + r)] =
            bt.frame_mask[size_t(r)] > 0.5f ? bt.targets[(size_t(b) * C + c) * T + t] : 0;
      }
    }
}

double TransformerModel::forward_decoders(const Batch& bt, const nn::Dropout& drop, Outputs* out, int out_b0,
                                          int out_T) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const nn::LayerDims dims{cfg_.d_model, cfg_.n_heads, cfg_.d_ff};
  const int B = bt.B, W = bt.W, T = bt.T, d = cfg_.d_model, V = cfg_.bins, A = kAurFilters;
  const long BT = long(B) * T;
  const float* wmask = bt.word_mask.data();
  // Channel decoders: H_c (B*T, d) from the tokens and M.
  const float emb_scale = std::sqrt(float(d));
  for (int c = 0; c < C; ++c) {
    auto& x = k.x[size_t(c)];
    x.resize(size_t(BT * d));
    nn::embedding_forward(x.data(), k.tokens.data() + c * BT, w.decoders[size_t(c)].embed, int(BT), V + 1, d,
                          emb_scale);
    nn::add_positional_encoding(x.data(), k.pos.data(), int(BT), d);
    dropout_inplace(x, k.x_keep[size_t(c)], drop);
    auto& caches = k.dec[size_t(c)];
    caches.resize(size_t(cfg_.dec_layers));
    for (int i = 0; i < cfg_.dec_layers; ++i)
      nn::decoder_layer_forward_train(x.data(), B, T, nullptr, true, k.mem.data(), W, wmask,
                                      w.decoders[size_t(c)].layers[size_t(i)], dims, caches[size_t(i)], drop);
  }
  // AU/R decoder: [H_1..H_9] (B*T, 9d) -> 3 causal convs + ReLU (B*T, 64) -> a head per channel.
  const float* head_in = nullptr;
  int head_dim = A;
  if (!cfg_.ablate_aur) {
    k.hcat.resize(size_t(BT * C * d));
    for (long r = 0; r < BT; ++r)
      for (int c = 0; c < C; ++c)
        std::copy_n(k.x[size_t(c)].data() + r * d, d, k.hcat.data() + (r * C + c) * d);
    const float* in = k.hcat.data();
    int ic = C * d;
    for (int l = 0; l < 3; ++l) {
      k.aur_cols[size_t(l)].resize(size_t(BT * 3 * ic));
      k.aur_h[size_t(l)].resize(size_t(BT * A));
      nn::conv1d_forward(k.aur_h[size_t(l)].data(), in, w.aur_conv[size_t(l)].w, w.aur_conv[size_t(l)].b, T,
                         ic, A, 3, 2, k.aur_cols[size_t(l)].data(), B);
      nn::relu_forward(k.aur_h[size_t(l)].data(), BT * A);
      in = k.aur_h[size_t(l)].data();
      ic = A;
    }
    head_in = in;
  } else {
    head_dim = d;
  }
  k.logits.resize(size_t(C * BT * V));
  for (int c = 0; c < C; ++c)
    nn::linear_forward(k.logits.data() + c * BT * V, cfg_.ablate_aur ? k.x[size_t(c)].data() : head_in,
                       w.aur_heads[size_t(c)].w, w.aur_heads[size_t(c)].b, int(BT), head_dim, V);
  return channel_loss(bt, out, out_b0, out_T);
}

double TransformerModel::forward_frames(const Batch& bt, bool train, Outputs* out, int out_b0, int out_T) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const int B = bt.B, T = bt.T, V = cfg_.bins;
  std::vector<int> frames(size_t(B), 0);
  for (int b = 0; b < B; ++b)
    for (int t = 0; t < T; ++t) frames[size_t(b)] += bt.frame_mask[size_t(long(b) * T + t)] > 0.5f;
  frame_align(cfg_, B, bt.W, bt.L, T, bt.word_pos.data(), bt.word_mask.data(), bt.f0.data(), bt.f0_mask.data(),
              frames.data(), cfg_.ablate_speech, k.frame);
  // word_prior: the stored fit's prior of each word as given (zeros with ablate text), and in training
  // the out-of-fold prior of every word the fit was made from (word_prior.hpp), unless the training-only
  // key "word_prior_in_sample" says to read the stored fit there too.
  if (cfg_.word_prior()) {
    const long BW = long(B) * bt.W;
    const int E = cfg_.text_dim;
    const std::vector<float>& src = cfg_.ablate_text ? k.text_in : bt.text;
    k.prior.resize(size_t(BW * C));
    word_prior_forward(k.prior.data(), src.data(), BW, E, w.frame.prior);
    if (train && prior_ && !cfg_.ablate_text && !cfg_.extra.value("word_prior_in_sample", false))
      for (long r = 0; r < BW; ++r)
        if (const float* o = prior_->out_of_fold(bt.text.data() + r * E)) std::copy_n(o, C, k.prior.data() + r * C);
  }
  k.logits.resize(size_t(C * long(B) * T * V));
  frame_decoder_forward(k.logits.data(), k.mem.data(), k.text_in.data(), cfg_.word_prior() ? k.prior.data() : nullptr,
                        w.frame, frame_dims(cfg_), B, T, k.frame);
  return channel_loss(bt, out, out_b0, out_T);
}

double TransformerModel::channel_loss(const Batch& bt, Outputs* out, int out_b0, int out_T) {
  Work& k = *work_;
  const int B = bt.B, T = bt.T, V = cfg_.bins;
  const long BT = long(B) * T;
  double loss = 0;
  for (int c = 0; c < C; ++c) {
    const float* lg = k.logits.data() + c * BT * V;
    if (out)
      for (int b = 0; b < B; ++b)
        std::copy_n(lg + long(b) * T * V, long(T) * V, out->logits.data() + (((long(out_b0) + b) * C + c) * out_T) * V);
    k.probs[size_t(c)].resize(size_t(BT * V));
    loss += softmax_cross_entropy_forward(k.probs[size_t(c)].data(), lg, k.targets.data() + c * BT, k.weight.data(),
                                          int(BT), V);
  }
  return loss;
}

// Memory variance term (training only, config key "memory_variance" = lambda; VICReg's variance
// hinge, Bardes et al. 2022): per IPU of >= 2 words and per dimension j of M, lambda/d *
// max(0, 1 - sd_w M[w, j]), weighted by the IPU's share of the batch's frames. It keeps M from
// collapsing to one row for every word (docs/results/eval-demo.md). Memory supervision (training only, config key
// "memory_supervision" = lambda; deep supervision, Lee et al. 2015): M's first nine dimensions are asked
// to carry each channel's mean target over the word's span [start, next word's start), through a fixed
// readout 0.5 + M[w, c] / 4 (M is a LayerNorm output, so about -2..2), with a squared error averaged
// over channels and words and weighted by the IPU's share of the batch's frames. No parameter is added
// to the checkpoint: it gives the F0 encoder, the text projection and the CMAM a direct, per-word
// gradient. Both gradients go to k.dmem_terms (empty when both are off).
double TransformerModel::memory_terms(const Batch& bt, const IpuCounts& counts, double loss_terms, bool train) {
  Work& k = *work_;
  const int B = bt.B, W = bt.W, T = bt.T, d = cfg_.d_model, V = cfg_.bins;
  const long BW = long(B) * W;
  const float* wmask = bt.word_mask.data();
  double loss = 0;
  k.dmem_terms.clear();
  const double mem_lambda = train ? cfg_.extra.value("memory_variance", 0.0) : 0.0;
  if (mem_lambda > 0) {
    k.dmem_terms.assign(size_t(BW * d), 0.f);
    for (int b = 0; b < B; ++b) {
      const int nw = counts.words[size_t(b)];
      const double frames = counts.frames[size_t(b)];
      if (nw < 2 || loss_terms <= 0) continue;
      const double scale = mem_lambda / d * (frames / loss_terms);
      for (int j = 0; j < d; ++j) {
        double mean = 0, var = 0;
        for (int i = 0; i < W; ++i)
          if (wmask[long(b) * W + i] > 0.5f) mean += k.mem[size_t((long(b) * W + i) * d + j)];
        mean /= nw;
        for (int i = 0; i < W; ++i)
          if (wmask[long(b) * W + i] > 0.5f) {
            const double x = k.mem[size_t((long(b) * W + i) * d + j)] - mean;
            var += x * x;
          }
        const double sd = std::sqrt(var / nw + 1e-4);
        if (sd >= 1.0) continue;
        loss += scale * (1.0 - sd);
        for (int i = 0; i < W; ++i)
          if (wmask[long(b) * W + i] > 0.5f) {
            const size_t at = size_t((long(b) * W + i) * d + j);
            k.dmem_terms[at] = float(-scale * (k.mem[at] - mean) / (nw * sd));
          }
      }
    }
  }
  const double sup_lambda = train ? cfg_.extra.value("memory_supervision", 0.0) : 0.0;
  if (sup_lambda > 0 && loss_terms > 0 && d >= C) {
    if (k.dmem_terms.empty()) k.dmem_terms.assign(size_t(BW * d), 0.f);
    for (int b = 0; b < B; ++b) {
      const int nw = counts.words[size_t(b)];
      const double frames = counts.frames[size_t(b)];
      if (nw == 0) continue;
      const double scale = sup_lambda * (frames * C / loss_terms) / (double(nw) * C);
      for (int i = 0; i < nw; ++i) {
        const long s0 =
            std::clamp(long(std::floor(bt.word_pos[size_t(long(b) * W + i)])), 0L, long(frames) - 1);
        long s1 = i + 1 < nw ? long(std::floor(bt.word_pos[size_t(long(b) * W + i + 1)])) : long(frames);
        s1 = std::clamp(s1, s0 + 1, long(frames));
        for (int c = 0; c < C; ++c) {
          double y = 0;
          for (long t = s0; t < s1; ++t) y += (bt.targets[(size_t(b) * C + c) * T + size_t(t)] + 0.5) / V;
          y /= double(s1 - s0);
          const size_t at = size_t((long(b) * W + i) * d + c);
          const double r = 0.5 + 0.25 * k.mem[at] - y;
          loss += scale * r * r;
          k.dmem_terms[at] += float(scale * 2.0 * r * 0.25);
        }
      }
    }
  }
  return loss;
}

double TransformerModel::run_chunk(const Batch& bt, double loss_terms, bool train, bool backward, Rng* rng,
                                   Outputs* out, int out_b0, int out_W, int out_T) {
  Work& k = *work_;
  const int B = bt.B, W = bt.W, d = cfg_.d_model;
  const nn::Dropout drop{train ? rng : nullptr, train ? cfg_.dropout : 0.0};
  forward_memory(bt, drop, train ? rng : nullptr);
  if (out)
    for (int b = 0; b < B; ++b)
      for (int i = 0; i < W; ++i)
        std::copy_n(k.mem.data() + (long(b) * W + i) * d, d,
                    out->memory.data() + ((long(out_b0) + b) * out_W + i) * d);
  prepare_targets(bt, loss_terms, train, rng);
  double loss = cfg_.frame_decoder() ? forward_frames(bt, train, out, out_b0, out_T)
                                     : forward_decoders(bt, drop, out, out_b0, out_T);
  const IpuCounts counts = count_ipus(bt);
  loss += memory_terms(bt, counts, loss_terms, train);
  loss += guided_attention(bt, counts, loss_terms, train);
  if (!backward) return loss;
  // dL/dM: the terms on M, then what the decoders send back.
  if (k.dmem_terms.empty())
    k.dmem.assign(size_t(long(B) * W * d), 0.f);
  else
    k.dmem = k.dmem_terms;
  channel_loss_backward(bt);
  if (cfg_.frame_decoder())
    backward_frames(bt);
  else
    backward_decoders(bt);
  backward_memory(bt);
  return loss;
}

// [SECTION] backward

void TransformerModel::channel_loss_backward(const Batch& bt) {
  Work& k = *work_;
  const long BT = long(bt.B) * bt.T;
  const int V = cfg_.bins;
  k.dlogits.assign(size_t(C * BT * V), 0.f);
  for (int c = 0; c < C; ++c)
    softmax_cross_entropy_backward(k.dlogits.data() + c * BT * V, k.probs[size_t(c)].data(),
                                   k.targets.data() + c * BT, k.weight.data(), int(BT), V, 1.f);
}

void TransformerModel::backward_frames(const Batch& bt) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const ModelWeights& g = bound(k.g, k.g_base, cfg_, grads_);
  frame_decoder_backward(k.dmem.data(), g.frame, k.dlogits.data(), w.frame, frame_dims(cfg_), bt.B, bt.T, k.frame);
}

void TransformerModel::backward_decoders(const Batch& bt) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const ModelWeights& g = bound(k.g, k.g_base, cfg_, grads_);
  const nn::LayerDims dims{cfg_.d_model, cfg_.n_heads, cfg_.d_ff};
  const int B = bt.B, W = bt.W, T = bt.T, d = cfg_.d_model, V = cfg_.bins, A = kAurFilters;
  const long BT = long(B) * T;
  auto& dx = k.dx;  // dL/dH_c (BT, d)
  for (auto& v : dx) v.assign(size_t(BT * d), 0.f);
  Buf& dhead = k.dhead;
  dhead.assign(cfg_.ablate_aur ? 0 : size_t(BT * A), 0.f);
  const int head_dim = cfg_.ablate_aur ? d : A;
  const float* head_in = cfg_.ablate_aur ? nullptr : k.aur_h[2].data();
  for (int c = 0; c < C; ++c) {
    const float* hin = cfg_.ablate_aur ? k.x[size_t(c)].data() : head_in;
    nn::linear_backward(cfg_.ablate_aur ? dx[size_t(c)].data() : dhead.data(), g.aur_heads[size_t(c)].w,
                        g.aur_heads[size_t(c)].b, k.dlogits.data() + c * BT * V, hin, w.aur_heads[size_t(c)].w,
                        int(BT), head_dim, V);
  }
  if (!cfg_.ablate_aur) {
    Buf &dcur = k.dcur, &dpre = k.dpre, &dcols = k.dcols;
    dcur.swap(dhead);
    for (int l = 2; l >= 0; --l) {
      const int ic = l == 0 ? C * d : A;
      dpre.assign(size_t(BT * A), 0.f);
      nn::relu_backward(dpre.data(), dcur.data(), k.aur_h[size_t(l)].data(), BT * A);
      dcur.assign(size_t(BT * ic), 0.f);
      dcols.resize(size_t(BT * 3 * ic));
      nn::conv1d_backward(dcur.data(), g.aur_conv[size_t(l)].w, g.aur_conv[size_t(l)].b, dpre.data(),
                          k.aur_cols[size_t(l)].data(), w.aur_conv[size_t(l)].w, T, ic, A, 3, 2, dcols.data(),
                          B);
    }
    for (long r = 0; r < BT; ++r)
      for (int c = 0; c < C; ++c) std::copy_n(dcur.data() + (r * C + c) * d, d, dx[size_t(c)].data() + r * d);
  }
  const float emb_scale = std::sqrt(float(d));
  for (int c = 0; c < C; ++c) {
    auto& dxc = dx[size_t(c)];
    for (int i = cfg_.dec_layers - 1; i >= 0; --i)
      nn::decoder_layer_backward(
          dxc.data(), k.dmem.data(), k.mem.data(), W, g.decoders[size_t(c)].layers[size_t(i)],
          w.decoders[size_t(c)].layers[size_t(i)], dims, k.dec[size_t(c)][size_t(i)], B, T);
    dropout_back_inplace(dxc, k.x_keep[size_t(c)]);
    nn::embedding_backward(g.decoders[size_t(c)].embed, dxc.data(), k.tokens.data() + c * BT, int(BT), d,
                           emb_scale);
  }
}

void TransformerModel::backward_memory(const Batch& bt) {
  Work& k = *work_;
  const ModelWeights& w = bound(k.w, k.w_base, cfg_, params_);
  const ModelWeights& g = bound(k.g, k.g_base, cfg_, grads_);
  const nn::LayerDims dims{cfg_.d_model, cfg_.n_heads, cfg_.d_ff};
  const int B = bt.B, W = bt.W, L = bt.L, E = bt.E, d = cfg_.d_model, F = kF0Filters;
  const long BW = long(B) * W, R0 = BW * L;
  const float* fmask = bt.f0_mask.data();
  // M = CMAM(t, z) or t + z.
  Buf &dt = k.dt, &dz = k.dz;
  dt = k.dmem;
  dz.assign(size_t(BW * d), 0.f);
  if (cfg_.ablate_cmam) {
    dz = k.dmem;
  } else {
    for (size_t i = w.cmam.size(); i-- > 0;) {
      // The CMAM's memory is the encoder output z (unchanged since), its queries t.
      nn::decoder_layer_backward(dt.data(), dz.data(), k.z.data(), W, g.cmam[i], w.cmam[i], dims, k.cmam[i],
                                 B, W);
    }
  }
  dropout_back_inplace(dt, k.t_keep);
  nn::linear_backward(nullptr, g.text_proj.w, g.text_proj.b, dt.data(), k.text_in.data(), w.text_proj.w,
                      int(BW), E, d);
  for (size_t i = w.encoder.size(); i-- > 0;)
    nn::encoder_layer_backward(dz.data(), g.encoder[i], w.encoder[i], dims, k.enc[i], B, W);
  dropout_back_inplace(dz, k.z_keep);
  Buf& dmean = k.dmean;
  dmean.assign(size_t(BW * F), 0.f);
  nn::linear_backward(dmean.data(), g.f0_proj.w, g.f0_proj.b, dz.data(), k.f0_mean.data(), w.f0_proj.w,
                      int(BW), F, d);
  Buf &dh = k.dh, &dpre = k.dpre, &din = k.din, &dcols = k.dcols;
  dh.assign(size_t(R0 * F), 0.f);
  nn::masked_mean_backward(dh.data(), dmean.data(), fmask, int(BW), L, F);
  for (int l = 2; l >= 0; --l) {
    const int ic = l == 0 ? 1 : F;
    dpre.assign(size_t(R0 * F), 0.f);
    nn::relu_backward(dpre.data(), dh.data(), k.f0_h[size_t(l)].data(), R0 * F);
    if (l > 0) {
      din.assign(size_t(R0 * ic), 0.f);
      dcols.resize(size_t(R0 * 3 * ic));
    }
    nn::conv1d_backward(l > 0 ? din.data() : nullptr, g.f0_conv[size_t(l)].w, g.f0_conv[size_t(l)].b,
                        dpre.data(), k.f0_cols[size_t(l)].data(), w.f0_conv[size_t(l)].w, L, ic, F, 3, 1,
                        dcols.data(), int(BW));
    if (l > 0) {  // the input was the previous ReLU output times the mask
      dh.assign(size_t(R0 * F), 0.f);
      for (long r = 0; r < R0; ++r)
        for (int f = 0; f < F; ++f) dh[size_t(r * F + f)] = din[size_t(r * F + f)] * fmask[r];
    }
  }
}

// Guided attention (training only, config key "guided_attention" = lambda; Tachibana, Uenoyama and
// Aihara 2018, "Efficiently trainable text-to-speech system based on deep convolutional networks with
// guided attention"): a loss on the cross-attention weights of the first half of the heads of every
// layer that is small when a query looks at the words near it in time, so that the decoders learn
// where to read M before they have learned to continue their own previous frame. Channel decoders:
// frame t attending to word w costs 1 - exp(-dist^2 / (2 g^2)), dist the distance in frames from t to
// the word's span [start, next word's start), g = 4 frames (167 ms at 24 fps: a brow raise starts
// 100-200 ms before its accent). CMAM: text word i attending to
// the speech of word j costs 1 - exp(-(i - j)^2 / 2). Each term is the mean over its heads, layers,
// channels and frames (or words), weighted like the cross-entropy. Fills each cross-attention
// cache's dprobs with its gradient, and clears them when off.
double TransformerModel::guided_attention(const Batch& bt, const IpuCounts& counts, double loss_terms,
                                          bool train) {
  Work& k = *work_;
  for (auto& c : k.cmam) c.cross.dprobs.clear();
  for (auto& dc : k.dec)
    for (auto& l : dc) l.cross.dprobs.clear();
  const double lambda = train ? cfg_.extra.value("guided_attention", 0.0) : 0.0;
  if (lambda <= 0 || loss_terms <= 0) return 0.0;
  constexpr double g = 4.0;  // frames
  const int B = bt.B, W = bt.W, T = bt.T, H = cfg_.n_heads, Hg = std::max(1, H / 2);
  const std::vector<int>& nw = counts.words;
  const std::vector<double>& frames = counts.frames;
  // Word spans in frames; the last word runs to the IPU's last real frame.
  std::vector<double> start(size_t(B) * W, 0.0), end(size_t(B) * W, 0.0);
  for (int b = 0; b < B; ++b) {
    for (int i = 0; i < nw[size_t(b)]; ++i) {
      const size_t at = size_t(long(b) * W + i);
      start[at] = bt.word_pos[at];
      end[at] = i + 1 < nw[size_t(b)] ? double(bt.word_pos[at + 1]) : frames[size_t(b)];
      end[at] = std::max(end[at], start[at] + 1.0);
    }
  }
  double loss = 0;
  // Channel decoders: queries T frames, keys W words.
  std::vector<float> cost(size_t(B) * T * W, 0.f);
  for (int b = 0; b < B; ++b)
    for (int t = 0; t < T; ++t) {
      const double wt = bt.frame_mask[size_t(long(b) * T + t)] / loss_terms * C;  // sums to 1 over the batch
      for (int i = 0; i < nw[size_t(b)]; ++i) {
        const size_t at = size_t(long(b) * W + i);
        const double dist = std::max({0.0, start[at] - t, t - (end[at] - 1.0)});
        cost[(size_t(b) * T + t) * W + i] = float(wt * (1.0 - std::exp(-dist * dist / (2 * g * g))));
      }
    }
  const double dec_scale = lambda / (double(C) * cfg_.dec_layers * Hg);
  for (auto& dc : k.dec)
    for (auto& layer : dc) {
      auto& cr = layer.cross;
      cr.dprobs.assign(cr.probs.size(), 0.f);
      for (int b = 0; b < B; ++b)
        for (int h = 0; h < Hg; ++h)
          for (int t = 0; t < T; ++t) {
            const size_t row = ((size_t(b) * H + h) * T + t) * W;
            const float* cst = cost.data() + (size_t(b) * T + t) * W;
            for (int i = 0; i < W; ++i) {
              cr.dprobs[row + i] = float(dec_scale * cst[i]);
              loss += dec_scale * cst[i] * cr.probs[row + i];
            }
          }
    }
  // CMAM: queries and keys are the same W words.
  if (!cfg_.ablate_cmam && !k.cmam.empty()) {
    const double cm_scale = lambda / (double(k.cmam.size()) * Hg);
    for (auto& layer : k.cmam) {
      auto& cr = layer.cross;
      cr.dprobs.assign(cr.probs.size(), 0.f);
      for (int b = 0; b < B; ++b) {
        if (nw[size_t(b)] == 0) continue;
        const double share = frames[size_t(b)] * C / loss_terms / nw[size_t(b)];
        for (int h = 0; h < Hg; ++h)
          for (int i = 0; i < nw[size_t(b)]; ++i) {
            const size_t row = ((size_t(b) * H + h) * W + i) * W;
            for (int j = 0; j < nw[size_t(b)]; ++j) {
              const double c = cm_scale * share * (1.0 - std::exp(-0.5 * double(i - j) * (i - j)));
              cr.dprobs[row + j] = float(c);
              loss += c * cr.probs[row + j];
            }
          }
      }
    }
  }
  return loss;
}

Batch batch_from_tensors(const TensorBatch& tb, const ModelConfig& cfg) {
  if (tb.tokens_in.empty() || tb.targets.empty() || tb.frame_mask.empty())
    throw Error("gradients need tokens_in, targets and frame_mask in the inputs");
  Batch b;
  b.resize(tb.B, tb.W, cfg.f0_frames_per_word, cfg.text_dim, tb.T);
  const int L = b.L, E = b.E, W = b.W, T = b.T;
  for (int i = 0; i < tb.B; ++i) {
    const IpuInputs& in = tb.ipus[size_t(i)];
    for (int w = 0; w < W; ++w) {
      const size_t bw = size_t(i) * W + size_t(w);
      b.word_pos[bw] = in.word_pos(w);
      b.word_mask[bw] = in.word_mask(w);
      for (int l = 0; l < L; ++l) {
        b.f0[bw * L + size_t(l)] = in.f0(w, l);
        b.f0_mask[bw * L + size_t(l)] = in.f0_mask(w, l);
      }
      for (int e = 0; e < E; ++e) b.text[bw * E + size_t(e)] = in.text(w, e);
    }
    for (int c = 0; c < C; ++c)
      for (int t = 0; t < T; ++t) {
        b.tokens_in[(size_t(i) * C + c) * T + t] = tb.tokens_in[size_t(i)](c, t);
        b.targets[(size_t(i) * C + c) * T + t] = tb.targets[size_t(i)](c, t);
      }
    for (int t = 0; t < T; ++t) b.frame_mask[size_t(i) * T + t] = tb.frame_mask[size_t(i)](t);
  }
  b.validate();
  return b;
}

}  // namespace upperface::train
