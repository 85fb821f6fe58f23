// The trainer loop, its resumable state file and the epoch log (see upperface/train/trainer.hpp).
#include "upperface/train/trainer.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>

#include "train_safetensors.hpp"
#include "upperface/base/comm.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/train/lstm_model.hpp"
#include "upperface/train/optim.hpp"
#include "upperface/train/text_neighbours.hpp"
#include "upperface/train/transformer_model.hpp"
#include "upperface/train/word_prior.hpp"

namespace upperface::train {

namespace fs = std::filesystem;

fs::path TrainOptions::state_path() const {
  if (!state.empty()) return state;
  auto p = out;
  p += ".state";
  return p;
}

fs::path TrainOptions::epoch_path(int epoch) const {
  auto p = out;
  p.replace_extension();
  p += ".epoch" + std::to_string(epoch) + out.extension().string();
  return p;
}

fs::path TrainOptions::log_path() const {
  if (!log.empty()) return log;
  auto p = out;
  p += ".log.json";
  return p;
}

nlohmann::json TrainOptions::trajectory_json() const {
  nlohmann::json j = {
      {"arch", arch},           {"split", split},         {"batch", batch},     {"threads", threads},
      {"seed", seed},           {"optimizer", optimizer}, {"lr", lr},           {"lr_scale", lr_scale},
      {"warmup", warmup},       {"clip", clip},           {"dropout", dropout}, {"ablate", ablate},
      {"enc_units", enc_units}, {"dec_units", dec_units}};
  // Only the transformer's runs record its sizes, so that LSTM states written before they existed resume.
  if (arch == "transformer") j["transformer"] = transformer_json();
  // Recorded only when used, so that states written before these options existed still resume.
  if (token_dropout > 0) j["token_dropout"] = token_dropout;
  if (memory_variance > 0) j["memory_variance"] = memory_variance;
  if (guided_attention > 0) j["guided_attention"] = guided_attention;
  if (memory_supervision > 0) j["memory_supervision"] = memory_supervision;
  if (text_noise > 0) j["text_noise"] = text_noise;
  if (word_dropout > 0) j["word_dropout"] = word_dropout;
  if (word_prior_in_sample) j["word_prior_in_sample"] = true;
  if (text_swap > 0) j["text_swap"] = {{"p", text_swap}, {"k", text_swap_k}, {"vocab", text_swap_vocab}};
  if (text_rank > 0) j["text_rank"] = text_rank;
  if (decoder_embed_init_sd > 0) j["decoder_embed_init_sd"] = decoder_embed_init_sd;
  if (!init.empty()) j["init"] = init.string();
  if (!extensions.empty()) {
    j["extensions"] = extensions;
    j["frame_decoder"] = {{"channels", frame_channels}, {"kernel", frame_kernel}, {"layers", frame_layers},
                          {"words", frame_words},       {"text", frame_text}};
  }
  return j;
}

nlohmann::json TrainOptions::transformer_json() const {
  return {{"d_model", d_model},       {"n_heads", n_heads},         {"d_ff", d_ff},
          {"enc_layers", enc_layers}, {"cmam_layers", cmam_layers}, {"dec_layers", dec_layers}};
}

nlohmann::json EpochLog::to_json() const {
  return {{"epoch", epoch}, {"step", step},       {"train_loss", train_loss}, {"val_loss", val_loss},
          {"lr", lr},       {"seconds", seconds}, {"ipus_per_s", ipus_per_s}, {"best", best}};
}

namespace {
// The data keys a model copies from its corpus (LstmConfig and ModelConfig name them alike).
template <class ModelCfg>
void copy_corpus_keys(ModelCfg& c, const CorpusConfig& cc) {
  c.bins = cc.bins;
  c.f0_frames_per_word = cc.f0_frames_per_word;
  c.max_words = cc.max_words;
  c.max_frames = cc.max_frames;
  c.text_dim = cc.text_dim;
  c.fps = cc.fps;
  c.f0_hop_s = cc.f0_hop_s;
  c.f0_min_hz = cc.f0_min_hz;
  c.f0_max_hz = cc.f0_max_hz;
  c.au_max = cc.au_max;
  c.rot_range_rad = cc.rot_range_rad;
  c.text_embedding = cc.text_embedding;
}
}  // namespace

std::unique_ptr<TrainableModel> make_model(const TrainOptions& opt, const CorpusConfig& cc, int word_prior_vocab) {
  for (const auto& a : opt.ablate)
    if (a != "speech" && a != "text" && a != "cmam" && a != "aur")
      throw UsageError("--ablate " + a + " is not one of speech, text, cmam, aur");
  if (opt.arch == "lstm") {
    for (const auto& a : opt.ablate)
      if (a == "cmam" || a == "aur")
        throw UsageError("--ablate " + a +
                         " applies to the transformer only (the LSTM baseline has no cross-modality "
                         "attention module nor AU/R convolutions)");
    if (opt.memory_variance > 0)
      throw UsageError(
          "--memory-variance applies to the transformer only (the LSTM baseline has no CMAM memory)");
    if (opt.memory_supervision > 0)
      throw UsageError(
          "--memory-supervision applies to the transformer only (the LSTM baseline has no CMAM memory)");
    if (opt.guided_attention > 0)
      throw UsageError(
          "--guided-attention applies to the transformer only (the LSTM baseline aligns frames to words "
          "by construction)");
    if (opt.token_dropout > 0)
      throw UsageError(
          "--token-dropout applies to the transformer only (the LSTM baseline does not feed "
          "its previous tokens)");
    if (opt.text_noise > 0) throw UsageError("--text-noise applies to the transformer only");
    if (opt.word_dropout > 0) throw UsageError("--word-dropout applies to the transformer only");
    if (opt.word_prior_in_sample) throw UsageError("--word-prior-in-sample applies to the transformer only");
    if (opt.text_swap > 0) throw UsageError("--text-swap applies to the transformer only");
    if (opt.text_rank > 0) throw UsageError("--text-rank applies to the transformer only");
    const auto lstm_ext = lstm_known_extensions();
    for (const auto& e : opt.extensions)
      if (std::find(lstm_ext.begin(), lstm_ext.end(), e) == lstm_ext.end())
        throw UsageError("--extension " + e + " applies to the transformer only (the LSTM baseline takes " +
                         kExtF0Relative + ")");
    LstmConfig c;
    c.extensions = opt.extensions;
    c.enc_units = opt.enc_units;
    c.dec_units = opt.dec_units;
    copy_corpus_keys(c, cc);
    c.dropout = opt.dropout;
    for (const auto& a : opt.ablate) (a == "speech" ? c.ablate_speech : c.ablate_text) = true;
    if (c.enc_units.empty() || c.dec_units.empty())
      throw UsageError("LSTM layer sizes need at least one layer");
    for (int u : c.enc_units)
      if (u < 1 || u > 4096) throw UsageError("LSTM units must be 1..4096");
    for (int u : c.dec_units)
      if (u < 1 || u > 4096) throw UsageError("LSTM units must be 1..4096");
    return std::make_unique<LstmModel>(c, opt.seed);
  }
  if (opt.arch == "transformer") {
    ModelConfig c;
    c.d_model = opt.d_model;
    c.n_heads = opt.n_heads;
    c.d_ff = opt.d_ff;
    c.enc_layers = opt.enc_layers;
    c.cmam_layers = opt.cmam_layers;
    c.dec_layers = opt.dec_layers;
    c.extensions = opt.extensions;
    if ((c.frame_prosody() || c.word_prior()) && !c.frame_decoder())
      throw UsageError(std::string("--extension ") + (c.frame_prosody() ? kExtFrameProsody : kExtWordPrior) +
                       " adds inputs to the frame decoder, so it needs --extension frame_decoder too");
    if (c.frame_decoder()) {
      c.dec_layers = 0;  // the frame decoder replaces the channel decoders
      c.frame_channels = opt.frame_channels;
      c.frame_kernel = opt.frame_kernel;
      c.frame_layers = opt.frame_layers;
      c.frame_words = opt.frame_words;
      c.frame_text = opt.frame_text;
      if (c.word_prior()) c.word_prior_vocab = word_prior_vocab;
      if (opt.token_dropout > 0 || opt.guided_attention > 0 || opt.decoder_embed_init_sd > 0)
        throw UsageError(
            "--token-dropout, --guided-attention and --embed-init-sd act on the channel decoders, which "
            "frame_decoder replaces");
    }
    copy_corpus_keys(c, cc);
    c.dropout = opt.dropout;
    if (opt.token_dropout < 0 || opt.token_dropout >= 1)
      throw UsageError("--token-dropout must be in [0, 1)");
    if (opt.token_dropout > 0) c.extra["token_dropout"] = opt.token_dropout;
    if (opt.memory_variance < 0) throw UsageError("--memory-variance must be >= 0");
    if (opt.memory_variance > 0) c.extra["memory_variance"] = opt.memory_variance;
    if (opt.guided_attention < 0) throw UsageError("--guided-attention must be >= 0");
    if (opt.guided_attention > 0) c.extra["guided_attention"] = opt.guided_attention;
    if (opt.memory_supervision < 0) throw UsageError("--memory-supervision must be >= 0");
    if (opt.memory_supervision > 0) c.extra["memory_supervision"] = opt.memory_supervision;
    if (!(opt.text_noise >= 0 && opt.text_noise <= 10)) throw UsageError("--text-noise must be in [0, 10]");
    if (opt.text_noise > 0) c.extra["text_noise"] = opt.text_noise;
    if (!(opt.word_dropout >= 0 && opt.word_dropout <= 1)) throw UsageError("--word-dropout must be in [0, 1]");
    // P = 1 drops every word: the words reach the model only through their prior, in training and at
    // inference alike (config key word_prior_only), so there is no vocabulary to keep.
    if (opt.word_dropout == 1) {
      if (!c.word_prior()) throw UsageError("--word-dropout 1 keeps only the word prior, so it needs --extension word_prior");
      c.word_prior_only = 1, c.word_prior_vocab = 0;
    } else if (opt.word_dropout > 0) {
      c.extra["word_dropout"] = opt.word_dropout;
    }
    if (opt.word_prior_in_sample) {
      if (!c.word_prior()) throw UsageError("--word-prior-in-sample is about the word prior, so it needs --extension word_prior");
      c.extra["word_prior_in_sample"] = true;
    }
    if (!(opt.text_swap >= 0 && opt.text_swap <= 1)) throw UsageError("--text-swap must be in [0, 1]");
    if (opt.text_swap > 0) {
      if (opt.text_swap_k < 1 || opt.text_swap_k > 100) throw UsageError("--text-swap-k must be in [1, 100]");
      if (opt.text_swap_vocab < 100 || opt.text_swap_vocab > 10'000'000)
        throw UsageError("--text-swap-vocab must be in [100, 10000000]");
      c.extra["text_swap"] = opt.text_swap;
      c.extra["text_swap_k"] = opt.text_swap_k;
    }
    if (opt.text_rank < 0 || (opt.text_rank > 0 && opt.text_rank >= c.text_dim))
      throw UsageError("--text-rank must be in [1, " + std::to_string(c.text_dim - 1) +
                       "] (below the corpus's text_dim " + std::to_string(c.text_dim) + "), or 0");
    if (opt.text_rank > 0) c.extra["text_rank"] = opt.text_rank;
    if (opt.decoder_embed_init_sd < 0)
      throw UsageError("--embed-init-sd must be >= 0 (0: PyTorch's N(0, 1))");
    if (opt.decoder_embed_init_sd > 0) c.extra["decoder_embed_init_sd"] = opt.decoder_embed_init_sd;
    for (const auto& a : opt.ablate) {
      c.ablate_speech |= a == "speech";
      c.ablate_text |= a == "text";
      c.ablate_cmam |= a == "cmam";
      c.ablate_aur |= a == "aur";
    }
    if (c.text_dim < 1)
      throw Error("--arch transformer needs a corpus with text input (text_dim 0); rebuild it with --text");
    try {  // the checkpoint reader's own checks (sizes, d_model % n_heads)
      c = ModelConfig::from_json(c.to_json());
    } catch (const Error& e) {
      throw UsageError(std::string("transformer sizes: ") + e.what());
    }
    return std::make_unique<TransformerModel>(c, opt.seed);
  }
  throw UsageError("--arch " + opt.arch + " is not one of lstm, transformer");
}

double parallel_forward_backward(TrainableModel& master,
                                 std::vector<std::unique_ptr<TrainableModel>>& replicas, const Batch& batch,
                                 bool train, uint64_t seed, uint64_t step) {
  const int S = std::max(1, std::min(int(replicas.size()), batch.B));
  std::vector<Batch> shards(static_cast<size_t>(S));
  std::vector<double> loss(static_cast<size_t>(S), 0.0), terms(static_cast<size_t>(S), 0.0);
  for (int s = 0; s < S; ++s) {
    const int b0 = batch.B * s / S, b1 = batch.B * (s + 1) / S;
    shards[size_t(s)] = batch.slice(b0, b1);
    terms[size_t(s)] = shards[size_t(s)].loss_terms();
  }
  // One shard per thread; each shard's loss and gradients land in its own replica.
  parallel_for(size_t(S), S, [&](size_t s) {
    auto& m = *replicas[s];
    m.params() = master.params();
    if (train) m.zero_grads();
    Rng rng(seed, step, uint64_t(s));
    loss[s] = m.forward_backward(shards[s], train, rng);
  });
  double total = 0;
  for (double t : terms) total += t;
  if (total <= 0) return 0.0;
  double mean = 0;
  for (int s = 0; s < S; ++s) mean += loss[size_t(s)] * terms[size_t(s)] / total;
  if (train) {
    auto& g = master.grads();
    std::fill(g.begin(), g.end(), 0.f);
    for (int s = 0; s < S; ++s) {  // fixed order: the sum does not depend on thread timing
      const float w = float(terms[size_t(s)] / total);
      const auto& gs = replicas[size_t(s)]->grads();
      for (size_t i = 0; i < g.size(); ++i) g[i] += w * gs[i];
    }
  }
  return mean;
}

double sharded_forward_backward(TrainableModel& master,
                                std::vector<std::unique_ptr<TrainableModel>>& replicas, const Corpus& corpus,
                                std::span<const IpuRef> refs, bool f0_relative, int shards, bool train,
                                uint64_t seed, uint64_t step, const Comm& comm) {
  if (comm.size() == 1) {
    const Batch batch = corpus.make_batch(refs, f0_relative);
    return parallel_forward_backward(master, replicas, batch, train, seed, step);
  }
  // parallel_forward_backward's shards of the whole batch, shard s run by rank floor(s·N/S).
  const int B = int(refs.size()), N = comm.size(), r = comm.rank();
  const int S = std::max(1, std::min(shards, B));
  auto first_shard = [&](int rank) { return int((long(rank) * S + N - 1) / N); };
  const int s0 = first_shard(r), k = first_shard(r + 1) - s0;
  if (k > int(replicas.size()))
    throw Error("sharded_forward_backward: " + std::to_string(k) + " shards for " +
                std::to_string(replicas.size()) + " replicas");
  auto row = [&](int s) { return long(B) * s / S; };  // the batch row where shard s starts
  std::vector<Batch> mine(static_cast<size_t>(k));
  std::vector<double> stats(2 * static_cast<size_t>(k), 0.0);  // loss, loss terms per shard
  if (k > 0) {
    const long lo = row(s0), hi = row(s0 + k);
    const Batch part = corpus.make_batch(refs.subspan(size_t(lo), size_t(hi - lo)), f0_relative);
    for (int j = 0; j < k; ++j) {
      mine[size_t(j)] = part.slice(int(row(s0 + j) - lo), int(row(s0 + j + 1) - lo));
      stats[2 * size_t(j) + 1] = mine[size_t(j)].loss_terms();
    }
    parallel_for(size_t(k), k, [&](size_t j) {
      auto& m = *replicas[j];
      m.params() = master.params();
      if (train) m.zero_grads();
      Rng rng(seed, step, uint64_t(s0) + j);
      stats[2 * j] = m.forward_backward(mine[j], train, rng);
    });
  }
  // Every shard's loss and terms, in shard order (the ranks' shards are contiguous, in rank order).
  std::vector<double> loss, terms;
  for (const auto& blob : comm.allgather(
           std::string(reinterpret_cast<const char*>(stats.data()), stats.size() * sizeof(double)))) {
    std::vector<double> v(blob.size() / sizeof(double));
    std::memcpy(v.data(), blob.data(), v.size() * sizeof(double));
    for (size_t i = 0; i + 1 < v.size(); i += 2) loss.push_back(v[i]), terms.push_back(v[i + 1]);
  }
  if (int(loss.size()) != S) throw Error("sharded_forward_backward: the ranks returned another shard count");
  double total = 0;
  for (double t : terms) total += t;
  if (total <= 0) return 0.0;
  double mean = 0;
  for (int s = 0; s < S; ++s) mean += loss[size_t(s)] * terms[size_t(s)] / total;
  if (!train) return mean;
  // Rank d sums the gradient elements of its slice over all S shards in shard order (the single
  // process's order, element by element), then every rank gathers the summed slices.
  auto& g = master.grads();
  const long P = long(g.size());
  std::vector<int> slice_len(static_cast<size_t>(N)), send_counts(static_cast<size_t>(N)),
      recv_counts(static_cast<size_t>(N));
  for (int d = 0; d < N; ++d) {
    const auto sh = share_of(P, d, N);
    slice_len[size_t(d)] = int(sh.end - sh.begin);
  }
  const int my_len = slice_len[size_t(r)];
  for (int d = 0; d < N; ++d) {
    send_counts[size_t(d)] = k * slice_len[size_t(d)];
    recv_counts[size_t(d)] = (first_shard(d + 1) - first_shard(d)) * my_len;
  }
  std::vector<float> send(size_t(k) * size_t(P)), recv(size_t(S) * size_t(my_len));
  size_t o = 0;
  for (int d = 0; d < N; ++d) {
    const auto sh = share_of(P, d, N);
    for (int j = 0; j < k; ++j) {
      const auto& gs = replicas[size_t(j)]->grads();
      std::copy(gs.begin() + sh.begin, gs.begin() + sh.end, send.begin() + long(o));
      o += size_t(sh.end - sh.begin);
    }
  }
  comm.alltoallv(send, send_counts, recv, recv_counts);
  const size_t n = size_t(my_len);
  std::vector<float> summed(n, 0.f);
  for (int s = 0; s < S; ++s) {
    const float w = float(terms[size_t(s)] / total);
    const float* gs = recv.data() + size_t(s) * n;
    for (size_t i = 0; i < n; ++i) summed[i] += w * gs[i];
  }
  comm.allgatherv(summed, g, slice_len);
  return mean;
}

namespace {

struct RunState {
  int epoch = 0;           // epochs completed
  long step_in_epoch = 0;  // batches done in the current epoch
  long step = 0;           // optimiser steps in total
  double best_val = INFINITY;
  int best_epoch = 0;
  int bad_epochs = 0;
  double train_loss_sum = 0, train_terms = 0;  // the current epoch so far
  nlohmann::json log = nlohmann::json::array();
};

std::unique_ptr<Optimizer> make_optimizer(const TrainOptions& opt, const TrainableModel& m) {
  std::string type = opt.optimizer.empty() ? (opt.arch == "lstm" ? "rmsprop" : "adam") : opt.optimizer;
  if (type == "rmsprop") return std::make_unique<RmsProp>(m.num_params(), RmsPropConfig{opt.lr, 0.9, 1e-7});
  if (type == "adam") {
    AdamConfig a;
    a.warmup = opt.warmup;
    a.lr_scale = opt.lr_scale;
    const auto cfg = m.config();
    a.d_model = cfg.contains("d_model") ? cfg["d_model"].get<double>()
                                        : double(cfg.value("enc_units", std::vector<int>{64}).front());
    return std::make_unique<Adam>(m.num_params(), a);
  }
  throw UsageError("--optimizer " + type + " is not one of adam, rmsprop");
}

nlohmann::json options_json(const TrainOptions& o) {
  auto j = o.trajectory_json();
  j["corpus"] = o.corpus.string();
  j["epochs"] = o.epochs;
  j["patience"] = o.patience;
  j["checkpoint_every"] = o.checkpoint_every;
  if (o.keep_epochs) j["keep_epochs"] = true;
  if (o.select != "best") j["select"] = o.select;
  return j;
}

void save_state(const TrainOptions& opt, const TrainableModel& m, Optimizer& o, const RunState& rs) {
  detail::SafeTensorsWriter w;
  w.set_metadata("format", "upperface-train-state");
  w.set_metadata("version", "1");
  w.set_metadata("config", m.config().dump());
  nlohmann::json st = {
      {"epoch", rs.epoch},
      {"step_in_epoch", rs.step_in_epoch},
      {"step", rs.step},
      {"best_val", std::isfinite(rs.best_val) ? nlohmann::json(rs.best_val) : nlohmann::json()},
      {"best_epoch", rs.best_epoch},
      {"bad_epochs", rs.bad_epochs},
      {"train_loss_sum", rs.train_loss_sum},
      {"train_terms", rs.train_terms},
      {"log", rs.log},
      // Shuffles and dropout masks are drawn from streams keyed by (seed, epoch)
      // and (seed, step, shard): the seed and the counters above are the RNG state.
      {"rng", {{"seed", opt.seed}, {"epoch", rs.epoch}, {"step", rs.step}}},
      {"optimizer", o.state_json()},
      {"options", options_json(opt)}};
  w.set_metadata("train_state", st.dump());
  for (const auto& v : m.views()) w.add("model." + v.name, v.shape, m.params().data() + v.offset);
  for (auto& [name, buf] : o.buffers()) w.add(name, {int64_t(buf->size())}, buf->data());
  w.write(opt.state_path());
}

nlohmann::json read_state_json(const detail::SafeTensors& st) {
  const auto& md = st.metadata();
  auto f = md.find("format");
  if (f == md.end() || f->second != "upperface-train-state")
    throw FileError(st.path(), "not an upperface training state (format upperface-train-state)");
  auto v = md.find("version");
  if (v == md.end() || v->second != "1") throw FileError(st.path(), "training state version is not 1");
  try {
    return nlohmann::json::parse(md.at("train_state"));
  } catch (const std::exception& e) {
    throw FileError(st.path(), std::string("malformed train_state: ") + e.what());
  }
}

void load_state(const TrainOptions& opt, TrainableModel& m, Optimizer& o, RunState& rs) {
  const auto path = opt.state_path();
  auto st = detail::SafeTensors::read(path);
  auto j = read_state_json(st);
  try {
    const auto stored = j.at("options");
    const auto want = opt.trajectory_json();
    for (auto it = want.begin(); it != want.end(); ++it)
      if (stored.value(it.key(), nlohmann::json()) != *it)
        throw FileError(path, "cannot resume: --" + it.key() + " is " + it->dump() +
                                  " but the run began with " +
                                  stored.value(it.key(), nlohmann::json()).dump());
    if (m.config() != nlohmann::json::parse(st.metadata().at("config")))
      throw FileError(path, "cannot resume: the model config differs (another corpus?)");
    for (const auto& v : m.views()) {
      const auto& t = st.at("model." + v.name);
      if (t.shape != v.shape) throw FileError(path, "tensor 'model." + v.name + "' has the wrong shape");
      st.read_floats(t, m.params().data() + v.offset);
    }
    o.set_state_json(j.at("optimizer"));
    for (auto& [name, buf] : o.buffers()) {
      const auto& t = st.at(name);
      if (t.shape != detail::Shape{int64_t(buf->size())})
        throw FileError(path, "tensor '" + name + "' has the wrong size");
      st.read_floats(t, buf->data());
    }
    rs.epoch = j.at("epoch");
    rs.step_in_epoch = j.at("step_in_epoch");
    rs.step = j.at("step");
    rs.best_val = j.at("best_val").is_null() ? INFINITY : j.at("best_val").get<double>();
    rs.best_epoch = j.at("best_epoch");
    rs.bad_epochs = j.at("bad_epochs");
    rs.train_loss_sum = j.at("train_loss_sum");
    rs.train_terms = j.at("train_terms");
    rs.log = j.at("log");
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(path, std::string("malformed training state: ") + e.what());
  }
}

void write_log(const TrainOptions& opt, const RunState& rs, const std::string& status, bool synthetic) {
  nlohmann::json j = {
      {"arch", opt.arch},
      {"options", options_json(opt)},
      {"out", opt.out.string()},
      {"synthetic_data", synthetic},
      {"status", status},
      {"steps", rs.step},
      {"best_epoch", rs.best_epoch},
      {"best_val_loss", std::isfinite(rs.best_val) ? nlohmann::json(rs.best_val) : nlohmann::json()},
      {"epochs", rs.log}};
  detail::write_file_atomic(opt.log_path(), j.dump(1) + "\n");
}

// The batch's loss terms (Batch::loss_terms) without building it: the channels times the real frames.
double corpus_loss_terms(const Corpus& corpus, std::span<const IpuRef> refs) {
  double n = 0;
  for (const auto& r : refs) n += corpus.ipu(r).num_frames();
  return n * kNumChannels;
}

std::vector<IpuRef> epoch_order(const std::vector<IpuRef>& train, uint64_t seed, int epoch) {
  auto v = train;
  Rng rng(seed, 0xe0c, uint64_t(epoch));
  for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[rng.below(i)]);
  return v;
}

}  // namespace

TrainOptions read_state_options(const fs::path& state) {
  auto st = detail::SafeTensors::read(state);
  auto j = read_state_json(st);
  TrainOptions o;
  try {
    const auto& s = j.at("options");
    o.arch = s.at("arch");
    o.split = s.at("split");
    o.batch = s.at("batch");
    o.threads = s.at("threads");
    o.seed = s.at("seed");
    o.optimizer = s.at("optimizer");
    o.lr = s.at("lr");
    o.lr_scale = s.at("lr_scale");
    o.warmup = s.at("warmup");
    o.clip = s.at("clip");
    o.dropout = s.at("dropout");
    if (s.contains("token_dropout")) o.token_dropout = s.at("token_dropout");
    if (s.contains("memory_variance")) o.memory_variance = s.at("memory_variance");
    if (s.contains("guided_attention")) o.guided_attention = s.at("guided_attention");
    if (s.contains("memory_supervision")) o.memory_supervision = s.at("memory_supervision");
    if (s.contains("text_noise")) o.text_noise = s.at("text_noise");
    if (s.contains("word_dropout")) o.word_dropout = s.at("word_dropout");
    if (s.contains("word_prior_in_sample")) o.word_prior_in_sample = s.at("word_prior_in_sample");
    if (s.contains("text_rank")) o.text_rank = s.at("text_rank");
    if (s.contains("text_swap")) {
      const auto& t = s.at("text_swap");
      o.text_swap = t.at("p");
      o.text_swap_k = t.at("k");
      o.text_swap_vocab = t.at("vocab");
    }
    if (s.contains("decoder_embed_init_sd")) o.decoder_embed_init_sd = s.at("decoder_embed_init_sd");
    if (s.contains("init")) o.init = s.at("init").get<std::string>();
    if (s.contains("extensions")) {
      o.extensions = s.at("extensions").get<std::vector<std::string>>();
      const auto& f = s.at("frame_decoder");
      o.frame_channels = f.at("channels");
      o.frame_kernel = f.at("kernel");
      o.frame_layers = f.at("layers");
      o.frame_words = f.value("words", 2);
      o.frame_text = f.value("text", 0);
    }
    o.ablate = s.at("ablate").get<std::vector<std::string>>();
    o.enc_units = s.at("enc_units").get<std::vector<int>>();
    o.dec_units = s.at("dec_units").get<std::vector<int>>();
    if (s.contains("transformer")) {
      const auto& t = s.at("transformer");
      o.d_model = t.at("d_model");
      o.n_heads = t.at("n_heads");
      o.d_ff = t.at("d_ff");
      o.enc_layers = t.at("enc_layers");
      o.cmam_layers = t.at("cmam_layers");
      o.dec_layers = t.at("dec_layers");
    }
    o.corpus = s.at("corpus").get<std::string>();
    o.epochs = s.at("epochs");
    o.patience = s.at("patience");
    o.checkpoint_every = s.at("checkpoint_every");
    o.keep_epochs = s.value("keep_epochs", false);
    o.select = s.value("select", std::string("best"));
  } catch (const std::exception& e) {
    throw FileError(state, std::string("malformed run options: ") + e.what());
  }
  o.state = state;
  o.resume = true;
  return o;
}

std::unique_ptr<TrainableModel> load_state_model(const fs::path& state) {
  auto st = detail::SafeTensors::read(state);
  read_state_json(st);
  nlohmann::json cfg;
  try {
    cfg = nlohmann::json::parse(st.metadata().at("config"));
  } catch (const std::exception& e) {
    throw FileError(state, std::string("malformed config: ") + e.what());
  }
  std::unique_ptr<TrainableModel> m;
  if (cfg.value("format", "") == "upperface-lstm") {
    m = std::make_unique<LstmModel>(LstmConfig::from_json(cfg, state), 0);
  } else if (cfg.value("format", "") == kModelFormat) {
    try {
      m = std::make_unique<TransformerModel>(ModelConfig::from_json(cfg), 0);
    } catch (const Error& e) {
      throw FileError(state, e.what());
    }
  } else {
    throw FileError(state, "state of an unknown architecture '" + cfg.value("format", "") + "'");
  }
  for (const auto& v : m->views()) {
    const auto& t = st.at("model." + v.name);
    if (t.shape != v.shape) throw FileError(state, "tensor 'model." + v.name + "' has the wrong shape");
    st.read_floats(t, m->params().data() + v.offset);
  }
  return m;
}

TrainResult run_training(const TrainOptions& opt, const Progress& progress,
                         const std::function<void(const EpochLog&)>& on_epoch, const Comm& comm) {
  if (opt.batch < 1 || opt.batch > 100000) throw UsageError("--batch must be 1..100000");
  if (opt.threads < 1 || opt.threads > 4096) throw UsageError("--threads must be 1..4096 in total");
  if (opt.threads % comm.size() != 0)
    throw UsageError("the run splits each batch into " + std::to_string(opt.threads) + " shards, which " +
                     std::to_string(comm.size()) +
                     " ranks cannot share evenly (use a rank count that divides it)");
  const int local_threads = opt.threads / comm.size();
  const bool writer = comm.rank() == 0;  // rank 0 alone writes the state, the log and the checkpoint
  if (opt.epochs < 1) throw UsageError("--epochs must be at least 1");
  if (opt.patience < 1) throw UsageError("--patience must be at least 1");
  if (opt.select != "best" && opt.select != "last") throw UsageError("--select must be best or last");
  if (!(opt.dropout >= 0 && opt.dropout < 1)) throw UsageError("--dropout must be in [0, 1)");
  if (!(opt.lr > 0) || !(opt.lr_scale > 0)) throw UsageError("learning rates must be positive");
  if (opt.warmup < 1) throw UsageError("--warmup must be at least 1");
  if (opt.out.empty()) throw UsageError("--out is required");

  const Corpus corpus = Corpus::open(opt.corpus);
  const Split& split = corpus.split(opt.split);
  if (split.train.empty())
    throw Error("corpus " + opt.corpus.string() + ": the " + opt.split + " split has no training IPUs");
  if (split.val.empty())
    throw Error("corpus " + opt.corpus.string() + ": the " + opt.split +
                " split has no validation IPUs (early stopping needs them; add recordings)");

  // The word prior: fitted on the training IPUs (deterministic) before the model is made, whose
  // word_prior.vocab holds the fit's word types when training drops words (--word-dropout): a word
  // outside them is then read at inference as the dropped words were in training (with P 1, every
  // word is: make_model writes word_prior_only and no vocabulary).
  std::shared_ptr<const WordPrior> word_prior;
  const auto named = [&](const char* e) {
    return std::find(opt.extensions.begin(), opt.extensions.end(), e) != opt.extensions.end();
  };
  if (opt.arch == "transformer" && named(kExtWordPrior) && named(kExtFrameDecoder)) {
    word_prior = std::make_shared<const WordPrior>(WordPrior::fit(corpus, split.train));
    if (writer) {
      std::string line = "word prior: " + std::to_string(word_prior->types()) + " word types, " +
                         std::to_string(word_prior->occurrences()) + " occurrences; cross-validated r per channel:";
      for (int c = 0; c < kNumChannels; ++c) {
        char b[64];
        std::snprintf(b, sizeof b, " %s %.3f", kChannelTable[size_t(c)].name.data(), word_prior->cv_r()[size_t(c)]);
        line += b;
      }
      std::fprintf(stderr, "%s\n", line.c_str());
    }
  }
  auto model = make_model(opt, corpus.config(),
                          word_prior && opt.word_dropout > 0 ? int(word_prior->types()) : 0);
  // The f0_relative extension: the batches carry F0 relative to each speaker's reference.
  const bool f0_relative = reads_f0_relative(model->config());
  if (f0_relative) corpus.require_f0_refs();
  if (!opt.init.empty() && !opt.resume) model->load_params(opt.init);
  if (!opt.resume) model->constrain_params();  // a resumed run's parameters already are
  if (opt.text_swap > 0) {  // neighbour substitution: the neighbours of every training word
    if (opt.embedding_table.empty()) throw UsageError("--text-swap needs the corpus's embedding table");
    const EmbeddingTable table = EmbeddingTable::load(opt.embedding_table);
    const std::string& source = corpus.config().text_embedding;
    if (source != table.name())
      throw Error("corpus " + opt.corpus.string() + ": its text comes from '" +
                  (source.empty() ? std::string("an unnamed source") : source) + "', not the table '" +
                  table.name() + "' (" + opt.embedding_table.string() + ") that --text-swap draws neighbours from");
    auto* tm = dynamic_cast<TransformerModel*>(model.get());
    if (!tm) throw UsageError("--text-swap applies to the transformer only");
    tm->set_text_neighbours(std::make_shared<const TextNeighbours>(
        TextNeighbours::build(table, corpus, split.train, opt.text_swap_k, opt.text_swap_vocab)));
  }
  if (word_prior)  // its tensors written unless resumed (a resumed run's are the same fit's)
    dynamic_cast<TransformerModel*>(model.get())->set_word_prior(std::move(word_prior), !opt.resume);
  auto optim = make_optimizer(opt, *model);
  RunState rs;
  if (opt.resume) {
    if (!fs::exists(opt.state_path())) throw FileError(opt.state_path(), "no training state to resume from");
    load_state(opt, *model, *optim, rs);
  }
  std::vector<std::unique_ptr<TrainableModel>> replicas;
  for (int i = 0; i < local_threads; ++i) replicas.push_back(model->clone());

  TrainResult res;
  auto finish = [&](bool finished, const std::string& reason) {
    res.finished = finished;
    res.stop_reason = reason;
    res.epochs_done = rs.epoch;
    res.steps = rs.step;
    res.best_val_loss = rs.best_val;
    res.best_epoch = rs.best_epoch;
    if (writer) {
      save_state(opt, *model, *optim, rs);
      write_log(opt, rs, finished ? "finished: " + reason : "stopped: " + reason + " (resume with --resume)",
                corpus.synthetic());
    }
    return res;
  };
  if (rs.epoch >= opt.epochs) return finish(true, "epochs");
  if (rs.bad_epochs >= opt.patience) return finish(true, "early stopping");

  const long n_train = long(split.train.size());
  const long batches = (n_train + opt.batch - 1) / opt.batch;
  const long session_total = (opt.epochs - rs.epoch) * n_train - rs.step_in_epoch * opt.batch;
  long session_done = 0;
  double last_lr = 0;
  char what[200];

  for (; rs.epoch < opt.epochs;) {
    const auto order = epoch_order(split.train, opt.seed, rs.epoch);
    const auto t0 = std::chrono::steady_clock::now();
    long ipus_this_session = 0;
    for (; rs.step_in_epoch < batches; ++rs.step_in_epoch) {
      if (comm.any(progress.stop_requested())) return finish(false, "interrupted");  // all ranks at once
      if (opt.max_steps > 0 && rs.step >= opt.max_steps) return finish(false, "max steps");
      const long b0 = rs.step_in_epoch * opt.batch, b1 = std::min(n_train, b0 + opt.batch);
      const std::span<const IpuRef> refs(order.data() + b0, size_t(b1 - b0));
      const double loss = sharded_forward_backward(*model, replicas, corpus, refs, f0_relative, opt.threads,
                                                   true, opt.seed, uint64_t(rs.step), comm);
      if (!std::isfinite(loss))
        throw Error("training diverged: the loss is " + std::to_string(loss) + " at step " +
                    std::to_string(rs.step));
      clip_global_norm(model->grads(), opt.clip);
      last_lr = optim->step(model->params(), model->grads());
      model->constrain_params();
      ++rs.step;
      const double terms = corpus_loss_terms(corpus, refs);
      rs.train_loss_sum += loss * terms;
      rs.train_terms += terms;
      session_done += b1 - b0;
      ipus_this_session += b1 - b0;
      std::snprintf(
          what, sizeof what, "epoch %d/%d  loss %.4f  lr %.2g%s", rs.epoch + 1, opt.epochs, loss, last_lr,
          std::isfinite(rs.best_val) ? ("  best val " + std::to_string(rs.best_val).substr(0, 6)).c_str()
                                     : "");
      progress(session_done, std::max(session_done, session_total), what);
      if (writer && opt.checkpoint_every > 0 && rs.step % opt.checkpoint_every == 0 &&
          rs.step_in_epoch + 1 < batches) {
        ++rs.step_in_epoch;  // the state records the batch as done
        save_state(opt, *model, *optim, rs);
        --rs.step_in_epoch;
      }
    }
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // Validation loss over the whole validation set.
    double vsum = 0, vterms = 0;
    for (size_t b0 = 0; b0 < split.val.size(); b0 += size_t(opt.batch)) {
      const size_t b1 = std::min(split.val.size(), b0 + size_t(opt.batch));
      const std::span<const IpuRef> refs(split.val.data() + b0, b1 - b0);
      const double terms = corpus_loss_terms(corpus, refs);
      vsum += sharded_forward_backward(*model, replicas, corpus, refs, f0_relative, opt.threads, false,
                                       opt.seed, 0, comm) *
              terms;
      vterms += terms;
    }
    EpochLog e;
    e.epoch = rs.epoch + 1;
    e.step = rs.step;
    e.train_loss = rs.train_terms > 0 ? rs.train_loss_sum / rs.train_terms : 0.0;
    e.val_loss = vterms > 0 ? vsum / vterms : 0.0;
    e.lr = last_lr;
    e.seconds = secs;
    e.ipus_per_s = secs > 0 ? double(ipus_this_session) / secs : 0.0;
    e.best = e.val_loss < rs.best_val;
    const std::vector<std::pair<std::string, std::string>> trained = {
        {"trained", nlohmann::json({{"epoch", e.epoch},
                                    {"step", e.step},
                                    {"val_loss", e.val_loss},
                                    {"split", opt.split},
                                    {"synthetic_data", corpus.synthetic()}})
                        .dump()}};
    if (e.best) {
      rs.best_val = e.val_loss;
      rs.best_epoch = e.epoch;
      rs.bad_epochs = 0;
      if (writer && opt.select == "best") model->save(opt.out, trained);
    } else {
      ++rs.bad_epochs;
    }
    if (writer && opt.select == "last") model->save(opt.out, trained);
    if (writer && opt.keep_epochs) model->save(opt.epoch_path(e.epoch), trained);
    rs.log.push_back(e.to_json());
    ++rs.epoch;
    rs.step_in_epoch = 0;
    rs.train_loss_sum = rs.train_terms = 0;
    if (writer) {
      save_state(opt, *model, *optim, rs);
      write_log(opt, rs, "running", corpus.synthetic());
    }
    if (on_epoch) on_epoch(e);
    if (rs.bad_epochs >= opt.patience) return finish(true, "early stopping");
  }
  return finish(true, "epochs");
}

}  // namespace upperface::train
