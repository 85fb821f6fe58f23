// The LSTM baseline's inference half: config, parameter layout, checkpoint loading and the forward
// (see upperface/model/lstm.hpp; the backward is train/src/lstm_model.cpp).
#include "upperface/model/lstm.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/layers.hpp"
#include "upperface/nn/linear.hpp"

namespace upperface {

// ---- config ----

std::vector<std::string> lstm_known_extensions() { return {kExtF0Relative}; }

bool LstmConfig::f0_relative() const {
  return std::find(extensions.begin(), extensions.end(), kExtF0Relative) != extensions.end();
}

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
  if (!extensions.empty()) j["extensions"] = extensions;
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
    const auto units = [&](const char* key) {
      const auto& a = j.at(key);
      if (!a.is_array()) throw Error(std::string(key) + " = " + a.dump() + " is not a list of units");
      std::vector<int> u;
      for (const auto& x : a) u.push_back(json_int(x, key, 1, 4096));
      return u;
    };
    c.enc_units = units("enc_units");
    c.dec_units = units("dec_units");
    c.leaky_alpha = j.at("leaky_alpha").get<double>();
    c.bins = json_int(j.at("bins"), "bins", 2, 4096);
    c.f0_frames_per_word = json_int(j.at("f0_frames_per_word"), "f0_frames_per_word", 1, 10000);
    c.max_words = json_int(j.at("max_words"), "max_words", 1, 1 << 20);
    c.max_frames = json_int(j.at("max_frames"), "max_frames", 1, 1 << 24);
    c.text_dim = json_int(j.at("text_dim"), "text_dim", 0, 100000);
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
    if (j.contains("extensions")) {
      if (!j["extensions"].is_array())
        throw FileError(src, "config extensions " + j["extensions"].dump() + " is not a list of names");
      const auto known = lstm_known_extensions();
      for (const auto& e : j["extensions"]) {
        const std::string s = e.is_string() ? e.get<std::string>() : e.dump();
        if (std::find(known.begin(), known.end(), s) == known.end()) {
          std::string list;
          for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
          throw FileError(src, "config extension " + e.dump() +
                                   " is not one this program knows for the LSTM (" + list +
                                   "): a newer upperface wrote this checkpoint");
        }
        if (std::find(c.extensions.begin(), c.extensions.end(), s) == c.extensions.end())
          c.extensions.push_back(s);
      }
    }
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

LstmConfig LstmConfig::from_checkpoint(const std::filesystem::path& path) {
  auto st = SafeTensors::read(path);
  auto it = st.metadata().find("config");
  if (it == st.metadata().end()) throw FileError(path, "no __metadata__.config: not an upperface checkpoint");
  const nlohmann::json j = parse_json(it->second, path, "__metadata__.config is not valid JSON");
  return with_json_errors(path, [&] { return from_json(j, path); });
}

// ---- layout ----

LstmLayout::LstmLayout(const LstmConfig& cfg) {
  auto add_param = [&](const std::string& name, std::vector<int64_t> shape) {
    ParamView v{name, std::move(shape), 0};
    v.offset = size();
    views.push_back(std::move(v));
  };
  auto add_bilstm = [&](const std::string& prefix, int D, int H) {
    BiLstm L;
    L.D = D, L.H = H;
    for (int d = 0; d < 2; ++d) {
      const std::string suf = d ? "_l0_reverse" : "_l0";
      L.w_ih[d] = size(), add_param(prefix + ".weight_ih" + suf, {4 * H, D});
      L.w_hh[d] = size(), add_param(prefix + ".weight_hh" + suf, {4 * H, H});
      L.b_ih[d] = size(), add_param(prefix + ".bias_ih" + suf, {4 * H});
      L.b_hh[d] = size(), add_param(prefix + ".bias_hh" + suf, {4 * H});
    }
    return L;
  };
  int D = 2 * cfg.f0_frames_per_word + cfg.text_dim;
  for (size_t k = 0; k < cfg.enc_units.size(); ++k) {
    enc.push_back(add_bilstm("encoder.lstm." + std::to_string(k), D, cfg.enc_units[k]));
    D = 2 * cfg.enc_units[k];
  }
  const int K = D;
  dec.resize(kNumChannels);
  for (int c = 0; c < kNumChannels; ++c) {
    int Dd = K;
    for (size_t k = 0; k < cfg.dec_units.size(); ++k) {
      dec[size_t(c)].push_back(
          add_bilstm("decoders." + std::to_string(c) + ".lstm." + std::to_string(k), Dd, cfg.dec_units[k]));
      Dd = 2 * cfg.dec_units[k];
    }
    head_w.push_back(size());
    add_param("decoders." + std::to_string(c) + ".head.weight", {cfg.bins, Dd});
    head_b.push_back(head_w.back() + size_t(cfg.bins) * size_t(Dd));
    add_param("decoders." + std::to_string(c) + ".head.bias", {cfg.bins});
  }
}

size_t LstmLayout::size() const {
  return views.empty() ? size_t(0) : views.back().offset + views.back().numel();
}

// ---- forward ----

namespace {
void bilstm_forward(const float* P, const LstmLayout::BiLstm& L, LstmLayerCache& k, const float* x,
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
    nn::LstmDims dims{B, T, L.D, H, d == 1, 2 * H};
    nn::lstm_forward(k.y.data() + d * H, k.gates[d].data(), k.c[d].data(), k.h[d].data(), x, mask,
                     P + L.w_ih[d], P + L.w_hh[d], P + L.b_ih[d], P + L.b_hh[d], dims);
  }
  nn::leaky_relu_forward(k.act.data(), k.y.data(), k.y.size(), float(alpha));
  k.dropped = train && p > 0;
  if (k.dropped) {
    k.keep.resize(k.act.size());
    k.drop.resize(k.act.size());
    nn::dropout_forward(k.drop.data(), k.keep.data(), k.act.data(), k.act.size(), p, *rng);
  }
}
}  // namespace

double lstm_forward(const LstmConfig& cfg, const LstmLayout& layout, const float* P, const Batch& bt,
                    bool train, Rng* rng, LstmActivations& wk, std::vector<float>* out_logits,
                    const std::function<void(int c, const float* out)>& after_channel) {
  bt.check_fits(cfg.f0_frames_per_word, cfg.text_dim, cfg.bins);
  const int B = bt.B, W = bt.W, L = bt.L, E = bt.E, T = bt.T, V = cfg.bins, C = kNumChannels;
  const double p = cfg.dropout;
  const double alpha = cfg.leaky_alpha;
  if (B == 0) return 0.0;

  // Word inputs [B,W,2L+E].
  const int Din = 2 * L + E;
  wk.x.assign(size_t(B) * W * Din, 0.f);
  for (size_t bw = 0; bw < size_t(B) * W; ++bw) {
    float* x = wk.x.data() + bw * Din;
    for (int i = 0; i < L; ++i) {
      const float m = bt.f0_mask[bw * L + i];
      x[i] = cfg.ablate_speech ? 0.f : bt.f0[bw * L + i] * m;
      x[L + i] = m;
    }
    if (!cfg.ablate_text) std::copy_n(bt.text.data() + bw * E, E, x + 2 * L);
  }

  // Encoder over words.
  const auto& enc = layout.enc;
  wk.enc.resize(enc.size());
  const float* in = wk.x.data();
  for (size_t k = 0; k < enc.size(); ++k) {
    bilstm_forward(P, enc[k], wk.enc[k], in, bt.word_mask.data(), B, W, train, p, alpha, rng);
    in = wk.enc[k].out();
  }
  const int K = 2 * enc.back().H;

  // Frames take their word's encoding.
  wk.word_of.resize(size_t(B) * T);
  word_of_frames(wk.word_of.data(), bt);
  wk.frames.resize(size_t(B) * T * K);
  nn::expand_words_forward(wk.frames.data(), in, wk.word_of.data(), B, W, T, K);

  // Loss weights: mean over channels and real frames.
  const double terms = bt.loss_terms();
  wk.weight.resize(size_t(B) * T);
  for (size_t i = 0; i < wk.weight.size(); ++i)
    wk.weight[i] = terms > 0 ? float(bt.frame_mask[i] / terms) : 0.f;
  if (out_logits) out_logits->assign(size_t(B) * C * T * V, 0.f);

  double loss = 0;
  wk.dec.resize(cfg.dec_units.size());
  for (int c = 0; c < C; ++c) {
    const auto& layers = layout.dec[size_t(c)];
    const float* din = wk.frames.data();
    for (size_t k = 0; k < layers.size(); ++k) {
      bilstm_forward(P, layers[k], wk.dec[k], din, bt.frame_mask.data(), B, T, train, p, alpha, rng);
      din = wk.dec[k].out();
    }
    const int Dh = 2 * layers.back().H;
    wk.logits.resize(size_t(B) * T * V);
    nn::linear_forward(wk.logits.data(), din, P + layout.head_w[size_t(c)], P + layout.head_b[size_t(c)],
                       B * T, Dh, V);
    if (out_logits)
      for (int b = 0; b < B; ++b)
        std::copy_n(wk.logits.data() + size_t(b) * T * V, size_t(T) * V,
                    out_logits->data() + (size_t(b) * C + c) * T * V);
    wk.target.resize(size_t(B) * T);
    for (int b = 0; b < B; ++b)
      std::copy_n(bt.targets.data() + (size_t(b) * C + c) * T, T, wk.target.data() + size_t(b) * T);
    wk.probs.resize(wk.logits.size());
    loss += nn::softmax_cross_entropy_forward(wk.probs.data(), wk.logits.data(), wk.target.data(),
                                              wk.weight.data(), B * T, V);
    if (after_channel) after_channel(c, din);
  }
  return loss;
}

// ---- the inference model ----

Lstm::Lstm(const LstmConfig& cfg, std::vector<float> params)
    : cfg_(cfg), layout_(cfg), params_(std::move(params)), work_(std::make_shared<LstmActivations>()) {
  if (params_.size() != layout_.size())
    throw Error("LSTM parameters: got " + std::to_string(params_.size()) + " floats, expected " +
                std::to_string(layout_.size()) + " for this config");
}

std::unique_ptr<Lstm> Lstm::load(const std::filesystem::path& path) {
  const LstmConfig cfg = LstmConfig::from_checkpoint(path);
  const LstmLayout layout(cfg);
  check_params(path, layout.views, "lstm");  // before the config-sized allocation
  std::vector<float> params(layout.size(), 0.f);
  read_params(path, layout.views, params.data(), "lstm");
  return std::make_unique<Lstm>(cfg, std::move(params));
}

std::vector<float> Lstm::logits(const Batch& batch) {
  std::vector<float> out;
  lstm_forward(cfg_, layout_, params_.data(), batch, false, nullptr, *work_, &out);
  return out;
}

std::unique_ptr<Lstm> Lstm::clone() const {
  auto m = std::make_unique<Lstm>(*this);
  m->work_ = std::make_shared<LstmActivations>();  // own activations
  return m;
}

}  // namespace upperface
