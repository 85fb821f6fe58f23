// The LSTM baseline's training half: initialisation and the backward through the forward of
// upperface/model/lstm.hpp (see upperface/train/lstm_model.hpp).
#include "upperface/train/lstm_model.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/train/layers.hpp"

namespace upperface::train {

// ---- layer bookkeeping ----

namespace {
struct BiLstmGrad {  // one layer's backward scratch
  std::vector<float> dgates, scratch, dy, dact;
};
}  // namespace

struct LstmModel::Work {
  LstmActivations fwd;
  std::vector<BiLstmGrad> enc, dec;  // per layer, as fwd.enc / fwd.dec
  std::vector<float> dframes;        // [B,T,K]
  std::vector<float> denc;           // [B,W,K]
  std::vector<float> dlayer[2];      // gradient between layers (ping-pong)
  std::vector<float> dlogits;        // [B*T,V]
};

namespace {
// dout: gradient w.r.t. the layer's output [B,T,2H]; dx (may be null) receives += dL/dx.
void bilstm_backward(const float* P, float* G, const LstmLayout::BiLstm& L, const LstmLayerCache& k,
                     BiLstmGrad& g, const float* dout, float* dx, const float* x, const float* mask, int B,
                     int T, double alpha) {
  const size_t n = k.y.size();
  const int H = L.H;
  g.dact.assign(n, 0.f);
  if (k.dropped)
    dropout_backward(g.dact.data(), dout, k.keep.data(), n);
  else
    std::copy(dout, dout + n, g.dact.begin());
  g.dy.assign(n, 0.f);
  leaky_relu_backward(g.dy.data(), g.dact.data(), k.y.data(), n, float(alpha));
  g.dgates.resize(size_t(B) * T * 4 * H);
  g.scratch.resize(size_t(2) * B * H);
  for (int d = 0; d < 2; ++d) {
    LstmDims dims{B, T, L.D, H, d == 1, 2 * H};
    lstm_backward(dx, G + L.w_ih[d], G + L.w_hh[d], G + L.b_ih[d], G + L.b_hh[d], g.dy.data() + d * H,
                  k.gates[d].data(), k.c[d].data(), k.h[d].data(), x, mask, P + L.w_ih[d], P + L.w_hh[d],
                  g.dgates.data(), g.scratch.data(), dims);
  }
}
}  // namespace

LstmModel::LstmModel(const LstmConfig& cfg, uint64_t seed)
    : cfg_(cfg), layout_(cfg), work_(std::make_shared<Work>()) {
  for (const auto& v : layout_.views) add_param(v.name, v.shape);
  finish_params();
  // Initialisation.
  Rng rng(seed);
  auto fill = [&](size_t off, size_t n, double a) {
    for (size_t i = 0; i < n; ++i) params_[off + i] = float((2 * rng.uniform() - 1) * a);
  };
  auto init_bilstm = [&](const LstmLayout::BiLstm& L) {
    const double a = 1.0 / std::sqrt(double(L.H));
    for (int d = 0; d < 2; ++d) {
      fill(L.w_ih[d], size_t(4) * L.H * L.D, a);
      fill(L.w_hh[d], size_t(4) * L.H * L.H, a);
      fill(L.b_ih[d], size_t(4) * L.H, a);
      fill(L.b_hh[d], size_t(4) * L.H, a);
      for (int j = 0; j < L.H; ++j) params_[L.b_ih[d] + size_t(L.H) + j] = 1.f;  // forget gate remembers
    }
  };
  for (const auto& L : layout_.enc) init_bilstm(L);
  for (int c = 0; c < kNumChannels; ++c) {
    for (const auto& L : layout_.dec[size_t(c)]) init_bilstm(L);
    const int Dd = 2 * cfg.dec_units.back();
    fill(layout_.head_w[size_t(c)], size_t(cfg.bins) * Dd, 1.0 / std::sqrt(double(Dd)));
    fill(layout_.head_b[size_t(c)], size_t(cfg.bins), 1.0 / std::sqrt(double(Dd)));
  }
}

std::unique_ptr<LstmModel> LstmModel::load(const std::filesystem::path& path) {
  auto m = std::make_unique<LstmModel>(LstmConfig::from_checkpoint(path), 0);
  m->load_params(path);
  return m;
}

std::unique_ptr<TrainableModel> LstmModel::clone() const {
  auto m = std::make_unique<LstmModel>(*this);
  m->work_ = std::make_shared<Work>();  // own activations
  std::fill(m->grads_.begin(), m->grads_.end(), 0.f);
  return m;
}

std::unique_ptr<Lstm> LstmModel::inference() const { return std::make_unique<Lstm>(cfg_, params_); }

double LstmModel::forward_backward(const Batch& batch, bool train, Rng& rng) {
  return run(batch, train, train, &rng, nullptr);
}

std::vector<float> LstmModel::logits(const Batch& batch) {
  std::vector<float> out;
  run(batch, false, false, nullptr, &out);
  return out;
}

double LstmModel::run(const Batch& bt, bool train, bool backward, Rng* rng, std::vector<float>* out_logits) {
  Work& wk = *work_;
  LstmActivations& fw = wk.fwd;
  const float* P = params_.data();
  if (!backward) return lstm_forward(cfg_, layout_, P, bt, train, rng, fw, out_logits);

  const int B = bt.B, W = bt.W, T = bt.T, V = cfg_.bins;
  float* G = grads_.data();
  const double alpha = cfg_.leaky_alpha;
  const auto& enc = layout_.enc;
  wk.dec.resize(cfg_.dec_units.size());
  // Backward through each channel's decoder as soon as its forward has run (the decoder caches are
  // reused by the next channel; channels share nothing but the frame encodings).
  auto channel_backward = [&](int c, const float* din) {
    if (c == 0) wk.dframes.assign(fw.frames.size(), 0.f);
    const auto& layers = layout_.dec[size_t(c)];
    const int Dh = 2 * layers.back().H;
    wk.dlogits.assign(fw.logits.size(), 0.f);
    softmax_cross_entropy_backward(wk.dlogits.data(), fw.probs.data(), fw.target.data(), fw.weight.data(),
                                   B * T, V, 1.f);
    auto& dl = wk.dlayer[0];
    dl.assign(size_t(B) * T * Dh, 0.f);
    nn::linear_backward(dl.data(), G + layout_.head_w[size_t(c)], G + layout_.head_b[size_t(c)],
                        wk.dlogits.data(), din, P + layout_.head_w[size_t(c)], B * T, Dh, V);
    for (size_t k = layers.size(); k-- > 0;) {
      const float* lin = k ? fw.dec[k - 1].out() : fw.frames.data();
      float* dx;
      if (k) {
        wk.dlayer[1].assign(size_t(B) * T * layers[k].D, 0.f);
        dx = wk.dlayer[1].data();
      } else {
        dx = wk.dframes.data();  // accumulates over channels
      }
      bilstm_backward(P, G, layers[k], fw.dec[k], wk.dec[k], wk.dlayer[0].data(), dx, lin,
                      bt.frame_mask.data(), B, T, alpha);
      if (k) std::swap(wk.dlayer[0], wk.dlayer[1]);
    }
  };
  const double loss = lstm_forward(cfg_, layout_, P, bt, train, rng, fw, out_logits, channel_backward);
  if (B == 0) return loss;

  // Back into the encoder.
  const int K = 2 * enc.back().H;
  wk.enc.resize(enc.size());
  wk.denc.assign(size_t(B) * W * K, 0.f);
  expand_words_backward(wk.denc.data(), wk.dframes.data(), fw.word_of.data(), B, W, T, K);
  std::swap(wk.dlayer[0], wk.denc);
  for (size_t k = enc.size(); k-- > 0;) {
    const float* lin = k ? fw.enc[k - 1].out() : fw.x.data();
    float* dx = nullptr;
    if (k) {
      wk.dlayer[1].assign(size_t(B) * W * enc[k].D, 0.f);
      dx = wk.dlayer[1].data();
    }
    bilstm_backward(P, G, enc[k], fw.enc[k], wk.enc[k], wk.dlayer[0].data(), dx, lin, bt.word_mask.data(), B,
                    W, alpha);
    if (k) std::swap(wk.dlayer[0], wk.dlayer[1]);
  }
  return loss;
}

}  // namespace upperface::train
