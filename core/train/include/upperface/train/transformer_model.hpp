// The upper-face transformer of MODEL.md as a TrainableModel: its parameters are exactly the checkpoint's
// tensor table (param_table in model.hpp), so save() writes a file that Model::load reads.
//
//   upperface::ModelConfig cfg;  cfg.text_dim = 100;
//   upperface::train::TransformerModel m(cfg, /*seed=*/1);
//   m.zero_grads();
//   double loss = m.forward_backward(batch, /*train=*/true, rng);  // mean CE, gradients added to grads()
//   m.save("model.safetensors");                                    // upperface::Model::load reads it
//
// Teacher-forced over a padded Batch (B IPUs, W words, L F0 frames, T frames, E text_dim, V bins):
//   F0 encoder  [B*W*L,1] -> 3 masked "same" convs + ReLU -> masked mean [B*W,64] -> Linear [B*W,d]
//   z           + PE(word_pos), dropout, enc_layers encoder layers (word padding mask)       [B*W,d]
//   t           Linear(text) + PE(word_pos), dropout, cmam_layers CMAM layers over z  -> M  [B*W,d]
//   decoder c   Embedding(tokens_in[:,c]) * sqrt(d) + PE(frame), dropout, dec_layers causal
//               decoder layers with cross-attention to M                              -> H_c [B*T,d]
//   AU/R        3 causal convs + ReLU over [H_1..H_9] [B*T,9d] -> [B*T,64], a head per channel [B*T,V]
//   loss        mean cross-entropy over the 9 channels and the real frames
// Dropout (cfg.dropout, training only): after each PE sum (z, t, every decoder input) and inside every
// transformer layer as PyTorch's (attention output, FFN hidden, FFN output); none in the F0-encoder and
// AU/R convolutions. Ablations as in ModelConfig. A batch is run in chunks of a few IPUs so that the
// activations kept for the backward stay small whatever the batch size.
#pragma once
#include <memory>
#include <vector>

#include "upperface/model/model.hpp"
#include "upperface/model/tensor_io.hpp"
#include "upperface/train/trainable.hpp"

namespace upperface::train {
class TextNeighbours;
class WordPrior;
}

namespace upperface::train {

class TransformerModel : public TrainableModel {
 public:
  // Parameters from Model::random(cfg, seed) (PyTorch-like fan-in init).
  TransformerModel(const ModelConfig& cfg, uint64_t seed);
  // Reads a checkpoint (Model::load's checks) as a trainable model.
  static std::unique_ptr<TransformerModel> load(const std::filesystem::path& path);

  std::string arch() const override { return "transformer"; }
  nlohmann::json config() const override { return cfg_.to_json(); }
  const ModelConfig& cfg() const { return cfg_; }
  double forward_backward(const Batch& batch, bool train, Rng& rng) override;
  std::vector<float> logits(const Batch& batch) override;
  std::unique_ptr<TrainableModel> clone() const override;
  // The neighbours that neighbour substitution (config key "text_swap") draws from; clones share
  // them. Without them (or with text_swap 0) training sees every word's own embedding.
  void set_text_neighbours(std::shared_ptr<const TextNeighbours> nb) { neighbours_ = std::move(nb); }
  // The word_prior extension's fit (word_prior.hpp); clones share it. Training then reads the
  // out-of-fold prior of every word the fit was made from; evaluation and inference read the stored
  // word_prior tensors, which write_params sets to the fit (a resumed run keeps its own). Throws Error
  // without the extension or when the fit's dimension is not text_dim.
  void set_word_prior(std::shared_ptr<const WordPrior> wp, bool write_params);
  // The low-rank text read (config key "text_rank" = R > 0, training only): every weight that reads
  // a word's text embedding (text_proj.weight, and with frame_text the first frame-decoder
  // convolution's embedding columns at every tap), stacked as rows over the embedding's dimensions,
  // is replaced by its best rank-R approximation, so that the model reads each word through one
  // shared R-dimensional projection of its embedding. Without the key: nothing.
  void constrain_params() override;

  // Eval-mode memory M [B,W,d] and logits [B,C,T,V] of a batch, and its mean loss.
  struct Outputs {
    std::vector<float> memory, logits;
    double loss = 0;
  };
  Outputs outputs(const Batch& batch);

  // IPUs per chunk (see above); 4 keeps a chunk's activations near 200 MB at T = 124.
  static constexpr int kChunkIpus = 4;

 private:
  struct Work;
  // One chunk: mean-loss contribution with weights 1/loss_terms (the whole batch's). Backward when grads.
  double run_chunk(const Batch& bt, double loss_terms, bool train, bool backward, Rng* rng, Outputs* out,
                   int out_b0, int out_W, int out_T);
  double run(const Batch& batch, bool train, bool backward, Rng* rng, Outputs* out);
  // The stages of run_chunk, over the named buffers of Work:
  //   forward_memory   F0 encoder, encoder, text stream, CMAM          -> mem (B*W, d)
  //   prepare_targets  decoder inputs (token dropout), targets, frame weights
  //   forward_decoders nine channel decoders + AU/R decoder            -> logits (C, B*T, V), CE
  //   forward_frames   the frame_decoder extension over mem            -> logits (C, B*T, V), CE
  //   memory_terms     training-only terms on M                        -> dmem_terms
  // and the backward in reverse: channel_loss_backward (dlogits), backward_decoders or backward_frames
  // (dmem), backward_memory (every parameter below M).
  void forward_memory(const Batch& bt, const nn::Dropout& drop, Rng* noise_rng);
  void prepare_targets(const Batch& bt, double loss_terms, bool train, Rng* rng);
  double forward_decoders(const Batch& bt, const nn::Dropout& drop, Outputs* out, int out_b0, int out_T);
  double forward_frames(const Batch& bt, bool train, Outputs* out, int out_b0, int out_T);
  double channel_loss(const Batch& bt, Outputs* out, int out_b0, int out_T);
  void channel_loss_backward(const Batch& bt);
  void backward_decoders(const Batch& bt);
  void backward_frames(const Batch& bt);
  void backward_memory(const Batch& bt);
  // Real words and real frames of each IPU of a chunk, for the training-only terms.
  struct IpuCounts {
    std::vector<int> words;
    std::vector<double> frames;
  };
  static IpuCounts count_ipus(const Batch& bt);
  double memory_terms(const Batch& bt, const IpuCounts& counts, double loss_terms, bool train);
  // The guided-attention term of a chunk just run forward (training only; see the .cpp).
  double guided_attention(const Batch& bt, const IpuCounts& counts, double loss_terms, bool train);
  void check_batch(const Batch& b) const;

  ModelConfig cfg_;
  std::shared_ptr<Work> work_;
  std::shared_ptr<const TextNeighbours> neighbours_;
  std::shared_ptr<const WordPrior> prior_;
};

// A fixture-style tensor batch (tensor_io.hpp) as a training Batch. Throws Error when tokens_in,
// targets or frame_mask is missing, or a mask is not a prefix.
Batch batch_from_tensors(const TensorBatch& tb, const ModelConfig& cfg);

}  // namespace upperface::train
