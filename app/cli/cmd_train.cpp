// `upperface train`: trains the transformer or the LSTM baseline on a corpus, with a progress line,
// per-epoch log, best checkpoint and exact resume.
#include <cstdio>
#include <limits>
#include <sstream>

#include "command.hpp"
#include "mpi_run.hpp"
#include "progress_line.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/trainer.hpp"

namespace upperface::cli {

namespace {

constexpr const char* kUsage =
    "usage: upperface train --corpus DIR --out M.safetensors [options]\n"
    "       upperface train --out M.safetensors --resume [options that may change]\n"
    "  Trains on the corpus's training IPUs (see `upperface corpus build`), computes the validation\n"
    "  loss every epoch, keeps the best model in --out (or the last: --select last)\n"
    "  and stops early when it stops improving.\n"
    "  Ctrl-C (or SIGTERM) saves the state and stops; --resume continues exactly where it was, also\n"
    "  after a kill: the state is saved every --checkpoint-every steps and at each epoch end.\n"
    "  --arch A            transformer (MODEL.md) | lstm (the paper's LSTM baseline) (default lstm)\n"
    "  --split S           sd (IPUs shuffled 80/10/10) | si (speakers held out) (default sd)\n"
    "  --batch N           IPUs per mini-batch (default 128)\n"
    "  --threads N         worker threads per process; the batch is split into N shards, N x ranks\n"
    "                      under mpirun (default 2)\n"
    "  --epochs N          most epochs (default 100)\n"
    "  --patience N        stop after N epochs without a better validation loss (default 10)\n"
    "  --seed N            initialisation, shuffling and dropout (default 1)\n"
    "  --optimizer O       rmsprop | adam (default: rmsprop for lstm, adam for transformer)\n"
    "  --lr X              RMSProp learning rate (default 0.001)\n"
    "  --lr-scale X        Adam: scale of lr = d^-0.5 min(step^-0.5, step warmup^-1.5) (default 1)\n"
    "  --warmup N          Adam warm-up steps (default 4000)\n"
    "  --clip X            clip the gradient's global norm to X (default 0: off)\n"
    "  --dropout X         dropout rate (default 0.1)\n"
    "  --memory-variance X transformer: add X times a hinge on the spread of the CMAM memory across\n"
    "                      words (VICReg's variance term), so that M cannot collapse (default 0)\n"
    "  --guided-attention X transformer: add X times a loss on half the heads' cross-attention weights\n"
    "                      that keeps frames on their own words and words on their own speech\n"
    "                      (guided attention, Tachibana et al. 2018; default 0)\n"
    "  --memory-supervision X transformer: add X times a squared error between M's first nine\n"
    "                      dimensions (read out as 0.5 + M/4) and each channel's mean target over\n"
    "                      the word (deep supervision of the memory; default 0)\n"
    "  --embed-init-sd X  transformer: draw the decoders' token embeddings N(0, X^2) instead of\n"
    "                      N(0, 1), so that Embedding * sqrt(d) starts at PE's scale (default: 1)\n"
    "  --text-noise SD     transformer: add N(0, SD^2) to every dimension of every word's text\n"
    "                      embedding in training, so that unseen words get what their neighbours in\n"
    "                      the embedding space get (default 0)\n"
    "  --word-dropout P    transformer: zero each training word's text embedding with probability P\n"
    "                      (in the text stream and the frame's own read; its word_prior stays), so\n"
    "                      that the model learns to answer a word it cannot identify from its prior;\n"
    "                      1: every word, in training and at inference, through its prior alone\n"
    "                      (word_prior_only; default 0)\n"
    "  --word-prior-in-sample  transformer with word_prior: training reads the stored fit's prior\n"
    "                      of its own words (as inference does), not the out-of-fold one\n"
    "  --text-swap P       transformer: replace each training word's text embedding, with\n"
    "                      probability P, by one of its K nearest words in the built-in embedding\n"
    "                      table (its targets stay), so that words it never trained on get what\n"
    "                      their nearest trained words get (default 0)\n"
    "  --text-swap-k K     the neighbours per word (default 10), among the table's\n"
    "  --text-swap-vocab N N most frequent words (default 20000)\n"
    "  --text-rank R       transformer: keep every weight that reads a word's text embedding (the\n"
    "                      text projection; with --frame-text the frame decoder's embedding columns)\n"
    "                      at rank R after each step, so that words are read through one shared\n"
    "                      R-dimensional projection of their embedding (default 0: off)\n"
    "  --token-dropout P   transformer: replace each previous-frame input token by BOS with\n"
    "                      probability P in training, so the model must use speech and text (default 0)\n"
    "  --init M.safetensors  start from this checkpoint's parameters (same architecture and sizes)\n"
    "  --ablate WHAT       speech (F0 zeroed) | text (embeddings zeroed) | cmam | aur (transformer\n"
    "                      only); repeatable\n"
    "  --extension NAME    a named extension beyond the paper's model (repeatable; docs/model.md,\n"
    "                      \"Extensions\"): f0_relative (transformer and LSTM: F0 read as semitones\n"
    "                      from the speaker's reference in the corpus manifest, one octave either\n"
    "                      side); frame_decoder (transformer: every frame decoded at once from M\n"
    "                      through the word alignment, in place of the nine autoregressive decoders);\n"
    "                      frame_prosody (with frame_decoder: each frame also reads F0 prominence\n"
    "                      features: its height over the local register, local peaks, register drift);\n"
    "                      word_prior (with frame_decoder: each frame also reads its words' prior, a\n"
    "                      ridge regression from the embedding to the nine channels' response fitted\n"
    "                      on the training words before training; out-of-fold for those words)\n"
    "  --frame-channels N --frame-kernel K --frame-layers N  frame_decoder's filters (default 128),\n"
    "                      taps (odd, default 9) and convolutions (default 3)\n"
    "  --frame-words N     frame_decoder: M rows each frame reads: 2 (its word and the next;\n"
    "                      default) or 3 (and the previous word)\n"
    "  --frame-text        frame_decoder: each frame also reads its word's text embedding as\n"
    "                      given, beside M (docs/model.md, \"frame_decoder\")\n"
    "  --enc-units A,B     LSTM encoder units per layer (default 200,100)\n"
    "  --dec-units A,B     LSTM decoder units per layer (default 200,100)\n"
    "  --d-model N         transformer width (default 64)\n"
    "  --heads N           transformer attention heads (default 4)\n"
    "  --d-ff N            transformer feed-forward width (default 400)\n"
    "  --layers E,M,D      transformer encoder, CMAM and per-channel decoder layers (default 4,4,4)\n"
    "  --checkpoint-every N  steps between state saves besides epoch ends (default 20; 0: epochs only)\n"
    "  --max-steps N       stop (resumably) when the run reaches N steps (default 0: no limit)\n"
    "  --keep-epochs       also keep each epoch's model as OUT.epochN.safetensors (OUT's own name\n"
    "                      before .epochN), to evaluate other epochs than the best one\n"
    "  --select best|last  what --out holds: the epoch with the lowest validation loss (best,\n"
    "                      the default) or the last epoch's model (a fixed budget)\n"
    "  --state FILE        the resumable state (default OUT.state)\n"
    "  --log FILE          the JSON log of every epoch (default OUT.log.json)\n"
    "  --resume            continue the run saved in the state file; its options are reused and\n"
    "                      only --epochs, --patience, --max-steps, --checkpoint-every,\n"
    "                      --keep-epochs and --select may change\n"
    "  Under `mpirun -np R` (or srun) the ranks share every batch: R ranks with --threads N take the\n"
    "  steps of one process with --threads R*N, bit for bit; rank 0 alone writes the files, and the\n"
    "  corpus and the output folder must be readable by every rank (docs/cluster.md).\n"
    "  Exit: 0 finished (or --max-steps reached), 1 error or interrupted (resumable), 2 usage.\n";

std::vector<int> parse_units(const std::string& s, const char* opt) {
  std::vector<int> out;
  std::stringstream ss(s);
  std::string part;
  while (std::getline(ss, part, ',')) {
    try {
      size_t used = 0;
      const int v = std::stoi(part, &used);
      if (used != part.size() || v < 1 || v > 4096) throw std::invalid_argument("range");
      out.push_back(v);
    } catch (const std::exception&) {
      throw UsageError(std::string(opt) + " needs comma-separated unit counts 1..4096, got '" + s + "'");
    }
  }
  if (out.empty()) throw UsageError(std::string(opt) + " needs at least one layer");
  return out;
}

int run_train(Args& args) {
  using namespace upperface::train;
  MpiRun mpi;
  const int ranks = mpi.comm().size();
  const bool resume = args.flag({"--resume"});
  const std::string out = args.required({"--out", "-o"});
  const auto state = args.value({"--state"});
  TrainOptions o;
  if (resume) {
    TrainOptions probe;
    probe.out = out;
    if (state) probe.state = *state;
    if (!std::filesystem::exists(probe.state_path()))
      throw FileError(probe.state_path(), "no training state to resume from");
    o = read_state_options(probe.state_path());
  }
  o.out = out;
  if (state) o.state = *state;
  o.resume = resume;
  if (auto c = args.value({"--corpus"})) o.corpus = *c;
  if (o.corpus.empty()) throw UsageError("missing required option --corpus");
  o.arch = args.value_or({"--arch"}, o.arch);
  o.split = args.value_or({"--split"}, o.split);
  if (o.split != "sd" && o.split != "si") throw UsageError("--split must be sd or si");
  o.batch = int(args.integer({"--batch"}, o.batch));
  // --threads is per process; the run's shard count (what the state records) is that times the ranks.
  constexpr long kUnset = std::numeric_limits<long>::min();
  if (const long t = args.integer({"--threads"}, kUnset); t != kUnset || !resume) {
    const long per_process = t == kUnset ? 2 : t;
    if (per_process < 1 || per_process > 256) throw UsageError("--threads must be 1..256");
    o.threads = int(per_process) * ranks;
  }
  o.epochs = int(args.integer({"--epochs"}, o.epochs));
  o.patience = int(args.integer({"--patience"}, o.patience));
  const long seed = args.integer({"--seed"}, long(o.seed));
  if (seed < 0) throw UsageError("--seed must be non-negative");
  o.seed = uint64_t(seed);
  o.optimizer = args.value_or({"--optimizer"}, o.optimizer);
  o.lr = args.number({"--lr"}, o.lr);
  o.lr_scale = args.number({"--lr-scale"}, o.lr_scale);
  o.warmup = args.integer({"--warmup"}, o.warmup);
  o.clip = args.number({"--clip"}, o.clip);
  if (o.clip < 0) throw UsageError("--clip must be >= 0");
  o.dropout = args.number({"--dropout"}, o.dropout);
  o.token_dropout = args.number({"--token-dropout"}, o.token_dropout);
  o.memory_variance = args.number({"--memory-variance"}, o.memory_variance);
  o.guided_attention = args.number({"--guided-attention"}, o.guided_attention);
  o.memory_supervision = args.number({"--memory-supervision"}, o.memory_supervision);
  o.text_noise = args.number({"--text-noise"}, o.text_noise);
  o.word_dropout = args.number({"--word-dropout"}, o.word_dropout);
  if (args.flag({"--word-prior-in-sample"})) o.word_prior_in_sample = true;
  o.text_swap = args.number({"--text-swap"}, o.text_swap);
  o.text_rank = int(args.integer({"--text-rank"}, o.text_rank));
  o.text_swap_k = int(args.integer({"--text-swap-k"}, o.text_swap_k));
  o.text_swap_vocab = args.integer({"--text-swap-vocab"}, o.text_swap_vocab);
  o.embedding_table = std::filesystem::path(UPPERFACE_ASSETS_DIR) / kBuiltinEmbeddingFile;
  o.decoder_embed_init_sd = args.number({"--embed-init-sd"}, o.decoder_embed_init_sd);
  if (auto i = args.value({"--init"})) o.init = *i;
  if (auto e = args.values({"--extension"}); !e.empty()) o.extensions = e;
  o.frame_channels = int(args.integer({"--frame-channels"}, o.frame_channels));
  o.frame_kernel = int(args.integer({"--frame-kernel"}, o.frame_kernel));
  o.frame_layers = int(args.integer({"--frame-layers"}, o.frame_layers));
  o.frame_words = int(args.integer({"--frame-words"}, o.frame_words));
  if (args.flag({"--frame-text"})) o.frame_text = 1;  // on --resume, the run's own setting stands
  auto ablate = args.values({"--ablate"});
  if (!ablate.empty()) o.ablate = ablate;
  if (auto u = args.value({"--enc-units"})) o.enc_units = parse_units(*u, "--enc-units");
  if (auto u = args.value({"--dec-units"})) o.dec_units = parse_units(*u, "--dec-units");
  o.d_model = int(args.integer({"--d-model"}, o.d_model));
  o.n_heads = int(args.integer({"--heads"}, o.n_heads));
  o.d_ff = int(args.integer({"--d-ff"}, o.d_ff));
  if (auto u = args.value({"--layers"})) {
    const auto n = parse_units(*u, "--layers");
    if (n.size() != 3) throw UsageError("--layers needs three counts: encoder,cmam,decoder (e.g. 4,4,4)");
    o.enc_layers = n[0], o.cmam_layers = n[1], o.dec_layers = n[2];
  }
  o.checkpoint_every = args.integer({"--checkpoint-every"}, o.checkpoint_every);
  if (args.flag({"--keep-epochs"})) o.keep_epochs = true;
  o.select = args.value_or({"--select"}, o.select);
  o.max_steps = args.integer({"--max-steps"}, o.max_steps);
  if (auto l = args.value({"--log"})) o.log = *l;
  if (o.checkpoint_every < 0 || o.max_steps < 0)
    throw UsageError("--checkpoint-every and --max-steps must be >= 0");
  args.positionals(0, 0);

  install_stop_handler();
  ProgressLine line("train");
  // Rank 0 reports; every rank watches its own stop flag (the trainer stops them all together).
  Progress sink = mpi.root() ? line.sink() : Progress{{}, &stop_flag()};
  auto on_epoch = [&](const EpochLog& e) {
    if (!mpi.root()) return;
    std::fprintf(stderr,
                 "\r\x1b[Kepoch %d  step %ld  train loss %.4f  val loss %.4f%s  %.1f s  %.1f IPUs/s\n",
                 e.epoch, e.step, e.train_loss, e.val_loss, e.best ? " (best)" : "", e.seconds, e.ipus_per_s);
  };
  const TrainResult r = run_training(o, sink, on_epoch, mpi.comm());
  if (!mpi.root()) return r.finished || r.stop_reason != "interrupted" ? 0 : 1;
  std::fprintf(stderr, "\n");
  const bool synthetic = [&] {
    try {
      return Corpus::open(o.corpus).synthetic();
    } catch (const std::exception&) {
      return false;
    }
  }();
  std::printf("%s after %d epochs, %ld steps (%s)%s\n", r.finished ? "finished" : "stopped", r.epochs_done,
              r.steps, r.stop_reason.c_str(), synthetic ? " [synthetic data]" : "");
  if (r.best_epoch > 0 && o.select == "last")
    std::printf("the last epoch's model: %s (best validation loss %.5f at epoch %d)\n", o.out.string().c_str(),
                r.best_val_loss, r.best_epoch);
  else if (r.best_epoch > 0)
    std::printf("best validation loss %.5f at epoch %d: %s\n", r.best_val_loss, r.best_epoch,
                o.out.string().c_str());
  std::printf("state: %s\nlog: %s\n", o.state_path().string().c_str(), o.log_path().string().c_str());
  if (!r.finished && r.stop_reason == "interrupted") {
    std::fprintf(stderr, "upperface train: interrupted; continue with: upperface train --out %s --resume\n",
                 o.out.string().c_str());
    return 1;
  }
  return 0;
}

const Registration reg{
    {"train", "train a model on a corpus (transformer or LSTM baseline; resumable)", kUsage, &run_train}};

}  // namespace
}  // namespace upperface::cli
