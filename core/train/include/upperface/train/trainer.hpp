// The trainer: mini-batches of IPUs from a corpus, multi-threaded forward/backward with a fixed
// reduction order, validation every epoch, best checkpoint, early stopping, and a resumable state.
//
//   upperface::train::TrainOptions opt;
//   opt.corpus = "corpus/"; opt.out = "m.safetensors";
//   auto result = upperface::train::run_training(opt, progress, [](const EpochLog& e) { ... });
//
// Files: `out` (the best model so far, a plain checkpoint), `state` (default OUT.state: the
// current parameters, optimiser moments, epoch/step and the run's options; rewritten atomically
// every `checkpoint_every` steps, at each epoch end and on stop) and `log` (default OUT.log.json).
// Every random draw is a pure function of (seed, epoch) for the shuffle and (seed, step, shard) for
// dropout, so a run resumed from its state continues bit for bit as if it had never stopped
// (for the same --threads: the batch is split into one shard per thread and the shards'
// gradients are summed in shard order).
#pragma once
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/base/comm.hpp"
#include "upperface/base/progress.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/trainable.hpp"

namespace upperface::train {

struct TrainOptions {
  std::string arch = "lstm";                      // "lstm" or "transformer"
  std::filesystem::path corpus, out, state, log;  // state/log empty: OUT.state, OUT.log.json
  std::string split = "sd";                       // "sd" or "si"
  int batch = 128;
  int threads = 2;
  int epochs = 100;
  int patience = 10;  // stop after this many epochs without a better validation loss
  uint64_t seed = 1;
  std::string optimizer;  // "adam" or "rmsprop"; empty: rmsprop for lstm, adam for transformer
  double lr = 1e-3;       // rmsprop's learning rate
  double lr_scale = 1.0;  // adam: scale of the warm-up schedule
  long warmup = 4000;     // adam
  double clip = 0.0;      // global gradient-norm limit; 0: off
  double dropout = 0.1;
  // Transformer: probability that a decoder input token (t >= 1) is replaced by BOS in training, so
  // that the model cannot lean on the previous frame alone (word dropout, Bowman et al. 2016); 0: off.
  double token_dropout = 0.0;
  // Transformer: weight of the memory variance term (train/src/transformer_model.cpp; 0: off).
  double memory_variance = 0.0;
  double memory_supervision = 0.0;     // lambda of the per-word loss on M's first nine dimensions
  double text_noise = 0.0;             // SD of the Gaussian noise on the text embeddings in training
  double word_dropout = 0.0;           // probability that a training word's embedding is zeroed (its prior stays)
  bool word_prior_in_sample = false;   // training reads the stored fit's prior of its words, not the out-of-fold one
  // Neighbour substitution (text_neighbours.hpp): the probability that a training word's embedding
  // is replaced by one of its text_swap_k nearest words in `embedding_table`, among the table's
  // text_swap_vocab most frequent words; 0: off.
  double text_swap = 0.0;
  int text_swap_k = 10;
  long text_swap_vocab = 20000;
  std::filesystem::path embedding_table;  // the table the corpus's text came from (needed by text_swap)
  // The low-rank text read (TransformerModel::constrain_params): the weights that read a word's
  // embedding are kept at rank text_rank after every step; 0: off.
  int text_rank = 0;
  double decoder_embed_init_sd = 0.0;  // > 0: the decoders' token embeddings start N(0, sd^2)
  double guided_attention = 0.0;       // lambda of the guided-attention loss (transformer, training only)
  // Start from this checkpoint's parameters (same architecture and sizes) instead of a random
  // initialisation; the optimiser starts fresh. Empty: random.
  std::filesystem::path init;
  std::vector<std::string> ablate;  // "speech", "text"; "cmam", "aur" (transformer only)
  // Transformer: named extensions (model.hpp's known_extensions(); docs/model.md, "Extensions") and
  // the frame_decoder's sizes. With frame_decoder the model has no channel decoders (dec_layers 0).
  std::vector<std::string> extensions;
  int frame_channels = 128, frame_kernel = 9, frame_layers = 3;
  int frame_words = 2, frame_text = 0;  // M rows per frame (2 or 3), the word's text embedding (0 or 1)
  std::vector<int> enc_units{200, 100}, dec_units{200, 100};  // lstm sizes
  // Transformer sizes (MODEL.md's defaults).
  int d_model = 64, n_heads = 4, d_ff = 400, enc_layers = 4, cmam_layers = 4, dec_layers = 4;
  long checkpoint_every = 20;  // steps between state saves (besides epoch ends); 0: epoch ends only
  long max_steps = 0;          // stop (resumably) once the run's step count reaches this; 0: no limit
  bool resume = false;         // continue from `state`
  bool keep_epochs = false;    // also write each epoch's model to epoch_path(epoch)
  std::string select = "best";  // what `out` holds: "best" (lowest validation loss) or "last" epoch

  // OUT with ".epochN" before its extension: "m.safetensors" -> "m.epoch4.safetensors".
  std::filesystem::path epoch_path(int epoch) const;

  std::filesystem::path state_path() const;
  std::filesystem::path log_path() const;
  // The options that decide the trajectory (a resumed run must agree on all of them).
  nlohmann::json trajectory_json() const;
  nlohmann::json transformer_json() const;  // the transformer sizes
};

struct EpochLog {
  int epoch = 0;  // 1-based
  long step = 0;  // optimiser steps so far
  double train_loss = 0, val_loss = 0;
  double lr = 0;
  double seconds = 0;  // wall time of the epoch's training part in this process (after a resume: since it)
  double ipus_per_s = 0;
  bool best = false;
  nlohmann::json to_json() const;
};

struct TrainResult {
  bool finished = false;    // false: stopped (Ctrl-C / max_steps); resume with resume = true
  std::string stop_reason;  // "epochs", "early stopping", "interrupted", "max steps"
  int epochs_done = 0;
  long steps = 0;
  double best_val_loss = 0;
  int best_epoch = 0;
};

// Builds a fresh model for `opt` on a corpus with config `cc` (throws Error/UsageError on a bad
// architecture or ablation).
// word_prior_vocab: the config key of that name (the word types a word_prior fit stores; 0: none).
std::unique_ptr<TrainableModel> make_model(const TrainOptions& opt, const CorpusConfig& cc, int word_prior_vocab = 0);

// Reads the run options stored in a state file (to resume with the same ones).
TrainOptions read_state_options(const std::filesystem::path& state);
// The model with the state file's current parameters (not necessarily the best ones).
std::unique_ptr<TrainableModel> load_state_model(const std::filesystem::path& state);

// Mean loss of `batch` split into `replicas.size()` shards run in parallel; with `train`, the
// gradient of that mean is written to master.grads() (shards summed in order, weighted by their
// loss terms). Replicas take master's parameters first.
double parallel_forward_backward(TrainableModel& master,
                                 std::vector<std::unique_ptr<TrainableModel>>& replicas, const Batch& batch,
                                 bool train, uint64_t seed, uint64_t step);

// The batch of `refs` split into `shards` shards as parallel_forward_backward splits it, the shards
// shared by the ranks of `comm` (rank r runs the shards s with floor(s·ranks/shards) == r, one
// replica each, and builds only their IPUs). The loss and master.grads() are those of
// parallel_forward_backward with `shards` replicas on one process, bit for bit: every rank sums
// its slice of the gradient over the shards in shard order, then the slices are gathered. With
// one rank it is parallel_forward_backward itself.
double sharded_forward_backward(TrainableModel& master,
                                std::vector<std::unique_ptr<TrainableModel>>& replicas, const Corpus& corpus,
                                std::span<const IpuRef> refs, bool f0_relative, int shards, bool train,
                                uint64_t seed, uint64_t step, const Comm& comm = single_process());

// Trains as the options say. Under MPI (`comm` of several ranks) `opt.threads` is the total shard
// count: each rank runs opt.threads / comm.size() of them on as many threads, every rank keeps the
// same parameters and optimiser state, and rank 0 alone writes the state, the log and the best
// checkpoint. The trajectory is that of one process with opt.threads threads.
TrainResult run_training(const TrainOptions& opt, const Progress& progress,
                         const std::function<void(const EpochLog&)>& on_epoch = {},
                         const Comm& comm = single_process());

}  // namespace upperface::train
