// The upper-face transformer of ../shared/spec/MODEL.md: config, checkpoint, forward pass, decoding.
//
//   auto model = upperface::Model::load("model.safetensors");   // validated against its config
//   upperface::IpuInputs ipu = ...;                              // one IPU: F0 slices, text, positions
//   upperface::Tokens tok = upperface::decode(model, ipu, {});   // greedy, KV-cached, (9, T)
//   upperface::Curves c = upperface::tokens_to_curves(model.config(), tok, {});  // OpenFace units
#pragma once
#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/base/types.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/frame_decoder.hpp"
#include "upperface/nn/tensor.hpp"
#include "upperface/nn/transformer.hpp"

namespace upperface {

class WordEmbeddings;
struct DecodePack;

inline constexpr const char* kModelFormat = "upperface-transformer";
inline constexpr int kModelVersion = 1;
inline constexpr int kF0Filters = 64;   // F0 encoder conv filters (fixed by the contract)
inline constexpr int kAurFilters = 64;  // AU/R decoder conv filters

// The extensions this reader knows (MODEL.md, "Extensions"; docs/model.md). A checkpoint whose
// config.extensions names any other is refused.
inline constexpr const char* kExtFrameDecoder = "frame_decoder";  // frame_decoder.hpp
// F0 read as semitones from a speaker's or recording's reference (normalise.hpp's
// normalise_f0_relative; docs/model.md, "Extensions"). No tensor changes.
inline constexpr const char* kExtF0Relative = "f0_relative";
// With frame_decoder: each frame also reads four F0 prominence features (frame_decoder.hpp's
// frame_prosody_features; docs/model.md, "Extensions"). Widens frame_decoder.conv.0 by 4 columns.
inline constexpr const char* kExtFrameProsody = "frame_prosody";
// With frame_decoder: each frame also reads a per-word prior, a fixed linear map of the word's
// unit-length embedding to the nine channels' expected response, fitted by ridge regression on the
// training corpus before training (frame_decoder.hpp's word_prior_forward; train/word_prior.hpp;
// docs/model.md, "Extensions"). Adds the word_prior.{weight,bias} tensors and widens
// frame_decoder.conv.0 by 9 * frame_words columns.
inline constexpr const char* kExtWordPrior = "word_prior";
std::vector<std::string> known_extensions();

// Every config key of the contract; defaults are the paper-sized model.
struct ModelConfig {
  int d_model = 64, n_heads = 4, d_ff = 400;
  int enc_layers = 4, cmam_layers = 4, dec_layers = 4;
  int bins = 64, f0_frames_per_word = 100, max_words = 64, max_frames = 124, text_dim = 768;
  double fps = 24.0, f0_hop_s = 0.005, f0_min_hz = 50.0, f0_max_hz = 550.0;
  double au_max = 5.0, rot_range_rad = 0.5, dropout = 0.1;
  std::string text_embedding;  // optional: the word-embedding source's name, empty when absent
  // Optional key "ablate" (docs/model.md, "Ablations"): parts the model was trained without.
  //   speech: the F0 input is zeroed;  text: the word embeddings are zeroed;
  //   cmam: no cmam.layers.* tensors, M = encoder output + (text_proj(text) + PE(word_pos));
  //   aur: no aur.conv.* tensors, aur.heads.{c} is [bins, d_model] applied to H_c directly.
  bool ablate_speech = false, ablate_text = false, ablate_cmam = false, ablate_aur = false;
  // Optional key "extensions": named computations beyond the paper's model, in the order given.
  std::vector<std::string> extensions;
  // frame_decoder's keys (written only with that extension): filters, taps (odd), convolutions.
  int frame_channels = 128, frame_kernel = 9, frame_layers = 3;
  // frame_words: M rows each frame reads, 2 (its word, the next) or 3 (and the previous word);
  // frame_text: 1 = each frame also reads its word's text embedding as given (frame_decoder.hpp).
  // Optional in a checkpoint's config (absent: 2 and 0), written only when not those.
  int frame_words = 2, frame_text = 0;
  // word_prior_vocab: with word_prior, the number of training word types stored in word_prior.vocab
  // (their unit-length embeddings); a word outside them is read as unknown (its embedding zeroed
  // in the text stream and the frame's own read, its prior kept; frame_decoder.hpp's
  // zero_unknown_words). Optional (absent: 0, no vocabulary), written only when not 0.
  int word_prior_vocab = 0;
  // word_prior_only: with word_prior, 1 = the text reaches the model only through each word's prior:
  // every embedding is read as zeros (the text stream and the frame's own read), as training with
  // --word-dropout 1 read every word. Optional (absent: 0), written only when 1.
  int word_prior_only = 0;
  nlohmann::json extra = nlohmann::json::object();  // keys this reader does not know, kept on save

  int bos() const { return bins; }
  bool has_extension(const std::string& name) const;
  bool frame_decoder() const { return has_extension(kExtFrameDecoder); }
  bool f0_relative() const { return has_extension(kExtF0Relative); }
  bool frame_prosody() const { return has_extension(kExtFrameProsody); }
  bool word_prior() const { return has_extension(kExtWordPrior); }
  std::vector<std::string> ablations() const;  // in the order speech, text, cmam, aur
  // Parses and checks every key (types, ranges, d_model % n_heads, the channel list).
  // Throws Error("config: ...") naming the key.
  static ModelConfig from_json(const nlohmann::json& j);
  nlohmann::json to_json() const;
};

// One row of the tensor table: the PyTorch state_dict name, its shape for a config, and what the
// shape is made of (for error messages).
struct ParamSpec {
  std::string name;
  Shape shape;
  std::string hint;   // "(bins+1, d_model)"
  size_t offset = 0;  // into the one parameter buffer, in floats
};
// The one table of tensor names and shapes, in state_dict order; offsets are contiguous.
std::vector<ParamSpec> param_table(const ModelConfig& cfg);
size_t param_count(const ModelConfig& cfg);

// Named views of every tensor inside one parameter buffer (the same layout serves gradients).
struct ChannelDecoderW {
  float* embed = nullptr;  // (bins+1, d)
  std::vector<nn::DecoderLayerW> layers;
};
struct ModelWeights {
  std::array<nn::LinearW, 3> f0_conv;  // (64, 1|64, 3), (64)
  nn::LinearW f0_proj;                 // (d, 64)
  nn::LinearW text_proj;               // (d, text_dim)
  std::vector<nn::EncoderLayerW> encoder;
  std::vector<nn::DecoderLayerW> cmam;
  std::array<ChannelDecoderW, kNumChannels> decoders;
  std::array<nn::LinearW, 3> aur_conv;              // (64, 9d|64, 3), (64); null when ablate_aur
  std::array<nn::LinearW, kNumChannels> aur_heads;  // (bins, 64), (bins); (bins, d) when ablate_aur
  FrameDecoderW frame;  // frame_decoder only (then decoders, aur_conv and aur_heads are null)
};
ModelWeights bind_weights(const ModelConfig& cfg, float* base);

// Refuses an embedding source whose name or dim differs from the checkpoint's text_embedding /
// text_dim (a checkpoint without text_embedding accepts any name of the right dim); the message
// starts with model_name.
void check_embeddings(const ModelConfig& cfg, const WordEmbeddings& emb,
                      const std::string& model_name = "model");

class Model {
 public:
  // Reads a checkpoint; refuses an unknown format/version, a missing or extra tensor, or a shape
  // that disagrees with the config (`got [17,32], expected [65,32] (bins+1, d_model)`).
  static Model load(const std::filesystem::path& path);
  static Model from_safetensors(const SafeTensors& st);
  // Random weights (PyTorch-like fan-in uniform init), reproducible from `seed`.
  static Model random(const ModelConfig& cfg, uint64_t seed);
  // Writes a checkpoint (F32, F16 or BF16) through a temporary file.
  void save(const std::filesystem::path& path, DType dtype = DType::F32) const;

  Model(Model&&) = default;
  Model& operator=(Model&&) = default;
  Model(const Model&) = delete;
  Model& operator=(const Model&) = delete;

  const ModelConfig& config() const { return cfg_; }
  nn::LayerDims dims() const { return {cfg_.d_model, cfg_.n_heads, cfg_.d_ff}; }
  const std::vector<float>& params() const { return params_; }
  // Writable parameters. Handing them out drops the packed decoding weights (decode_pack()), which
  // could no longer follow them: decoding then packs F32 copies per call.
  std::vector<float>& params() {
    pack_.reset();
    pack_dtype_ = "F32";
    return params_;
  }
  // The weights decoding reads, packed at load in each tensor's stored dtype (F16 and BF16 kept as
  // such, widened in registers; F32 as F32); null once params() was handed out for writing.
  const DecodePack* decode_pack() const { return pack_.get(); }
  // "F32", "F16", "BF16" or "mixed": the dtype the packed decoding weights are kept in ("F32" when
  // there are none).
  const std::string& decode_dtype() const { return pack_dtype_; }
  // "F16" or "F32": the dtype decoding keeps its self-attention caches in. F16 when the decoders'
  // self-attention projections are stored in F16 or BF16 and the machine runs the F16 cache kernels
  // (AVX-512, heads of 16); F32 otherwise, as with F32 checkpoints, or with DecodeOptions::f32_cache.
  std::string decode_cache_dtype() const;
  const ModelWeights& weights() const { return w_; }
  // check_embeddings(config(), emb, model_name).
  void check_embeddings(const WordEmbeddings& emb, const std::string& model_name = "model") const;

 private:
  explicit Model(ModelConfig cfg);
  void pack_for_decoding(const std::map<std::string, DType>& stored);
  ModelConfig cfg_;
  std::vector<float> params_;
  ModelWeights w_;
  std::shared_ptr<const DecodePack> pack_;
  std::string pack_dtype_ = "F32";
};

// Token matrix: one row per channel (AU01..RZ), one column per output frame.
using Tokens = Eigen::Matrix<int32_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// The inputs of one IPU (W word rows, possibly padded; T output frames), as MODEL.md defines them.
struct IpuInputs {
  nn::RowMat f0;              // (W, f0_frames_per_word): normalised F0 from each word's start
  nn::RowMat f0_mask;         // (W, f0_frames_per_word): 1 on real frames
  nn::RowMat text;            // (W, text_dim): word embeddings
  Eigen::VectorXf word_pos;   // (W): word start, in output frames from the IPU's start
  Eigen::VectorXf word_mask;  // (W): 1 on real words
  int frames = 0;             // T
  int words() const { return int(word_pos.size()); }
  // Throws Error when shapes disagree with each other or with the config.
  void check(const ModelConfig& cfg) const;
};

// ---- forward pass (teacher forcing) ----
// M (W, d): the cross-modality attention module's output.
nn::RowMat forward_memory(const Model& m, const IpuInputs& in);
// Logits (C*T, V), row c*T + t, for tokens_in (C, T) (BOS then targets shifted right). With the
// frame_decoder extension tokens_in only gives T: every frame is scored from M at once.
nn::RowMat forward_logits(const Model& m, const IpuInputs& in, const nn::RowMat& memory,
                          const Tokens& tokens_in);
// frame_decoder only: logits (C*T, V) of all T = in.frames frames from M.
nn::RowMat forward_frame_logits(const Model& m, const IpuInputs& in, const nn::RowMat& memory);

// ---- decoding ----
struct DecodeOptions {
  bool sample = false;       // false: greedy (argmax per channel)
  float temperature = 1.0f;  // sampling only; > 0
  float top_p = 1.0f;        // sampling only; nucleus mass in (0, 1]
  uint64_t seed = 0;         // sampling only; with the IPU's stream id, fixes every draw
  bool f32_cache = false;    // keep the self-attention caches in F32 whatever decode_cache_dtype() says
  // At most how many steps a channel decoder whose token repeated runs ahead with that token (no
  // further than the token has held; exact whatever the value: see decode_batch): -1 the default
  // (8), 0 never, else 1..kMaxRunAhead.
  int run_ahead = -1;
};
inline constexpr int kMaxRunAhead = 32;

// Free-running decoding of several IPUs in lockstep, one step for all at a time (a batch turns the
// per-step matrix-vector products into matrix products). KV caches for self-attention, cross-attention
// K/V of M computed once, causal AU/R convolutions with a 2-step history: a step costs O(t).
// streams[i] identifies IPU i's random stream (so a draw depends on seed, stream, step and channel,
// never on batching or threads); empty: 0, 1, 2, ...
// probs (optional): per IPU the model's own distribution over bins at every step, (C*T, V) with row
// c*T + t = softmax(logits) at temperature 1 (the model's uncertainty, whatever the decoding).
std::vector<Tokens> decode_batch(const Model& m, const std::vector<const IpuInputs*>& ipus,
                                 const DecodeOptions& opt, const std::vector<uint64_t>& streams = {},
                                 std::vector<nn::RowMat>* probs = nullptr);
Tokens decode(const Model& m, const IpuInputs& in, const DecodeOptions& opt, uint64_t stream = 0);
// The authors' way, for baselines and checks: re-runs the whole teacher-forced prefix at every step.
Tokens decode_naive(const Model& m, const IpuInputs& in, const DecodeOptions& opt, uint64_t stream = 0);

// Tokens [C,T] from per-frame logits [C,T,V] (a model that scores every frame at once, e.g. the LSTM
// baseline): argmax, or a draw by the sampler decode() uses, from (opt.seed, stream, t, c).
Tokens choose_tokens(const float* logits, int T, int V, const DecodeOptions& opt, uint64_t stream = 0);

// ---- units ----
struct RotationCentre {
  std::array<double, 3> rad{0.0, 0.0, 0.0};  // RX, RY, RZ added back after denormalising
};
// Tokens (9, T) -> curves at the model's fps in OpenFace units: value (k+0.5)/V denormalised
// (AU: x * au_max; R: (x - 0.5) * 2 * rot_range_rad + centre).
Curves tokens_to_curves(const ModelConfig& cfg, const Tokens& tokens, const RotationCentre& centre);
// MODEL.md's normalisation constants (normalise.hpp) of this checkpoint: F0 bounds, au_max, rot_range_rad.
NormParams norm_params(const ModelConfig& cfg);

}  // namespace upperface
