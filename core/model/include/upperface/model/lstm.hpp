// The LSTM baseline of the paper (section III.C): a bidirectional LSTM encoder over words, one
// bidirectional LSTM decoder per channel over frames, a dense softmax over the bins.
//
// Architecture (B IPUs, W words, T frames, L F0 frames per word, E text_dim, V bins):
//   word input   x[b,w] = [f0[b,w,:]·f0_mask (L) ; f0_mask[b,w,:] (L) ; text[b,w,:] (E)]   [B,W,2L+E]
//                (the contour is fed whole, as the authors' Keras code fed 100 F0 values per word;
//                the mask tells the word's length; --ablate speech zeroes the F0 values, --ablate
//                text the embedding)
//   encoder      per layer k: BiLSTM(enc_units[k]) over the real words -> LeakyReLU(0.01) -> dropout
//                (200 then 100 units: [B,W,400] then [B,W,200])
//   frames       frame t takes the encoding of the word it falls in (last word with word_pos <= t)  [B,T,200]
//   decoder c    per layer k: BiLSTM(dec_units[k]) over the real frames -> LeakyReLU -> dropout
//                (200 then 100 units), then Linear(200 -> V): logits [B,T,V] per channel
//   loss         mean cross-entropy over the 9 channels and the real frames
// The decoders do not read tokens_in: a bidirectional decoder labels every frame at once, so
// inference is the argmax per frame (no feedback of previous tokens).
//
// Checkpoint (safetensors, F32; `__metadata__.config` has format "upperface-lstm", version 1):
// each BiLSTM layer is named as PyTorch's nn.LSTM(bidirectional=True) of one layer names it, so a
// model trained in PyTorch loads as it is. With D the layer's input width and H its units:
//   encoder.lstm.{k}.weight_ih_l0[_reverse]     [4H,D]   gates stacked i,f,g,o
//   encoder.lstm.{k}.weight_hh_l0[_reverse]     [4H,H]
//   encoder.lstm.{k}.bias_ih_l0[_reverse]       [4H]
//   encoder.lstm.{k}.bias_hh_l0[_reverse]       [4H]
//   decoders.{c}.lstm.{k}.*                     same four per direction (c = 0..8 in channel order)
//   decoders.{c}.head.weight                    [V, 2·dec_units.back()]
//   decoders.{c}.head.bias                      [V]
// Encoder layer 0 has D = 2L+E, later layers D = 2·units of the layer before; decoder layer 0 has
// D = 2·enc_units.back().
// Config keys: format, version, arch ("lstm"), enc_units, dec_units, leaky_alpha, channels, bins,
// f0_frames_per_word, max_words, max_frames, text_dim, fps, f0_hop_s, f0_min_hz, f0_max_hz, au_max,
// rot_range_rad, dropout, ablate (list of "speech"/"text"), optional text_embedding, optional
// extensions (lstm_known_extensions(): the input extensions the baseline shares with the
// transformer, docs/model.md "Extensions"; a reader refuses any other name).
//
// This header is the inference half (config, weights, load, forward and logits); the training half,
// with the backward and the random initialisation, is train::LstmModel (upperface/train/lstm_model.hpp).
//
//   auto lstm = upperface::Lstm::load("assets/baseline-lstm.safetensors");
//   std::vector<float> logits = lstm->logits(batch);  // [B,C,T,V]
#pragma once
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/base/rng.hpp"
#include "upperface/model/batch.hpp"
#include "upperface/model/params.hpp"

namespace upperface {

// The extensions an LSTM checkpoint may name: those that change the inputs, not the architecture.
std::vector<std::string> lstm_known_extensions();

struct LstmConfig {
  std::vector<int> enc_units{200, 100};
  std::vector<int> dec_units{200, 100};
  double leaky_alpha = 0.01;
  int bins = 64;
  int f0_frames_per_word = 100;
  int max_words = 64;
  int max_frames = 124;
  int text_dim = 768;
  double fps = 24.0;
  double f0_hop_s = 0.005;
  double f0_min_hz = 50.0;
  double f0_max_hz = 550.0;
  double au_max = 5.0;
  double rot_range_rad = 0.5;
  double dropout = 0.1;
  bool ablate_speech = false;
  bool ablate_text = false;
  std::string text_embedding;  // empty: not recorded
  std::vector<std::string> extensions;  // optional key "extensions" (lstm_known_extensions())

  bool f0_relative() const;
  nlohmann::json to_json() const;
  // Throws FileError(source, ...) on a wrong format/version or a missing/invalid key.
  static LstmConfig from_json(const nlohmann::json& j, const std::filesystem::path& source);
  // The config of a checkpoint's `__metadata__.config` (throws FileError when absent or not JSON).
  static LstmConfig from_checkpoint(const std::filesystem::path& path);
};

// Where each tensor sits in the flat parameter buffer, in checkpoint order (the names above).
struct LstmLayout {
  struct BiLstm {  // one bidirectional layer: its widths and parameter offsets per direction
    int D = 0, H = 0;
    size_t w_ih[2], w_hh[2], b_ih[2], b_hh[2];
  };
  explicit LstmLayout(const LstmConfig& cfg);
  size_t size() const;  // floats in the buffer

  std::vector<ParamView> views;
  std::vector<BiLstm> enc;
  std::vector<std::vector<BiLstm>> dec;  // [channel][layer]
  std::vector<size_t> head_w, head_b;    // offsets per channel
};

// What the forward keeps of one bidirectional layer (a backward reads it).
struct LstmLayerCache {
  std::vector<float> gates[2], c[2], h[2];
  std::vector<float> y, act, keep, drop;  // [B,T,2H]: LSTM output, LeakyReLU, dropout mask, output
  bool dropped = false;
  const float* out() const { return dropped ? drop.data() : act.data(); }
};

struct LstmActivations {
  std::vector<float> x;              // [B,W,2L+E]
  std::vector<LstmLayerCache> enc;   // per encoder layer
  std::vector<LstmLayerCache> dec;   // per decoder layer, reused for every channel
  std::vector<int32_t> word_of;      // [B,T]
  std::vector<float> frames;         // [B,T,K]
  std::vector<float> logits, probs;  // [B*T,V] of the channel being run
  std::vector<float> weight;         // [B*T]
  std::vector<int32_t> target;       // [B*T]
};

// The forward over `batch` (after Batch::check_fits): returns the mean cross-entropy over channels and
// real frames, fills `a`, and with `out_logits` the logits [B,C,T,V]. With `train`, dropout is drawn
// from *rng. The decoder caches are reused by every channel, so what needs them (the backward) runs in
// `after_channel(c, out)`, called once channel c's decoder and loss have run (out: its last decoder
// layer's output [B,T,2H]).
double lstm_forward(const LstmConfig& cfg, const LstmLayout& layout, const float* params, const Batch& batch,
                    bool train, Rng* rng, LstmActivations& a, std::vector<float>* out_logits,
                    const std::function<void(int c, const float* out)>& after_channel = {});

// The LSTM baseline for inference: its config and weights, and logits in eval mode.
class Lstm {
 public:
  // `params` in LstmLayout(cfg)'s order (throws Error on a wrong size).
  Lstm(const LstmConfig& cfg, std::vector<float> params);
  // Reads a checkpoint with format "upperface-lstm" (throws FileError naming what is wrong).
  static std::unique_ptr<Lstm> load(const std::filesystem::path& path);

  const LstmConfig& cfg() const { return cfg_; }
  const std::vector<float>& params() const { return params_; }
  // Per-frame logits [B,C,T,V] in eval mode (what inference decodes).
  std::vector<float> logits(const Batch& batch);
  // A replica with its own activation buffers (one per worker thread).
  std::unique_ptr<Lstm> clone() const;

 private:
  LstmConfig cfg_;
  LstmLayout layout_;
  std::vector<float> params_;
  std::shared_ptr<LstmActivations> work_;
};

namespace train {
using upperface::LstmConfig;  // the trainer's name for it
}

}  // namespace upperface
