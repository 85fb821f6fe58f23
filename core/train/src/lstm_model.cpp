// The LSTM baseline: forward, backward, config and checkpoint (see upperface/train/lstm_model.hpp).
#include <algorithm>
#include <cmath>

#include "train_safetensors.hpp"
#include "upperface/base/error.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/layers.hpp"
#include "upperface/train/lstm_model.hpp"

namespace upperface::train {

// ---- config ----

nlohmann::json LstmConfig::to_json() const {
  nlohmann::json channels = nlohmann::json::array();
  for (const auto& ci : kChannelTable) channels.push_back(std::string(ci.name));
  nlohmann::json ablate = nlohmann::json::array();
  if (ablate_speech) ablate.push_back("speech");
  if (ablate_text) ablate.push_back("text");
  nlohmann::json j = {{"format", "upperface-lstm"},
                      {"version", 1},
                      {"arch", "lstm"},
                      {"enc_units", enc_units},
                      {"dec_units", dec_units},
                      {"leaky_alpha", leaky_alpha},
                      {"channels", channels},
                      {"bins", bins},
                      {"f0_frames_per_word", f0_frames_per_word},
                      {"max_words", max_words},
                      {"max_frames", max_frames},
                      {"text_dim", text_dim},
                      {"fps", fps},
                      {"f0_hop_s", f0_hop_s},
                      {"f0_min_hz", f0_min_hz},
                      {"f0_max_hz", f0_max_hz},
                      {"au_max", au_max},
                      {"rot_range_rad", rot_range_rad},
                      {"dropout", dropout},
                      {"ablate", ablate}};
  if (!text_embedding.empty()) j["text_embedding"] = text_embedding;
  return j;
}

LstmConfig LstmConfig::from_json(const nlohmann::json& j, const std::filesystem::path& src) {
  if (!j.is_object()) throw FileError(src, "config is not a JSON object");
  const std::string fmt = j.value("format", std::string());
  if (fmt != "upperface-lstm")
    throw FileError(src, "config format is '" + fmt + "', expected 'upperface-lstm'");
  if (j.value("version", -1) != 1)
    throw FileError(src, "config version " + j.value("version", nlohmann::json()).dump() +
                             " is not supported (this program reads version 1)");
  LstmConfig c;
  try {
    c.enc_units = j.at("enc_units").get<std::vector<int>>();
    c.dec_units = j.at("dec_units").get<std::vector<int>>();
    c.leaky_alpha = j.at("leaky_alpha").get<double>();
    c.bins = j.at("bins").get<int>();
    c.f0_frames_per_word = j.at("f0_frames_per_word").get<int>();
    c.max_words = j.at("max_words").get<int>();
    c.max_frames = j.at("max_frames").get<int>();
    c.text_dim = j.at("text_dim").get<int>();
    c.fps = j.at("fps").get<double>();
    c.f0_hop_s = j.at("f0_hop_s").get<double>();
    c.f0_min_hz = j.at("f0_min_hz").get<double>();
    c.f0_max_hz = j.at("f0_max_hz").get<double>();
    c.au_max = j.at("au_max").get<double>();
    c.rot_range_rad = j.at("rot_range_rad").get<double>();
    c.dropout = j.at("dropout").get<double>();
    for (const auto& a : j.value("ablate", nlohmann::json::array())) {
      const auto s = a.get<std::string>();
      if (s == "speech")
        c.ablate_speech = true;
      else if (s == "text")
        c.ablate_text = true;
      else
        throw FileError(src, "config ablate '" + s + "' is not one of speech, text");
    }
    c.text_embedding = j.value("text_embedding", std::string());
    const auto ch = j.at("channels").get<std::vector<std::string>>();
    if (ch.size() != size_t(kNumChannels)) throw FileError(src, "config channels must list the 9 channels");
    for (int i = 0; i < kNumChannels; ++i)
      if (ch[size_t(i)] != name(channel_at(i)))
        throw FileError(src, "config channel " + std::to_string(i) + " is '" + ch[size_t(i)] +
                                 "', expected " + std::string(name(channel_at(i))));
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(src, std::string("config: ") + e.what());
  }
  auto bad = [&](bool b, const std::string& what) {
    if (b) throw FileError(src, "config: " + what);
  };
  bad(c.enc_units.empty() || c.dec_units.empty(), "enc_units and dec_units need at least one layer");
  for (int u : c.enc_units) bad(u < 1 || u > 4096, "enc_units must be 1..4096");
  for (int u : c.dec_units) bad(u < 1 || u > 4096, "dec_units must be 1..4096");
  bad(c.bins < 2 || c.bins > 4096, "bins must be 2..4096");
  bad(c.f0_frames_per_word < 1 || c.f0_frames_per_word > 10000, "f0_frames_per_word must be 1..10000");
  bad(c.text_dim < 0 || c.text_dim > 100000, "text_dim must be 0..100000");
  bad(c.max_words < 1 || c.max_frames < 1, "max_words and max_frames must be positive");
  bad(!(c.dropout >= 0 && c.dropout < 1), "dropout must be in [0,1)");
  bad(!(c.fps > 0), "fps must be positive");
  return c;
}

// ---- layer bookkeeping ----

namespace {
struct BiLstmCache {
  std::vector<float> gates[2], c[2], h[2];
  std::vector<float> y, act, keep, drop;  // [B,T,2H]: LSTM output, LeakyReLU, dropout mask, output
  std::vector<float> dgates, scratch, dy, dact;
  bool dropped = false;
  const float* out() const { return dropped ? drop.data() : act.data(); }
};
}  // namespace

struct LstmModel::Work {
  std::vector<float> x;                       // [B,W,2L+E]
  std::vector<BiLstmCache> enc;               // per encoder layer
  std::vector<BiLstmCache> dec;               // per decoder layer, reused for every channel
  std::vector<int32_t> word_of;               // [B,T]
  std::vector<float> frames;                  // [B,T,K]
  std::vector<float> dframes;                 // [B,T,K]
  std::vector<float> denc;                    // [B,W,K]
  std::vector<float> dlayer[2];               // gradient between layers (ping-pong)
  std::vector<float> logits, probs, dlogits;  // [B*T,V]
  std::vector<float> weight;                  // [B*T]
  std::vector<int32_t> target;                // [B*T]
};

namespace {
void bilstm_forward(const TrainableModel&, const float* P, const auto& L, BiLstmCache& k, const float* x,
                    const float* mask, int B, int T, bool train, double p, double alpha, Rng* rng) {
  const size_t n1 = size_t(B) * T;
  const int H = L.H;
  for (int d = 0; d < 2; ++d) {
    k.gates[d].resize(n1 * 4 * H);
    k.c[d].resize(n1 * H);
    k.h[d].resize(n1 * H);
  }
  k.y.resize(n1 * 2 * H);
  k.act.resize(n1 * 2 * H);
  for (int d = 0; d < 2; ++d) {
    LstmDims dims{B, T, L.D, H, d == 1, 2 * H};
    lstm_forward(k.y.data() + d * H, k.gates[d].data(), k.c[d].data(), k.h[d].data(), x, mask, P + L.w_ih[d],
                 P + L.w_hh[d], P + L.b_ih[d], P + L.b_hh[d], dims);
  }
  leaky_relu_forward(k.act.data(), k.y.data(), k.y.size(), float(alpha));
  k.dropped = train && p > 0;
  if (k.dropped) {
    k.keep.resize(k.act.size());
    k.drop.resize(k.act.size());
    dropout_forward(k.drop.data(), k.keep.data(), k.act.data(), k.act.size(), p, *rng);
  }
}

// dout: gradient w.r.t. the layer's output [B,T,2H]; dx (may be null) receives += dL/dx.
void bilstm_backward(const float* P, float* G, const auto& L, BiLstmCache& k, const float* dout, float* dx,
                     const float* x, const float* mask, int B, int T, double alpha) {
  const size_t n = k.y.size();
  const int H = L.H;
  k.dact.assign(n, 0.f);
  if (k.dropped)
    dropout_backward(k.dact.data(), dout, k.keep.data(), n);
  else
    std::copy(dout, dout + n, k.dact.begin());
  k.dy.assign(n, 0.f);
  leaky_relu_backward(k.dy.data(), k.dact.data(), k.y.data(), n, float(alpha));
  k.dgates.resize(size_t(B) * T * 4 * H);
  k.scratch.resize(size_t(2) * B * H);
  for (int d = 0; d < 2; ++d) {
    LstmDims dims{B, T, L.D, H, d == 1, 2 * H};
    lstm_backward(dx, G + L.w_ih[d], G + L.w_hh[d], G + L.b_ih[d], G + L.b_hh[d], k.dy.data() + d * H,
                  k.gates[d].data(), k.c[d].data(), k.h[d].data(), x, mask, P + L.w_ih[d], P + L.w_hh[d],
                  k.dgates.data(), k.scratch.data(), dims);
  }
}
}  // namespace

LstmModel::LstmModel(const LstmConfig& cfg, uint64_t seed) : cfg_(cfg), work_(std::make_shared<Work>()) {
  auto add_bilstm = [&](const std::string& prefix, int D, int H) {
    BiLstm L;
    L.D = D, L.H = H;
    for (int d = 0; d < 2; ++d) {
      const std::string suf = d ? "_l0_reverse" : "_l0";
      auto off = [&] { return views_.empty() ? size_t(0) : views_.back().offset + views_.back().numel(); };
      L.w_ih[d] = off(), add_param(prefix + ".weight_ih" + suf, {4 * H, D});
      L.w_hh[d] = off(), add_param(prefix + ".weight_hh" + suf, {4 * H, H});
      L.b_ih[d] = off(), add_param(prefix + ".bias_ih" + suf, {4 * H});
      L.b_hh[d] = off(), add_param(prefix + ".bias_hh" + suf, {4 * H});
    }
    return L;
  };
  int D = 2 * cfg.f0_frames_per_word + cfg.text_dim;
  for (size_t k = 0; k < cfg.enc_units.size(); ++k) {
    enc_.push_back(add_bilstm("encoder.lstm." + std::to_string(k), D, cfg.enc_units[k]));
    D = 2 * cfg.enc_units[k];
  }
  const int K = D;
  dec_.resize(kNumChannels);
  for (int c = 0; c < kNumChannels; ++c) {
    int Dd = K;
    for (size_t k = 0; k < cfg.dec_units.size(); ++k) {
      dec_[size_t(c)].push_back(
          add_bilstm("decoders." + std::to_string(c) + ".lstm." + std::to_string(k), Dd, cfg.dec_units[k]));
      Dd = 2 * cfg.dec_units[k];
    }
    head_w_.push_back(views_.back().offset + views_.back().numel());
    add_param("decoders." + std::to_string(c) + ".head.weight", {cfg.bins, Dd});
    head_b_.push_back(head_w_.back() + size_t(cfg.bins) * size_t(Dd));
    add_param("decoders." + std::to_string(c) + ".head.bias", {cfg.bins});
  }
  finish_params();
  // Initialisation.
  Rng rng(seed);
  auto fill = [&](size_t off, size_t n, double a) {
    for (size_t i = 0; i < n; ++i) params_[off + i] = float((2 * rng.uniform() - 1) * a);
  };
  auto init_bilstm = [&](const BiLstm& L) {
    const double a = 1.0 / std::sqrt(double(L.H));
    for (int d = 0; d < 2; ++d) {
      fill(L.w_ih[d], size_t(4) * L.H * L.D, a);
      fill(L.w_hh[d], size_t(4) * L.H * L.H, a);
      fill(L.b_ih[d], size_t(4) * L.H, a);
      fill(L.b_hh[d], size_t(4) * L.H, a);
      for (int j = 0; j < L.H; ++j) params_[L.b_ih[d] + size_t(L.H) + j] = 1.f;  // forget gate remembers
    }
  };
  for (const auto& L : enc_) init_bilstm(L);
  for (int c = 0; c < kNumChannels; ++c) {
    for (const auto& L : dec_[size_t(c)]) init_bilstm(L);
    const int Dd = 2 * cfg.dec_units.back();
    fill(head_w_[size_t(c)], size_t(cfg.bins) * Dd, 1.0 / std::sqrt(double(Dd)));
    fill(head_b_[size_t(c)], size_t(cfg.bins), 1.0 / std::sqrt(double(Dd)));
  }
}

std::unique_ptr<LstmModel> LstmModel::load(const std::filesystem::path& path) {
  auto st = detail::SafeTensors::read(path);
  auto it = st.metadata().find("config");
  if (it == st.metadata().end()) throw FileError(path, "no __metadata__.config: not an upperface checkpoint");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(it->second);
  } catch (const std::exception& e) {
    throw FileError(path, std::string("__metadata__.config is not valid JSON: ") + e.what());
  }
  auto m = std::make_unique<LstmModel>(LstmConfig::from_json(j, path), 0);
  m->load_params(path);
  return m;
}

std::unique_ptr<TrainableModel> LstmModel::clone() const {
  auto m = std::make_unique<LstmModel>(*this);
  m->work_ = std::make_shared<Work>();  // own activations
  std::fill(m->grads_.begin(), m->grads_.end(), 0.f);
  return m;
}

void LstmModel::check_batch(const Batch& b) const {
  b.check_fits(cfg_.f0_frames_per_word, cfg_.text_dim, cfg_.bins);
}

double LstmModel::forward_backward(const Batch& batch, bool train, Rng& rng) {
  return run(batch, train, train, &rng, nullptr);
}

std::vector<float> LstmModel::logits(const Batch& batch) {
  std::vector<float> out;
  run(batch, false, false, nullptr, &out);
  return out;
}

double LstmModel::run(const Batch& bt, bool train, bool backward, Rng* rng, std::vector<float>* out_logits) {
  check_batch(bt);
  Work& wk = *work_;
  const int B = bt.B, W = bt.W, L = bt.L, E = bt.E, T = bt.T, V = cfg_.bins, C = kNumChannels;
  const float* P = params_.data();
  float* G = grads_.data();
  const double p = cfg_.dropout;
  const double alpha = cfg_.leaky_alpha;
  if (B == 0) return 0.0;

  // Word inputs [B,W,2L+E].
  const int Din = 2 * L + E;
  wk.x.assign(size_t(B) * W * Din, 0.f);
  for (size_t bw = 0; bw < size_t(B) * W; ++bw) {
    float* x = wk.x.data() + bw * Din;
    for (int i = 0; i < L; ++i) {
      const float m = bt.f0_mask[bw * L + i];
      x[i] = cfg_.ablate_speech ? 0.f : bt.f0[bw * L + i] * m;
      x[L + i] = m;
    }
    if (!cfg_.ablate_text) std::copy_n(bt.text.data() + bw * E, E, x + 2 * L);
  }

  // Encoder over words.
  wk.enc.resize(enc_.size());
  const float* in = wk.x.data();
  for (size_t k = 0; k < enc_.size(); ++k) {
    bilstm_forward(*this, P, enc_[k], wk.enc[k], in, bt.word_mask.data(), B, W, train, p, alpha, rng);
    in = wk.enc[k].out();
  }
  const int K = 2 * enc_.back().H;

  // Frames take their word's encoding.
  wk.word_of.resize(size_t(B) * T);
  word_of_frames(wk.word_of.data(), bt);
  wk.frames.resize(size_t(B) * T * K);
  expand_words_forward(wk.frames.data(), in, wk.word_of.data(), B, W, T, K);
  if (backward) wk.dframes.assign(wk.frames.size(), 0.f);

  // Loss weights: mean over channels and real frames.
  const double terms = bt.loss_terms();
  wk.weight.resize(size_t(B) * T);
  for (size_t i = 0; i < wk.weight.size(); ++i)
    wk.weight[i] = terms > 0 ? float(bt.frame_mask[i] / terms) : 0.f;
  if (out_logits) out_logits->assign(size_t(B) * C * T * V, 0.f);

  double loss = 0;
  wk.dec.resize(cfg_.dec_units.size());
  for (int c = 0; c < C; ++c) {
    const auto& layers = dec_[size_t(c)];
    const float* din = wk.frames.data();
    for (size_t k = 0; k < layers.size(); ++k) {
      bilstm_forward(*this, P, layers[k], wk.dec[k], din, bt.frame_mask.data(), B, T, train, p, alpha, rng);
      din = wk.dec[k].out();
    }
    const int Dh = 2 * layers.back().H;
    wk.logits.resize(size_t(B) * T * V);
    nn::linear_forward(wk.logits.data(), din, P + head_w_[size_t(c)], P + head_b_[size_t(c)], B * T, Dh, V);
    if (out_logits)
      for (int b = 0; b < B; ++b)
        std::copy_n(wk.logits.data() + size_t(b) * T * V, size_t(T) * V,
                    out_logits->data() + (size_t(b) * C + c) * T * V);
    wk.target.resize(size_t(B) * T);
    for (int b = 0; b < B; ++b)
      std::copy_n(bt.targets.data() + (size_t(b) * C + c) * T, T, wk.target.data() + size_t(b) * T);
    wk.probs.resize(wk.logits.size());
    loss += softmax_cross_entropy_forward(wk.probs.data(), wk.logits.data(), wk.target.data(),
                                          wk.weight.data(), B * T, V);
    if (!backward) continue;
    // Backward through this channel's decoder (channels share nothing but the frame encodings).
    wk.dlogits.assign(wk.logits.size(), 0.f);
    softmax_cross_entropy_backward(wk.dlogits.data(), wk.probs.data(), wk.target.data(), wk.weight.data(),
                                   B * T, V, 1.f);
    auto& dl = wk.dlayer[0];
    dl.assign(size_t(B) * T * Dh, 0.f);
    nn::linear_backward(dl.data(), G + head_w_[size_t(c)], G + head_b_[size_t(c)], wk.dlogits.data(), din,
                        P + head_w_[size_t(c)], B * T, Dh, V);
    for (size_t k = layers.size(); k-- > 0;) {
      const float* lin = k ? wk.dec[k - 1].out() : wk.frames.data();
      float* dx;
      if (k) {
        wk.dlayer[1].assign(size_t(B) * T * layers[k].D, 0.f);
        dx = wk.dlayer[1].data();
      } else {
        dx = wk.dframes.data();  // accumulates over channels
      }
      bilstm_backward(P, G, layers[k], wk.dec[k], wk.dlayer[0].data(), dx, lin, bt.frame_mask.data(), B, T,
                      alpha);
      if (k) std::swap(wk.dlayer[0], wk.dlayer[1]);
    }
  }
  if (!backward) return loss;

  // Back into the encoder.
  wk.denc.assign(size_t(B) * W * K, 0.f);
  expand_words_backward(wk.denc.data(), wk.dframes.data(), wk.word_of.data(), B, W, T, K);
  std::swap(wk.dlayer[0], wk.denc);
  for (size_t k = enc_.size(); k-- > 0;) {
    const float* lin = k ? wk.enc[k - 1].out() : wk.x.data();
    float* dx = nullptr;
    if (k) {
      wk.dlayer[1].assign(size_t(B) * W * enc_[k].D, 0.f);
      dx = wk.dlayer[1].data();
    }
    bilstm_backward(P, G, enc_[k], wk.enc[k], wk.dlayer[0].data(), dx, lin, bt.word_mask.data(), B, W, alpha);
    if (k) std::swap(wk.dlayer[0], wk.dlayer[1]);
  }
  return loss;
}

}  // namespace upperface::train
