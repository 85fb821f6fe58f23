// One loader and one prediction path for both checkpoint formats (transformer, LSTM baseline).
#include "upperface/model/predictor.hpp"

#include <algorithm>
#include <atomic>
#include <mutex>
#include <numeric>

#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/model/batch.hpp"
#include "upperface/model/lstm.hpp"
#include "upperface/text/embeddings.hpp"

namespace upperface {

namespace {

// The data keys of an LSTM checkpoint in the config type every reader takes.
ModelConfig data_keys(const LstmConfig& l) {
  ModelConfig c;
  c.bins = l.bins;
  c.f0_frames_per_word = l.f0_frames_per_word;
  c.max_words = l.max_words;
  c.max_frames = l.max_frames;
  c.text_dim = l.text_dim;
  c.fps = l.fps;
  c.f0_hop_s = l.f0_hop_s;
  c.f0_min_hz = l.f0_min_hz;
  c.f0_max_hz = l.f0_max_hz;
  c.au_max = l.au_max;
  c.rot_range_rad = l.rot_range_rad;
  c.dropout = l.dropout;
  c.text_embedding = l.text_embedding;
  c.extensions = l.extensions;  // input extensions only (LstmConfig refuses any other)
  return c;
}

// IPUs [W_i words, T_i frames] padded into one batch [B, W, L, E, T] (what Lstm::logits takes).
Batch lstm_batch(const ModelConfig& cfg, const std::vector<const IpuInputs*>& in) {
  int W = 1, T = 1;
  for (const auto* p : in) W = std::max(W, p->words()), T = std::max(T, p->frames);
  const int B = int(in.size()), L = cfg.f0_frames_per_word, E = cfg.text_dim;
  Batch b;
  b.resize(B, W, L, E, T);
  for (int i = 0; i < B; ++i) {
    const IpuInputs& x = *in[size_t(i)];
    x.check(cfg);
    for (int w = 0; w < x.words(); ++w) {
      const size_t bw = size_t(i) * W + size_t(w);
      for (int l = 0; l < L; ++l) {
        b.f0[bw * L + size_t(l)] = x.f0(w, l);
        b.f0_mask[bw * L + size_t(l)] = x.f0_mask(w, l);
      }
      for (int e = 0; e < E; ++e) b.text[bw * E + size_t(e)] = x.text(w, e);
      b.word_pos[bw] = x.word_pos(w);
      b.word_mask[bw] = 1.f;
    }
    for (int t = 0; t < x.frames; ++t) b.frame_mask[size_t(i) * T + size_t(t)] = 1.f;
    for (int c = 0; c < b.C; ++c) b.tokens_in[(size_t(i) * b.C + size_t(c)) * T] = cfg.bins;  // BOS (unused)
  }
  return b;
}

// One lockstep batch of IPUs through the LSTM: all frames at once, tokens chosen per frame from the
// logits (random stream streams[j] for IPU j); probs (optional): per IPU its (C*T, V) softmax at
// temperature 1.
std::vector<Tokens> lstm_decode_batch(Lstm& lstm, const ModelConfig& cfg,
                                      const std::vector<const IpuInputs*>& in, const DecodeOptions& opt,
                                      const std::vector<uint64_t>& streams, std::vector<nn::RowMat>* probs) {
  const int V = cfg.bins;
  const Batch b = lstm_batch(cfg, in);
  const std::vector<float> logits = lstm.logits(b);  // [B,C,T,V]
  std::vector<Tokens> tokens(in.size());
  if (probs) probs->assign(in.size(), nn::RowMat());
  for (size_t j = 0; j < in.size(); ++j) {
    // IPU j's [C,T,V] block re-strided to its own T (the batch is padded to b.T).
    const int T = in[j]->frames;
    std::vector<float> own(size_t(kNumChannels) * size_t(T) * size_t(V));
    for (int c = 0; c < kNumChannels; ++c)
      std::copy_n(logits.data() + ((j * kNumChannels + size_t(c)) * size_t(b.T)) * size_t(V), size_t(T) * V,
                  own.data() + size_t(c) * size_t(T) * size_t(V));
    tokens[j] = choose_tokens(own.data(), T, V, opt, streams[j]);
    if (probs) {
      nn::RowMat& pr = (*probs)[j];
      pr = Eigen::Map<const nn::RowMat>(own.data(), long(kNumChannels) * T, V);
      for (long r = 0; r < pr.rows(); ++r) {  // softmax at temperature 1
        pr.row(r).array() -= pr.row(r).maxCoeff();
        pr.row(r) = pr.row(r).array().exp().matrix();
        pr.row(r) /= pr.row(r).sum();
      }
    }
  }
  return tokens;
}

// The IPUs `which` (indices into ipus; IPU i draws from random stream i) decoded as one lockstep
// batch; `lstm` caches a worker's LSTM activations.
std::vector<Tokens> decode_ipus(const Predictor& p, const std::vector<PlacedIpu>& ipus,
                                const std::vector<int>& which, const DecodeOptions& opt,
                                std::vector<nn::RowMat>* probs, std::unique_ptr<Lstm>& lstm) {
  std::vector<const IpuInputs*> in;
  std::vector<uint64_t> streams;
  for (int i : which) {
    in.push_back(&ipus[size_t(i)].inputs);
    streams.push_back(uint64_t(i));
  }
  if (p.transformer()) return decode_batch(*p.transformer(), in, opt, streams, probs);
  if (!lstm) lstm = p.lstm()->clone();
  return lstm_decode_batch(*lstm, p.config(), in, opt, streams, probs);
}

}  // namespace

Predictor::Predictor(Model transformer)
    : format_(kModelFormat),
      cfg_(transformer.config()),
      transformer_(std::make_unique<Model>(std::move(transformer))) {}

Predictor::Predictor(std::unique_ptr<Lstm> lstm)
    : format_(kLstmFormat), cfg_(data_keys(lstm->cfg())), lstm_(std::move(lstm)) {}

Predictor::Predictor(Predictor&&) noexcept = default;
Predictor& Predictor::operator=(Predictor&&) noexcept = default;
Predictor::~Predictor() = default;

Predictor Predictor::load(const std::filesystem::path& path) {
  const SafeTensors st = SafeTensors::read(path);
  const auto it = st.metadata().find("config");
  if (it == st.metadata().end()) throw FileError(path, "no __metadata__.config: not an upperface checkpoint");
  const nlohmann::json cfg = parse_json(it->second, path, "__metadata__.config is not JSON");
  const std::string format = cfg.is_object() && cfg.contains("format") && cfg["format"].is_string()
                                 ? cfg["format"].get<std::string>()
                                 : std::string();
  if (format == kModelFormat) {
    try {
      return Predictor(Model::from_safetensors(st));
    } catch (const FileError&) {
      throw;
    } catch (const Error& e) {
      throw FileError(path, e.what());
    }
  }
  if (format == kLstmFormat) return Predictor(Lstm::load(path));
  throw FileError(path, "config format '" + format + "' is neither '" + kModelFormat + "' nor '" +
                            kLstmFormat + "': not a checkpoint this program predicts with");
}

std::string Predictor::arch() const { return lstm_ ? "lstm" : "transformer"; }

void Predictor::check_embeddings(const WordEmbeddings& emb, const std::string& model_name) const {
  upperface::check_embeddings(cfg_, emb, model_name);  // the transformer's own config or the LSTM's keys
}

Curves decode_utterance(const Predictor& p, const std::vector<PlacedIpu>& ipus, long total_frames,
                        const UtteranceOptions& opt, const Progress& progress, BinProbabilities* probs) {
  if (opt.threads < 1) throw Error("decode_utterance: threads must be >= 1");
  if (total_frames < 0) throw Error("decode_utterance: negative length");
  const int n = int(ipus.size());
  const std::vector<std::vector<int>> tasks = lockstep_batches(ipus, opt);

  const bool want_probs = probs || opt.expected;
  std::vector<Tokens> tokens(static_cast<size_t>(n));
  std::vector<nn::RowMat> ipu_probs(want_probs ? size_t(n) : 0);  // per IPU (C*T, V)
  std::atomic<long> done{0};
  std::mutex mu;
  std::vector<std::unique_ptr<Lstm>> lstms(size_t(std::max(1, opt.threads)));  // per worker: activations
  parallel_for(tasks.size(), opt.threads, [&](size_t ti, int worker) {
    if (progress.stop_requested()) throw Interrupted{};
    std::vector<nn::RowMat> pr;
    std::vector<Tokens> out =
        decode_ipus(p, ipus, tasks[ti], opt.decode, want_probs ? &pr : nullptr, lstms[size_t(worker)]);
    for (size_t j = 0; j < out.size(); ++j) tokens[size_t(tasks[ti][j])] = std::move(out[j]);
    for (size_t j = 0; j < pr.size(); ++j) ipu_probs[size_t(tasks[ti][j])] = std::move(pr[j]);
    const long d = done.fetch_add(long(out.size())) + long(out.size());
    std::lock_guard<std::mutex> lk(mu);
    progress(d, n, "IPUs");
  });
  return join_ipus(p.config(), ipus, tokens, total_frames, opt, want_probs ? &ipu_probs : nullptr, probs);
}

PredictOptions demo_predict_options(const Predictor& p) {
  if (p.transformer() && !p.config().frame_decoder()) return demo_predict_options();
  PredictOptions o;
  o.utterance.expected = true;  // tokens greedy (unused: nothing is fed back)
  return o;
}

Curves predict_curves(const Predictor& p, const Audio& audio, const Tier& words, const WordEmbeddings& emb,
                      const PredictOptions& opt, const Progress& progress, BinProbabilities* probs,
                      F0Reference* f0_ref) {
  p.check_embeddings(emb);
  const auto ipus = prepare_ipus(p.config(), audio, words, emb, opt, {nullptr, progress.stop}, f0_ref);
  long total = long(std::ceil(audio.duration_s() * p.config().fps - 1e-9));
  for (const auto& q : ipus) total = std::max(total, q.start_frame + q.inputs.frames);
  return mean_of_draws(opt, probs, [&](const UtteranceOptions& u, BinProbabilities* pr) {
    return decode_utterance(p, ipus, total, u, progress, pr);
  });
}

}  // namespace upperface

namespace upperface {

Curves predict_curves_streamed(const Predictor& p, const Audio& audio, const Tier& words,
                               const WordEmbeddings& emb, const PredictOptions& opt, const FrameSink& sink,
                               const Progress& progress, F0Reference* f0_ref) {
  if (opt.draws < 1 || opt.draws > 1000) throw Error("predict: draws must be 1..1000");
  if (opt.draws > 1 && !opt.utterance.decode.sample) throw Error("predict: several draws need sampling");
  p.check_embeddings(emb);
  const ModelConfig& cfg = p.config();
  const auto ipus = prepare_ipus(cfg, audio, words, emb, opt, {nullptr, progress.stop}, f0_ref);
  long total = long(std::ceil(audio.duration_s() * cfg.fps - 1e-9));
  for (const auto& q : ipus) total = std::max(total, q.start_frame + q.inputs.frames);
  const int n = int(ipus.size());
  std::vector<int> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return ipus[size_t(a)].start_frame < ipus[size_t(b)].start_frame; });

  const UtteranceOptions& u = opt.utterance;
  const bool want_probs = u.expected;
  Curves out;
  out.fps = cfg.fps;
  out.values = decltype(out.values)::Zero(total, kNumChannels);
  out.source = "model";
  std::vector<uint8_t> covered(size_t(total), 0);
  std::unique_ptr<Lstm> lstm;
  long sent = 0;
  auto emit = [&](long upto) {
    if (upto <= sent) return;
    fill_rest_gaps(out, covered, u.centre, u.rest_ramp_s);  // final for frames before the last IPU's end
    Curves chunk;
    chunk.fps = out.fps;
    chunk.source = out.source;
    chunk.values = out.values.middleRows(sent, upto - sent);
    if (sink) sink(sent, chunk);
    sent = upto;
  };
  for (int k = 0; k < n; ++k) {
    if (progress.stop_requested()) throw Interrupted{};
    const int i = order[size_t(k)];
    const PlacedIpu& q = ipus[size_t(i)];
    Curves c;
    DecodeOptions d = u.decode;
    for (int draw = 0; draw < opt.draws; ++draw) {  // the mean of draws, IPU by IPU (mean_of_draws)
      d.seed = u.decode.seed + uint64_t(draw);
      std::vector<nn::RowMat> pr;
      const std::vector<Tokens> t = decode_ipus(p, ipus, {i}, d, want_probs ? &pr : nullptr, lstm);
      const Curves one = u.expected ? expected_curves(cfg, pr[0], q.inputs.frames, u.centre)
                                    : tokens_to_curves(cfg, t[0], u.centre);
      if (draw == 0)
        c = one;
      else
        c.values += one.values;
    }
    if (opt.draws > 1) c.values /= float(opt.draws);
    long end = 0;
    for (long f = 0; f < c.frames(); ++f) {
      const long g = q.start_frame + f;
      if (g < 0 || g >= total) continue;
      if (covered[size_t(g)])
        throw Error("decode_utterance: IPU " + std::to_string(i) + " overlaps another at frame " +
                    std::to_string(g));
      covered[size_t(g)] = 1;
      out.values.row(g) = c.values.row(f);
      end = g + 1;
    }
    progress(k + 1, n, "IPUs");
    emit(end);
  }
  emit(total);
  return out;
}

}  // namespace upperface
