// The one prediction entry point, for every checkpoint that predicts curves: the transformer
// ("upperface-transformer") or the LSTM baseline ("upperface-lstm"), told apart by
// `__metadata__.config.format`.
//
//   auto p = upperface::Predictor::load("assets/baseline-lstm.safetensors");  // either format
//   auto emb = upperface::load_builtin_embeddings("assets");
//   upperface::Curves c = upperface::predict_curves(p, audio, words, emb, {});
//
// Both give the same kind of output: tokens per channel and frame (the transformer decodes them
// autoregressively; the LSTM takes the argmax, or a sample, of its per-frame logits), turned into
// curves in OpenFace units with the same rest rule between IPUs (utterance.hpp).
#pragma once
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "upperface/model/model.hpp"
#include "upperface/model/predict.hpp"

namespace upperface {

class Lstm;  // upperface/model/lstm.hpp

inline constexpr const char* kLstmFormat = "upperface-lstm";

class Predictor {
 public:
  // Reads the config's format and loads that architecture; every check of Model::load or
  // Lstm::load applies. Throws FileError naming the file (also for an unknown format).
  static Predictor load(const std::filesystem::path& path);
  explicit Predictor(Model transformer);
  explicit Predictor(std::unique_ptr<Lstm> lstm);
  Predictor(Predictor&&) noexcept;
  Predictor& operator=(Predictor&&) noexcept;
  ~Predictor();

  const std::string& format() const { return format_; }  // kModelFormat or kLstmFormat
  std::string arch() const;                              // "transformer" or "lstm"
  // The data keys every reader needs (bins, fps, F0 bounds and frames per word, text_dim,
  // text_embedding, max_words, max_frames, au_max, rot_range_rad, the input extensions such as
  // f0_relative). For the LSTM the transformer's layer sizes in it are meaningless.
  const ModelConfig& config() const { return cfg_; }
  // Throws Error when `emb` is not the source the checkpoint was trained with (name, dim).
  void check_embeddings(const WordEmbeddings& emb, const std::string& model_name = "model") const;

  const Model* transformer() const { return transformer_.get(); }
  const Lstm* lstm() const { return lstm_.get(); }

 private:
  std::string format_;
  ModelConfig cfg_;
  std::unique_ptr<Model> transformer_;
  std::unique_ptr<Lstm> lstm_;
};

// What `say`, `demo` and the viewer predict with for this checkpoint: a model that scores every frame
// at once (the frame_decoder extension, the LSTM baseline) shows the expectation of its distribution
// (UtteranceOptions::expected: no draws needed, no noise); an autoregressive transformer the mean of 8
// draws (demo_predict_options() in predict.hpp).
PredictOptions demo_predict_options(const Predictor& p);

// Decodes every IPU and writes `total_frames` frames of curves (join_ipus, utterance.hpp). IPU i uses
// random stream i, so results do not depend on threads or batching; IPUs run in lockstep_batches on
// opt.threads threads. Transformer: decode_batch (autoregressive, one step for all IPUs of a batch).
// LSTM: all frames of an IPU at once, greedy = argmax per frame, sampling = the transformer's sampler
// (temperature, top-p, the IPU's random stream). Progress counts decoded IPUs; a stop request throws
// Interrupted. IPUs must not overlap. probs (optional) receives the model's distribution over bins at
// every frame an IPU covers (softmax of the logits at temperature 1; zeros elsewhere), with each
// channel's value range (AU: 0..au_max; rotations: centre -+ rot_range_rad).
Curves decode_utterance(const Predictor& p, const std::vector<PlacedIpu>& ipus, long total_frames,
                        const UtteranceOptions& opt, const Progress& progress = {},
                        BinProbabilities* probs = nullptr);

// Speech + words in, the nine curves out: check_embeddings, prepare_ipus (predict.hpp), then the mean
// of opt.draws decode_utterance runs over the whole audio: ceil(duration * fps) frames. probs
// (optional): the model's per-frame distribution over bins (decode_utterance); f0_ref (optional):
// the F0 reference the inputs were computed with (f0_relative models).
Curves predict_curves(const Predictor& p, const Audio& audio, const Tier& words, const WordEmbeddings& emb,
                      const PredictOptions& opt, const Progress& progress = {},
                      BinProbabilities* probs = nullptr, F0Reference* f0_ref = nullptr);

// Receives the frames of an utterance as they become final, in order and without gaps: `chunk`
// holds frames [first, first + chunk.frames()).
using FrameSink = std::function<void(long first, const Curves& chunk)>;

// predict_curves for a listener that plays the face while it is computed: the IPUs are decoded one
// at a time in time order (every draw of an IPU before the next IPU), and once IPU i is decoded the
// frames up to its last one go to `sink` (the rest gap before it depends only on IPU i-1's last
// frame and IPU i's first); the frames after the last IPU follow at the end. Returns the whole
// curves, the same as predict_curves gives for the same options (IPU i still draws from random
// stream i), on one thread. A stop request throws Interrupted between IPUs.
Curves predict_curves_streamed(const Predictor& p, const Audio& audio, const Tier& words,
                               const WordEmbeddings& emb, const PredictOptions& opt, const FrameSink& sink,
                               const Progress& progress = {}, F0Reference* f0_ref = nullptr);

}  // namespace upperface
