// Evaluation engine: predictions of every system on the test sets, pooled metrics, bootstrap
// intervals over IPUs, paired tests, and the JSON / CSV / Markdown reports. run() calls one function
// per stage: check the options, load, describe the run, then per split the models' passes, the
// references, the ceiling and the scores.
#include "upperface/eval/eval.hpp"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <mutex>
#include <numeric>
#include <sstream>
#include <thread>
#include <tuple>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/comm.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/eval/ceiling.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/lstm.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/train/corpus.hpp"

namespace upperface::eval {

namespace {
using train::Corpus;
using train::IpuFeatures;
using train::IpuRef;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Raw units per normalised unit of a channel, and the normalised -> raw map (rotations relative
// to the recording's centre: the centre is a per-recording constant and cancels in RMSE and PCC).
struct Units {
  double au_max = 5.0, rot_range = 0.5;
  double per_norm(int c) const { return is_au(channel_at(c)) ? au_max : 2.0 * rot_range; }
  double raw(int c, double v) const {
    return is_au(channel_at(c)) ? v * au_max : (v - 0.5) * 2.0 * rot_range;
  }
};

// A loaded model of either architecture.
struct LoadedModel {
  ModelSpec spec;
  std::string kind;  // "transformer" or "lstm"
  Predictor p;
};

void require_same(const std::filesystem::path& p, const char* key, double model, double corpus) {
  if (std::abs(model - corpus) > 1e-9 * std::max(1.0, std::abs(corpus))) {
    std::ostringstream s;
    s << "checkpoint " << key << " is " << model << " but the corpus was built with " << corpus;
    throw FileError(p, s.str());
  }
}

LoadedModel load_model(const ModelSpec& spec, const train::CorpusConfig& cc) {
  LoadedModel lm{spec, "", Predictor::load(spec.path)};
  lm.kind = lm.p.arch();
  const auto& c = lm.p.config();
  require_same(spec.path, "bins", c.bins, cc.bins);
  require_same(spec.path, "f0_frames_per_word", c.f0_frames_per_word, cc.f0_frames_per_word);
  require_same(spec.path, "text_dim", c.text_dim, cc.text_dim);
  require_same(spec.path, "fps", c.fps, cc.fps);
  require_same(spec.path, "au_max", c.au_max, cc.au_max);
  require_same(spec.path, "rot_range_rad", c.rot_range_rad, cc.rot_range_rad);
  return lm;
}

// Inputs dropped as PredictOptions::drop_speech / drop_text drop them.
struct InputDrop {
  bool speech = false, text = false;
  std::string name;  // "no-inputs", "no-text", "no-speech"; empty: nothing dropped
};
const std::array<InputDrop, 3> kDrops{InputDrop{true, true, "no-inputs"}, InputDrop{false, true, "no-text"},
                                      InputDrop{true, false, "no-speech"}};

// f0: the IPU's F0 [W,L] in the form the model reads (Corpus::ipu_f0: relative to the speaker's
// reference for an f0_relative model).
IpuInputs to_inputs(const IpuFeatures& f, const std::vector<float>& f0, int L, int E,
                    const InputDrop& drop = {}) {
  const int W = f.num_words();
  IpuInputs in;
  in.f0 = nn::RowMat::Zero(W, L);
  in.f0_mask = nn::RowMat::Zero(W, L);
  in.text = nn::RowMat::Zero(W, E);
  in.word_pos = Eigen::VectorXf::Zero(W);
  in.word_mask = Eigen::VectorXf::Ones(W);
  for (int w = 0; w < W; ++w) {
    for (int i = 0; i < L; ++i) in.f0(w, i) = f0[size_t(w * L + i)];
    for (int i = 0; i < f.f0_len[size_t(w)]; ++i) in.f0_mask(w, i) = 1.f;
    for (int i = 0; i < E; ++i) in.text(w, i) = f.text[size_t(w * E + i)];
    in.word_pos(w) = f.word_pos[size_t(w)];
  }
  in.frames = f.num_frames();
  if (drop.speech) in.f0.setZero();  // masks kept
  if (drop.text) in.text.setZero();
  return in;
}

Curves9 tokens_to_raw(const Tokens& tok, int bins, const Units& u) {
  Curves9 out;
  for (int c = 0; c < kNumChannels; ++c) {
    out[size_t(c)].resize(size_t(tok.cols()));
    for (int t = 0; t < tok.cols(); ++t) out[size_t(c)][size_t(t)] = u.raw(c, (tok(c, t) + 0.5) / bins);
  }
  return out;
}

Curves9 gt_raw(const IpuFeatures& f, const Units& u) {
  Curves9 out;
  const int T = f.num_frames();
  for (int c = 0; c < kNumChannels; ++c) {
    out[size_t(c)].resize(size_t(T));
    for (int t = 0; t < T; ++t) out[size_t(c)][size_t(t)] = u.raw(c, f.values[size_t(t * kNumChannels + c)]);
  }
  return out;
}

// The expectation of per-frame distributions (C*T, V) in raw units: sum_k p_k (k + 0.5) / V.
Curves9 expected_raw(const nn::RowMat& probs, int T, int V, const Units& u) {
  Curves9 out;
  for (int c = 0; c < kNumChannels; ++c) {
    out[size_t(c)].resize(size_t(T));
    for (int t = 0; t < T; ++t) {
      const float* p = probs.row(long(c) * T + t).data();
      double x = 0, mass = 0;
      for (int k = 0; k < V; ++k) x += double(p[k]) * (k + 0.5), mass += p[k];
      out[size_t(c)][size_t(t)] = u.raw(c, mass > 0 ? x / (mass * V) : 0.5);
    }
  }
  return out;
}

// Softmax at temperature 1 of logits [C,T,V] as (C*T, V) rows.
nn::RowMat softmax_rows(const float* logits, int T, int V) {
  nn::RowMat pr = Eigen::Map<const nn::RowMat>(logits, long(kNumChannels) * T, V);
  for (long r = 0; r < pr.rows(); ++r) {
    pr.row(r).array() -= pr.row(r).maxCoeff();
    pr.row(r) = pr.row(r).array().exp().matrix();
    pr.row(r) /= pr.row(r).sum();
  }
  return pr;
}

void add_into(Curves9& sum, const Curves9& x) {
  for (int c = 0; c < kNumChannels; ++c) {
    auto& s = sum[size_t(c)];
    if (s.empty()) s.assign(x[size_t(c)].size(), 0.0);
    for (size_t t = 0; t < s.size(); ++t) s[t] += x[size_t(c)][t];
  }
}

int argmax(const float* p, int n) { return int(std::max_element(p, p + n) - p); }

std::string ipu_id(const Corpus& corpus, const IpuRef& r) {
  return corpus.recordings()[size_t(r.recording)].id + ":" + std::to_string(r.ipu);
}

// The "other IPU" reference: the ground truth of another IPU at least as long, cropped to T.
// Candidates: IPUs of other recordings with the smallest length >= T (any recording when no other
// recording has one); one drawn with Rng(seed, split, i). When no IPU is long enough, the longest
// other IPU, its last frame held to T.
Curves9 other_ipu(const Corpus& corpus, const std::vector<IpuRef>& all, const IpuRef& self, int T,
                  uint64_t seed, uint64_t split_no, uint64_t i, const Units& u, std::string* chosen) {
  auto pick = [&](bool other_recording) {
    int best = std::numeric_limits<int>::max();
    std::vector<IpuRef> cands;
    for (const auto& r : all) {
      if (r == self || (other_recording && r.recording == self.recording)) continue;
      const int n = corpus.ipu(r).num_frames();
      if (n < T) continue;
      if (n < best) best = n, cands.clear();
      if (n == best) cands.push_back(r);
    }
    return cands;
  };
  auto cands = pick(true);
  if (cands.empty()) cands = pick(false);
  IpuRef r;
  if (!cands.empty()) {
    train::Rng rng(seed, 0x07e1ull + split_no, i);
    r = cands[size_t(rng.below(cands.size()))];
  } else {
    int longest = -1;
    for (const auto& c : all)
      if (!(c == self) && corpus.ipu(c).num_frames() > longest) longest = corpus.ipu(c).num_frames(), r = c;
    if (longest < 1) throw Error("eval: the corpus has a single IPU; the other-IPU reference needs two");
  }
  *chosen = ipu_id(corpus, r);
  Curves9 g = gt_raw(corpus.ipu(r), u);
  for (auto& ch : g) {
    const double last = ch.back();
    ch.resize(size_t(T), last);
  }
  return g;
}

// Predictions of one system in one mode: per test IPU, raw curves.
struct SystemPreds {
  std::string system, kind, mode;
  std::vector<Curves9> pred;
};

// Sum over the C*T rows of (C*T, V) logits of -log softmax at the target token (targets [C,T]).
double cross_entropy_sum(const nn::RowMat& logits, const std::vector<int32_t>& targets) {
  double sum = 0;
  for (Eigen::Index r = 0; r < logits.rows(); ++r) {
    const float mx = logits.row(r).maxCoeff();
    double z = 0;
    for (Eigen::Index v = 0; v < logits.cols(); ++v) z += std::exp(double(logits(r, v) - mx));
    sum += std::log(z) + mx - logits(r, targets[size_t(r)]);
  }
  return sum;
}

// Cross-entropy on the test IPUs of each channel's token histogram over the training IPUs (add-one).
double marginal_cross_entropy(const train::Corpus& corpus, const train::Split& split, int V) {
  std::vector<double> count(size_t(kNumChannels) * size_t(V), 1.0), total(kNumChannels, double(V));
  for (const auto& r : split.train) {
    const auto& f = corpus.ipu(r);
    const int T = f.num_frames();
    for (int c = 0; c < kNumChannels; ++c)
      for (int t = 0; t < T; ++t) {
        count[size_t(c * V + f.targets[size_t(c * T + t)])] += 1;
        total[size_t(c)] += 1;
      }
  }
  double sum = 0, n = 0;
  for (const auto& r : split.test) {
    const auto& f = corpus.ipu(r);
    const int T = f.num_frames();
    for (int c = 0; c < kNumChannels; ++c)
      for (int t = 0; t < T; ++t) {
        sum -= std::log(count[size_t(c * V + f.targets[size_t(c * T + t)])] / total[size_t(c)]);
        n += 1;
      }
  }
  return n > 0 ? sum / n : kNaN;
}

// RMS deviation of M's rows from their mean over RMS of M ((W, d), W >= 2).
double memory_spread(const nn::RowMat& m) {
  const Eigen::RowVectorXf mean = m.colwise().mean();
  double dev = 0, all = 0;
  for (Eigen::Index w = 0; w < m.rows(); ++w) {
    dev += double((m.row(w) - mean).squaredNorm());
    all += double(m.row(w).squaredNorm());
  }
  return all > 0 ? std::sqrt(dev / all) : 0.0;
}

// The sampler's stream of test IPU i of split number `split_no`: independent of batching.
uint64_t sample_stream(size_t split_no, size_t i) { return (uint64_t(split_no) << 32) + uint64_t(i); }

// Per IPU, per channel accumulators of one system/mode/filter.
using IpuAcc = std::array<metrics::Accumulator, kNumChannels>;

std::vector<IpuAcc> accumulate(const std::vector<Curves9>& pred, const std::vector<Curves9>& gt,
                               bool filtered, const metrics::Options& mo) {
  std::vector<IpuAcc> acc(pred.size());
  for (size_t i = 0; i < pred.size(); ++i)
    for (int c = 0; c < kNumChannels; ++c) {
      const auto& p = pred[i][size_t(c)];
      const auto& g = gt[i][size_t(c)];
      if (filtered) {
        acc[i][size_t(c)].add(metrics::median_filter(p, mo.median_kernel),
                              metrics::median_filter(g, mo.median_kernel), mo.au_threshold);
      } else {
        acc[i][size_t(c)].add(p, g, mo.au_threshold);
      }
    }
  return acc;
}

stats::BootstrapCI nan_ci(double estimate, int resamples) {
  stats::BootstrapCI ci;
  ci.estimate = estimate;
  ci.lo = ci.hi = kNaN;
  ci.resamples = resamples;
  return ci;
}

// Bootstrap over IPUs of a pooled metric: resample IPU indices, re-add their accumulators.
stats::BootstrapCI bootstrap_metric(const std::vector<IpuAcc>& acc, int c, double per_norm, bool pcc,
                                    int resamples, uint64_t seed) {
  const double est = [&] {
    metrics::Accumulator a;
    for (const auto& x : acc) a += x[size_t(c)];
    const auto m = metrics::finish(a, per_norm, false);
    return pcc ? m.pcc : m.rmse_norm;
  }();
  if (!std::isfinite(est) || acc.size() < 2) return nan_ci(est, resamples);
  std::vector<double> idx(acc.size());
  std::iota(idx.begin(), idx.end(), 0.0);
  bool undefined = false;
  auto stat = [&](std::span<const double> sel) {
    metrics::Accumulator a;
    for (double k : sel) a += acc[size_t(k)][size_t(c)];
    const auto m = metrics::finish(a, per_norm, false);
    const double v = pcc ? m.pcc : m.rmse_norm;
    if (!std::isfinite(v)) {
      undefined = true;
      return 0.0;
    }
    return v;
  };
  auto ci = stats::bootstrap_ci(idx, resamples, 0.95, seed, stat);
  if (undefined) return nan_ci(est, resamples);  // a resample had a constant series: no interval
  return ci;
}

std::string fmt(double v, int prec) {
  if (!std::isfinite(v)) return "n/a";
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", prec, v);
  return b;
}
std::string csv_num(double v) {
  if (!std::isfinite(v)) return "NaN";
  char b[64];
  std::snprintf(b, sizeof b, "%.9g", v);
  return b;
}
const char* filter_name(bool filtered) { return filtered ? "median7" : "raw"; }

// ---- the run's shared state ----

// One free-running decoding: how tokens are chosen and fed, what is reported, how many draws.
struct Decoding {
  const char* mode = kFreeRunning;
  bool expected = false;  // report the expectation of the per-frame distribution
  DecodeOptions decode;   // greedy unless decode.sample
  int draws = 1;          // mean of `draws` decodes with seeds decode.seed + k
  // Same numbers for a model that scores every frame at once (`at_once`: its expectation does not
  // depend on the tokens chosen).
  bool same(const Decoding& o, bool at_once) const {
    if (expected != o.expected) return false;
    if (expected && at_once) return true;
    return decode.sample == o.decode.sample && draws == o.draws &&
           (!decode.sample || (decode.temperature == o.decode.temperature && decode.top_p == o.decode.top_p &&
                               decode.seed == o.decode.seed));
  }
};

// Progress units: one per IPU per model pass (and per IPU of the ceiling).
struct Counter {
  const Progress& progress;
  long total = 0, done = 0;
  long scale = 1;  // under MPI: the ranks, since each counts its own share of the units
  std::mutex mu;
  void add(long n, const std::string& what) {
    const std::lock_guard<std::mutex> lock(mu);
    done += n * scale;
    progress(std::min(done, total), total, what);
  }
  void check_stop() const {
    if (progress.stop_requested()) throw Interrupted{};
  }
};

struct Ctx {
  const Options& opt;
  const Corpus& corpus;
  const train::CorpusConfig& cc;
  Units units;
  std::vector<LoadedModel> models;
  std::vector<IpuRef> all;         // every IPU of the corpus (other-IPU pairing, --split all)
  std::vector<const char*> modes;  // teacher-forced, free-running, then those asked for
  DecodeOptions sample_opt;        // the kSampled mode's sampler
  GeneratorSources sources;        // for the ceiling
  Counter* count = nullptr;
  const Comm* comm = &single_process();
};

// Per-item results in bytes, for the ranks to exchange.
class Packer {
 public:
  void put(uint64_t v) { raw(&v, sizeof v); }
  void put(double v) { raw(&v, sizeof v); }
  void put(const std::string& v) { put(uint64_t(v.size())), raw(v.data(), v.size()); }
  template <class T>
  void put(const std::vector<T>& v) {
    put(uint64_t(v.size())), raw(v.data(), v.size() * sizeof(T));
  }
  void put(const Curves9& c) {
    for (const auto& ch : c) put(ch);
  }
  const std::string& bytes() const { return s_; }

 private:
  void raw(const void* p, size_t n) { s_.append(static_cast<const char*>(p), n); }
  std::string s_;
};

class Unpacker {
 public:
  explicit Unpacker(const std::string& s) : s_(s) {}
  void get(uint64_t& v) { raw(&v, sizeof v); }
  void get(double& v) { raw(&v, sizeof v); }
  void get(std::string& v) {
    uint64_t n = 0;
    get(n);
    v.resize(size_t(n));
    raw(v.data(), v.size());
  }
  template <class T>
  void get(std::vector<T>& v) {
    uint64_t n = 0;
    get(n);
    v.resize(size_t(n));
    raw(v.data(), v.size() * sizeof(T));
  }
  void get(Curves9& c) {
    for (auto& ch : c) get(ch);
  }

 private:
  void raw(void* p, size_t n) {
    if (pos_ + n > s_.size()) throw Error("eval: a rank sent fewer results than expected");
    std::memcpy(p, s_.data() + pos_, n);
    pos_ += n;
  }
  const std::string& s_;
  size_t pos_ = 0;
};

// run(k, worker) for every k in [0, n) on `threads` workers, as parallel_for does. Under MPI each
// rank runs only its contiguous share of [0, n); then pack(k, Packer&) writes item k's results on
// the rank that made them and unpack(k, Unpacker&) reads them on every other rank, so that every
// rank ends with every item's results, as one process would. An Error on any rank is thrown on
// every rank (the first in rank order), with its message.
template <class Run, class Pack, class Unpack>
void shared_for(const Ctx& ctx, size_t n, int threads, Run&& run, Pack&& pack, Unpack&& unpack) {
  const Comm& comm = *ctx.comm;
  if (comm.size() == 1) {
    parallel_for(n, threads, run);
    return;
  }
  const Share mine = share_of(long(n), comm.rank(), comm.size());
  std::string error;
  try {
    parallel_for(size_t(mine.end - mine.begin), threads,
                 [&](size_t j, int worker) { run(size_t(mine.begin) + j, worker); });
  } catch (const Error& e) {
    error = describe(e);
  }
  Packer p;
  p.put(error);
  if (error.empty())
    for (long k = mine.begin; k < mine.end; ++k) pack(size_t(k), p);
  const auto all = comm.allgather(p.bytes());
  for (const auto& blob : all) {
    Unpacker u(blob);
    std::string e;
    u.get(e);
    if (!e.empty()) throw Error(e);
  }
  for (int r = 0; r < comm.size(); ++r) {
    if (r == comm.rank()) continue;
    Unpacker u(all[size_t(r)]);
    std::string e;
    u.get(e);
    const Share theirs = share_of(long(n), r, comm.size());
    for (long k = theirs.begin; k < theirs.end; ++k) unpack(size_t(k), u);
  }
}

// One split being evaluated.
struct SplitRun {
  std::string name;
  size_t split_no = 0;
  train::Split split;
  std::vector<Curves9> gt;
  std::vector<SystemPreds> systems;
  nlohmann::json sj;
};

bool scores_at_once(const LoadedModel& m) { return !m.p.transformer() || m.p.config().frame_decoder(); }

// The decodings of Options::expected, draws and as_say for one model, in that order.
std::vector<Decoding> user_decodings(const Options& opt, const LoadedModel& m) {
  std::vector<Decoding> out;
  if (opt.expected) {
    Decoding d;
    d.mode = kExpected, d.expected = true;
    out.push_back(d);
  }
  if (opt.draws > 0) {
    Decoding d;
    d.mode = kDraws, d.draws = opt.draws;
    d.decode.sample = true, d.decode.temperature = opt.sample_temperature > 0 ? opt.sample_temperature : 1.f;
    d.decode.top_p = opt.sample_top_p, d.decode.seed = opt.seed;
    out.push_back(d);
  }
  if (opt.as_say) {
    const PredictOptions po = demo_predict_options(m.p);
    Decoding d;
    d.mode = kAsSay, d.expected = po.utterance.expected, d.decode = po.utterance.decode, d.draws = po.draws;
    out.push_back(d);
  }
  return out;
}

Decoding headline_decoding(const Options& opt, const LoadedModel& m) {
  const auto u = user_decodings(opt, m);
  if (!u.empty()) return u.back();  // as-say, else draws, else expected: headline_mode()'s order
  return Decoding{};                // greedy free-running
}

nlohmann::json decoding_json(const Decoding& d) {
  nlohmann::json j = {{"expected", d.expected}, {"sample", d.decode.sample}, {"draws", d.draws}};
  if (d.decode.sample)
    j.update({{"temperature", d.decode.temperature}, {"top_p", d.decode.top_p}, {"seed", d.decode.seed}});
  return j;
}

// ---- stage: options ----

void check_options(const Options& opt) {
  if (opt.splits.empty()) throw UsageError("eval: no split to evaluate");
  for (const auto& s : opt.splits)
    if (s != "sd" && s != "si" && s != "all")
      throw UsageError("eval: unknown split '" + s + "' (sd, si or all)");
  if (opt.metric.median_kernel < 1 || opt.metric.median_kernel % 2 == 0)
    throw UsageError("eval: the median kernel must be odd and positive");
  if (opt.bootstrap < 10) throw UsageError("eval: --bootstrap needs at least 10 resamples");
  if (opt.batch < 1) throw UsageError("eval: batch must be positive");
  if (opt.draws < 0 || opt.draws > 1000) throw UsageError("eval: --draws must be 0..1000");
  if (opt.ceiling_draws < 0 || opt.ceiling_draws > 1000)
    throw UsageError("eval: --ceiling-draws must be 0..1000");
  if (opt.sample_temperature < 0 || !(opt.sample_top_p > 0 && opt.sample_top_p <= 1))
    throw UsageError("eval: the sampling temperature must be >= 0 and top-p in (0, 1]");
  for (const auto& m : opt.models) {
    const bool ok = !m.name.empty() && std::all_of(m.name.begin(), m.name.end(), [](char ch) {
      return std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_' || ch == '.' || ch == '+';
    });
    if (!ok) throw UsageError("eval: model name '" + m.name + "' must be letters, digits and - _ . + only");
    if (m.name == kTrainMean || m.name == kOtherIpu || m.name == kCeiling || m.name == kPopulationCeiling)
      throw UsageError("eval: model name '" + m.name + "' is reserved for a reference");
  }
  for (size_t i = 0; i < opt.models.size(); ++i)
    for (size_t j = 0; j < i; ++j)
      if (opt.models[i].name == opt.models[j].name)
        throw UsageError("eval: two models are named '" + opt.models[i].name + "'");
}

// ---- stage: what the run is (meta) ----

void describe_run(const Ctx& ctx, Report& rep) {
  const Options& opt = ctx.opt;
  nlohmann::json& meta = rep.meta;
  meta["corpus"] = opt.corpus.string();
  meta["synthetic"] = rep.synthetic;
  meta["seed"] = opt.seed;
  meta["fps"] = ctx.cc.fps;
  meta["bootstrap_resamples"] = opt.bootstrap;
  meta["au_threshold"] = opt.metric.au_threshold;
  meta["median_kernel"] = opt.metric.median_kernel;
  meta["units"] = {
      {"au", "OpenFace intensity 0..5"},
      {"rotation", "radians, relative to the recording's median (the centre cancels in RMSE and PCC)"},
      {"rmse_norm",
       "RMSE on the normalised [0,1] scale: rmse_raw / au_max for AUs, / (2 rot_range_rad) for rotations"}};
  meta["modes"] = {
      {kTeacherForced, "ground-truth previous tokens fed (transformer)"},
      {kFreeRunning, "the model's own greedy tokens fed: what a user gets"},
      {"lstm", "the LSTM baseline reads no previous tokens: both modes are the same prediction"},
      {"references", "references do not depend on the mode: both modes are the same prediction"}};
  meta["references"] = {
      {kTrainMean,
       "each channel's mean over the real frames of the split's training IPUs, predicted at every frame"},
      {kOtherIpu,
       "the ground truth of another IPU: among IPUs of other recordings, those with the smallest length "
       ">= T, one drawn with the seed (any recording if none; the longest IPU with its last frame held if "
       "none is long enough), cropped to T frames"}};
  if (opt.sample_temperature > 0) {
    meta["modes"][kSampled] = "the model's own tokens fed, drawn at temperature " +
                              std::to_string(opt.sample_temperature) + ", top-p " +
                              std::to_string(opt.sample_top_p) + " (seed " + std::to_string(opt.seed) +
                              " and the IPU's index fix every draw)";
    meta["sample"] = {{"temperature", opt.sample_temperature}, {"top_p", opt.sample_top_p}};
  }
  if (opt.expected)
    meta["modes"][kExpected] =
        "the expectation of the model's per-frame distribution over bins, its greedy "
        "tokens fed back (UtteranceOptions::expected)";
  if (opt.draws > 0)
    meta["modes"][kDraws] = "the mean of " + std::to_string(opt.draws) + " sampled decodes, seeds " +
                            std::to_string(opt.seed) + ".." +
                            std::to_string(opt.seed + uint64_t(opt.draws) - 1);
  if (opt.as_say)
    meta["modes"][kAsSay] =
        "each model's decoding in say (demo_predict_options): the expectation for a model "
        "that scores every frame at once, the mean of 8 draws for an autoregressive one";
  if (opt.expected || opt.draws > 0 || opt.as_say)
    meta["modes"]["streams"] =
        "in expected, draws and as-say, IPU i of a recording uses random stream i, as "
        "predict does for the recording";
  meta["headline_mode"] = headline_mode(opt);
  if (opt.drop_inputs)
    meta["dropped_inputs"] = {
        {"systems", "NAME:no-inputs (F0 and text), NAME:no-text, NAME:no-speech, in the headline mode"},
        {"how", "as predict --drop: F0 values zeroed with the masks kept; word embeddings zeroed"}};
  meta["models"] = nlohmann::json::array();
  for (const auto& m : ctx.models) {
    nlohmann::json mj = {{"name", m.spec.name}, {"path", m.spec.path.string()}, {"kind", m.kind}};
    mj["f0"] = m.p.config().f0_relative() ? "relative to the speaker's reference (manifest)" : "absolute";
    for (const auto& d : user_decodings(opt, m)) mj["decodings"][d.mode] = decoding_json(d);
    meta["models"].push_back(mj);
  }
  if (opt.ceiling_draws > 0) {
    nlohmann::json cj = {{"draws", opt.ceiling_draws}, {"available", ctx.sources.available}};
    if (ctx.sources.available)
      cj["how"] = "per recording, the mean of " + std::to_string(opt.ceiling_draws) +
                  " draws of the generator (" + kProsodyGeneratorName +
                  ") with the ground truth's style, speaker seed, words and F0 and the "
                  "gesture seeds S+1..S+K (S: the ground truth's seed), normalised as the corpus's targets";
    if (ctx.sources.available)
      cj["population"] = {
          {"system", kPopulationCeiling},
          {"how", "per recording, the mean of " + std::to_string(opt.ceiling_draws) +
                      " draws of the generator with the ground truth's words and F0, each by another gesture "
                      "speaker drawn from the generator's population (a uniform style, a fresh speaker seed): "
                      "the best a model that is not told the gesture speaker can do"},
          {"no_speech", std::string(kPopulationCeiling) +
                            ":no-speech: the same with every F0 frame unvoiced (only the rules on words and the "
                            "base rate remain): its difference from the population ceiling is the most dropping "
                            "the speech can cost a model"}};
    else
      cj["why_not"] = ctx.sources.why_not;
    meta["ceiling"] = cj;
  }
  meta["splits"] = nlohmann::json::object();
}

long count_units(const Ctx& ctx) {
  long total = 0;
  const bool sampled = ctx.opt.sample_temperature > 0;
  for (const auto& s : ctx.opt.splits) {
    const long n = s == "all" ? long(ctx.all.size()) : long(ctx.corpus.split(s).test.size());
    for (const auto& m : ctx.models) {
      long passes = (m.kind == "transformer" ? 2 : 1) + (sampled ? 1 : 0);
      for (const auto& d : user_decodings(ctx.opt, m)) passes += d.expected ? 1 : d.draws;
      if (ctx.opt.drop_inputs) {
        const Decoding h = headline_decoding(ctx.opt, m);
        passes += 3 * (h.expected ? 1 : h.draws);
      }
      total += n * passes;
    }
    if (ctx.opt.ceiling_draws > 0 && ctx.sources.available) total += 2 * n;
  }
  return total;
}

// ---- stage: a transformer teacher-forced, greedy and sampled, and what it uses ----

void transformer_passes(Ctx& ctx, SplitRun& sr, const LoadedModel& m, double* marginal, Report& rep) {
  const Model& model = *m.p.transformer();
  const auto& mc = model.config();
  const auto& test = sr.split.test;
  const bool sampled = ctx.opt.sample_temperature > 0;
  SystemPreds tf{m.spec.name, m.kind, kTeacherForced, {}}, fr{m.spec.name, m.kind, kFreeRunning, {}};
  SystemPreds sm{m.spec.name, m.kind, kSampled, {}};
  // Batches run on opt.threads workers; every result goes to its IPU's slot and the sums are
  // taken in IPU order afterwards, so the numbers do not depend on the threads.
  const size_t n = test.size(), nb = (n + size_t(ctx.opt.batch) - 1) / size_t(ctx.opt.batch);
  tf.pred.resize(n), fr.pred.resize(n);
  if (sampled) sm.pred.resize(n);
  std::vector<std::array<double, 4>> ce(n);  // as given, text zeroed, F0 zeroed, BOS inputs
  std::vector<double> spread(n, kNaN);
  ctx.count->check_stop();
  auto batch_range = [&](size_t k) {
    const size_t b = k * size_t(ctx.opt.batch);
    return std::pair<size_t, size_t>{b, std::min(n, b + size_t(ctx.opt.batch))};
  };
  auto pack = [&](size_t k, Packer& p) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) {
      p.put(tf.pred[i]), p.put(fr.pred[i]);
      if (sampled) p.put(sm.pred[i]);
      for (double x : ce[i]) p.put(x);
      p.put(spread[i]);
    }
  };
  auto unpack = [&](size_t k, Unpacker& u) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) {
      u.get(tf.pred[i]), u.get(fr.pred[i]);
      if (sampled) u.get(sm.pred[i]);
      for (double& x : ce[i]) u.get(x);
      u.get(spread[i]);
    }
  };
  auto run = [&](size_t k, int) {
    const auto [b, e] = batch_range(k);
    std::vector<IpuInputs> ins;
    for (size_t i = b; i < e; ++i) {
      ins.push_back(to_inputs(ctx.corpus.ipu(test[i]), ctx.corpus.ipu_f0(test[i], m.p.config().f0_relative()),
                              ctx.cc.f0_frames_per_word, ctx.cc.text_dim));
      try {
        ins.back().check(mc);
      } catch (const Error& err) {
        throw FileError(m.spec.path, "IPU " + ipu_id(ctx.corpus, test[i]) + ": " + err.what());
      }
    }
    // Teacher-forced: BOS then the ground-truth tokens shifted right; argmax per frame.
    for (size_t i = b; i < e; ++i) {
      const auto& f = ctx.corpus.ipu(test[i]);
      const IpuInputs& in = ins[i - b];
      const int T = in.frames;
      Tokens tin(kNumChannels, T);
      for (int c = 0; c < kNumChannels; ++c) {
        tin(c, 0) = mc.bos();
        for (int t = 1; t < T; ++t) tin(c, t) = f.targets[size_t(c * T + t - 1)];
      }
      const nn::RowMat mem = forward_memory(model, in);
      const nn::RowMat logits = forward_logits(model, in, mem, tin);  // (C*T, V)
      // What the model uses: the same loss without text, without F0, without previous tokens.
      IpuInputs no_text = in, no_f0 = in;
      no_text.text.setZero();
      no_f0.f0.setZero();
      const Tokens bos = Tokens::Constant(kNumChannels, T, mc.bos());
      ce[i] = {
          cross_entropy_sum(logits, f.targets),
          cross_entropy_sum(forward_logits(model, no_text, forward_memory(model, no_text), tin), f.targets),
          cross_entropy_sum(forward_logits(model, no_f0, forward_memory(model, no_f0), tin), f.targets),
          cross_entropy_sum(forward_logits(model, in, mem, bos), f.targets)};
      if (in.words() >= 2) spread[i] = memory_spread(mem);
      Tokens tok(kNumChannels, T);
      for (int c = 0; c < kNumChannels; ++c)
        for (int t = 0; t < T; ++t) tok(c, t) = argmax(logits.row(c * T + t).data(), mc.bins);
      tf.pred[i] = tokens_to_raw(tok, mc.bins, ctx.units);
    }
    std::vector<const IpuInputs*> ptrs;
    for (const auto& in : ins) ptrs.push_back(&in);
    const auto toks = decode_batch(model, ptrs, DecodeOptions{});
    for (size_t i = b; i < e; ++i) fr.pred[i] = tokens_to_raw(toks[i - b], mc.bins, ctx.units);
    if (sampled) {
      std::vector<uint64_t> streams;
      for (size_t i = b; i < e; ++i) streams.push_back(sample_stream(sr.split_no, i));
      const auto st = decode_batch(model, ptrs, ctx.sample_opt, streams);
      for (size_t i = b; i < e; ++i) sm.pred[i] = tokens_to_raw(st[i - b], mc.bins, ctx.units);
    }
    ctx.count->add(long(e - b) * (sampled ? 3 : 2), m.spec.name);
    ctx.count->check_stop();
  };
  shared_for(ctx, nb, ctx.opt.threads, run, pack, unpack);
  Reliance rel;
  rel.split = sr.name, rel.system = m.spec.name, rel.ipus = long(n);
  double terms = 0, spread_sum = 0;
  long spread_n = 0;
  for (size_t i = 0; i < n; ++i) {
    rel.nll += ce[i][0], rel.nll_no_text += ce[i][1], rel.nll_no_speech += ce[i][2];
    rel.nll_bos_inputs += ce[i][3];
    terms += double(kNumChannels) * double(tf.pred[i][0].size());
    if (!std::isnan(spread[i])) spread_sum += spread[i], ++spread_n;
  }
  for (double* x : {&rel.nll, &rel.nll_no_text, &rel.nll_no_speech, &rel.nll_bos_inputs}) *x /= terms;
  rel.memory_spread = spread_n > 0 ? spread_sum / double(spread_n) : kNaN;
  if (std::isnan(*marginal)) *marginal = marginal_cross_entropy(ctx.corpus, sr.split, ctx.cc.bins);
  rel.marginal = *marginal;
  rep.reliance.push_back(rel);
  sr.systems.push_back(std::move(tf));
  sr.systems.push_back(std::move(fr));
  if (sampled) sr.systems.push_back(std::move(sm));
}

// ---- stage: the LSTM argmax (both modes) and sampled ----

void check_lstm_fits(const Ctx& ctx, const LoadedModel& m, const IpuRef& r) {
  const auto& lc = m.p.lstm()->cfg();
  if (ctx.corpus.ipu(r).num_words() > lc.max_words || ctx.corpus.ipu(r).num_frames() > lc.max_frames)
    throw FileError(m.spec.path,
                    "IPU " + ipu_id(ctx.corpus, r) + " exceeds the model's max_words/max_frames");
}

// IPU bi's logits [C,T,V] without the batch's padding.
std::vector<float> own_logits(const std::vector<float>& lg, const Batch& batch, int bi, int V) {
  const int T = batch.frames(bi);
  std::vector<float> own(size_t(kNumChannels) * size_t(T) * size_t(V));
  for (int c = 0; c < kNumChannels; ++c)
    std::copy_n(&lg[((size_t(bi) * size_t(batch.C) + size_t(c)) * size_t(batch.T)) * size_t(V)],
                size_t(T) * size_t(V), &own[size_t(c) * size_t(T) * size_t(V)]);
  return own;
}

void lstm_passes(Ctx& ctx, SplitRun& sr, const LoadedModel& m) {
  const auto& test = sr.split.test;
  const bool sampled = ctx.opt.sample_temperature > 0;
  SystemPreds tf{m.spec.name, m.kind, kTeacherForced, {}}, fr{m.spec.name, m.kind, kFreeRunning, {}};
  SystemPreds sm{m.spec.name, m.kind, kSampled, {}};
  const std::unique_ptr<Lstm> lstm = m.p.lstm()->clone();
  const int V = lstm->cfg().bins;
  const size_t n = test.size(), nb = (n + size_t(ctx.opt.batch) - 1) / size_t(ctx.opt.batch);
  tf.pred.resize(n);
  if (sampled) sm.pred.resize(n);
  auto batch_range = [&](size_t k) {
    const size_t b = k * size_t(ctx.opt.batch);
    return std::pair<size_t, size_t>{b, std::min(n, b + size_t(ctx.opt.batch))};
  };
  auto pack = [&](size_t k, Packer& p) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) {
      p.put(tf.pred[i]);
      if (sampled) p.put(sm.pred[i]);
    }
  };
  auto unpack = [&](size_t k, Unpacker& u) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) {
      u.get(tf.pred[i]);
      if (sampled) u.get(sm.pred[i]);
    }
  };
  // One batch at a time (one network's activations), in batch order.
  auto run = [&](size_t k, int) {
    ctx.count->check_stop();
    const auto [b, e] = batch_range(k);
    const std::vector<IpuRef> refs(test.begin() + long(b), test.begin() + long(e));
    for (const auto& r : refs) check_lstm_fits(ctx, m, r);
    const Batch batch = ctx.corpus.make_batch(refs, m.p.config().f0_relative());
    const std::vector<float> lg = lstm->logits(batch);  // [B,C,T,V]
    for (int bi = 0; bi < batch.B; ++bi) {
      const int T = batch.frames(bi);
      const std::vector<float> own = own_logits(lg, batch, bi, V);
      Tokens tok(kNumChannels, T);
      for (int c = 0; c < kNumChannels; ++c)
        for (int t = 0; t < T; ++t)
          tok(c, t) = argmax(&own[(size_t(c) * size_t(T) + size_t(t)) * size_t(V)], V);
      tf.pred[b + size_t(bi)] = tokens_to_raw(tok, V, ctx.units);
      if (sampled) {
        const Tokens st =
            choose_tokens(own.data(), T, V, ctx.sample_opt, sample_stream(sr.split_no, b + size_t(bi)));
        sm.pred[b + size_t(bi)] = tokens_to_raw(st, V, ctx.units);
      }
    }
    ctx.count->add(long(e - b) * (sampled ? 2 : 1), m.spec.name);
  };
  shared_for(ctx, nb, 1, run, pack, unpack);
  fr.pred = tf.pred;
  sr.systems.push_back(std::move(tf));
  sr.systems.push_back(std::move(fr));
  if (sampled) sr.systems.push_back(std::move(sm));
}

// ---- stage: one free-running decoding as users get it, optionally with inputs dropped ----

std::vector<Curves9> transformer_decoding(Ctx& ctx, const SplitRun& sr, const LoadedModel& m,
                                          const Decoding& d, const InputDrop& drop) {
  const Model& model = *m.p.transformer();
  const auto& test = sr.split.test;
  const int V = model.config().bins;
  const size_t n = test.size(), nb = (n + size_t(ctx.opt.batch) - 1) / size_t(ctx.opt.batch);
  std::vector<Curves9> out(n);
  auto batch_range = [&](size_t k) {
    const size_t b = k * size_t(ctx.opt.batch);
    return std::pair<size_t, size_t>{b, std::min(n, b + size_t(ctx.opt.batch))};
  };
  auto pack = [&](size_t k, Packer& p) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) p.put(out[i]);
  };
  auto unpack = [&](size_t k, Unpacker& u) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) u.get(out[i]);
  };
  auto run = [&](size_t k, int) {
    ctx.count->check_stop();
    const auto [b, e] = batch_range(k);
    std::vector<IpuInputs> ins;
    std::vector<uint64_t> streams;  // the IPU's index in its recording, as predict numbers them
    for (size_t i = b; i < e; ++i) {
      ins.push_back(to_inputs(ctx.corpus.ipu(test[i]), ctx.corpus.ipu_f0(test[i], m.p.config().f0_relative()),
                              ctx.cc.f0_frames_per_word, ctx.cc.text_dim, drop));
      streams.push_back(uint64_t(test[i].ipu));
      try {
        ins.back().check(model.config());
      } catch (const Error& err) {
        throw FileError(m.spec.path, "IPU " + ipu_id(ctx.corpus, test[i]) + ": " + err.what());
      }
    }
    std::vector<const IpuInputs*> ptrs;
    for (const auto& in : ins) ptrs.push_back(&in);
    const int draws = d.expected ? 1 : d.draws;
    for (int k2 = 0; k2 < draws; ++k2) {
      DecodeOptions o = d.decode;
      o.seed = d.decode.seed + uint64_t(k2);
      std::vector<nn::RowMat> pr;
      const auto toks = decode_batch(model, ptrs, o, streams, d.expected ? &pr : nullptr);
      for (size_t i = b; i < e; ++i)
        add_into(out[i], d.expected ? expected_raw(pr[i - b], ins[i - b].frames, V, ctx.units)
                                    : tokens_to_raw(toks[i - b], V, ctx.units));
    }
    for (size_t i = b; i < e; ++i)
      for (auto& ch : out[i])
        for (auto& v : ch) v /= draws;
    ctx.count->add(long(e - b) * draws, m.spec.name);
  };
  shared_for(ctx, nb, ctx.opt.threads, run, pack, unpack);
  return out;
}

std::vector<Curves9> lstm_decoding(Ctx& ctx, const SplitRun& sr, const LoadedModel& m, const Decoding& d,
                                   const InputDrop& drop) {
  const auto& test = sr.split.test;
  const int V = m.p.config().bins;
  const size_t n = test.size(), nb = (n + size_t(ctx.opt.batch) - 1) / size_t(ctx.opt.batch);
  std::vector<Curves9> out(n);
  std::vector<std::unique_ptr<Lstm>> clones(size_t(std::max(1, ctx.opt.threads)));  // per worker: activations
  auto batch_range = [&](size_t k) {
    const size_t b = k * size_t(ctx.opt.batch);
    return std::pair<size_t, size_t>{b, std::min(n, b + size_t(ctx.opt.batch))};
  };
  auto pack = [&](size_t k, Packer& p) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) p.put(out[i]);
  };
  auto unpack = [&](size_t k, Unpacker& u) {
    const auto [b, e] = batch_range(k);
    for (size_t i = b; i < e; ++i) u.get(out[i]);
  };
  auto run = [&](size_t k, int worker) {
    ctx.count->check_stop();
    auto& lstm = clones[size_t(worker)];
    if (!lstm) lstm = m.p.lstm()->clone();
    const auto [b, e] = batch_range(k);
    const std::vector<IpuRef> refs(test.begin() + long(b), test.begin() + long(e));
    for (const auto& r : refs) check_lstm_fits(ctx, m, r);
    Batch batch = ctx.corpus.make_batch(refs, m.p.config().f0_relative());
    if (drop.speech) std::fill(batch.f0.begin(), batch.f0.end(), 0.f);  // masks kept
    if (drop.text) std::fill(batch.text.begin(), batch.text.end(), 0.f);
    const std::vector<float> lg = lstm->logits(batch);  // [B,C,T,V]
    const int draws = d.expected ? 1 : d.draws;
    for (int bi = 0; bi < batch.B; ++bi) {
      const int T = batch.frames(bi);
      const std::vector<float> own = own_logits(lg, batch, bi, V);
      Curves9& o = out[b + size_t(bi)];
      if (d.expected) {
        o = expected_raw(softmax_rows(own.data(), T, V), T, V, ctx.units);
        continue;
      }
      for (int k2 = 0; k2 < draws; ++k2) {
        DecodeOptions dk = d.decode;
        dk.seed = d.decode.seed + uint64_t(k2);
        add_into(o, tokens_to_raw(choose_tokens(own.data(), T, V, dk, uint64_t(refs[size_t(bi)].ipu)), V,
                                  ctx.units));
      }
      for (auto& ch : o)
        for (auto& v : ch) v /= draws;
    }
    ctx.count->add(long(e - b) * draws, m.spec.name);
  };
  shared_for(ctx, nb, ctx.opt.threads, run, pack, unpack);
  return out;
}

std::vector<Curves9> decoding(Ctx& ctx, const SplitRun& sr, const LoadedModel& m, const Decoding& d,
                              const InputDrop& drop = {}) {
  return m.p.transformer() ? transformer_decoding(ctx, sr, m, d, drop) : lstm_decoding(ctx, sr, m, d, drop);
}

// The modes of Options::expected / draws / as_say, then the dropped-input systems in the headline mode.
void user_passes(Ctx& ctx, SplitRun& sr, const LoadedModel& m) {
  std::vector<std::pair<Decoding, size_t>> done;  // decodings made so far, with their system's slot
  for (const auto& d : user_decodings(ctx.opt, m)) {
    SystemPreds s{m.spec.name, m.kind, d.mode, {}};
    const auto same = std::find_if(done.begin(), done.end(),
                                   [&](const auto& x) { return x.first.same(d, scores_at_once(m)); });
    if (same != done.end()) {  // e.g. an LSTM's as-say is its expectation: no second pass
      s.pred = sr.systems[same->second].pred;
      ctx.count->add(long(sr.split.test.size()) * (d.expected ? 1 : d.draws), m.spec.name);
    } else {
      s.pred = decoding(ctx, sr, m, d);
    }
    done.push_back({d, sr.systems.size()});
    sr.systems.push_back(std::move(s));
  }
  if (!ctx.opt.drop_inputs) return;
  const Decoding h = headline_decoding(ctx.opt, m);
  for (const auto& drop : kDrops) {
    SystemPreds s{m.spec.name + ":" + drop.name, m.kind, h.mode, {}};
    s.pred = decoding(ctx, sr, m, h, drop);
    sr.systems.push_back(std::move(s));
  }
}

// ---- stage: references (training mean, another IPU, the ceiling) ----

// A reference's prediction in every mode (it does not depend on the mode).
void push_every_mode(const Ctx& ctx, SplitRun& sr, SystemPreds ref) {
  for (size_t k = 1; k < ctx.modes.size(); ++k) {
    SystemPreds copy = ref;
    copy.mode = ctx.modes[k];
    sr.systems.push_back(std::move(copy));
  }
  ref.mode = ctx.modes[0];
  sr.systems.push_back(std::move(ref));
}

void reference_passes(const Ctx& ctx, SplitRun& sr) {
  const auto& test = sr.split.test;
  std::array<double, kNumChannels> mean{};
  long n = 0;
  for (const auto& r : sr.split.train) {
    const auto& f = ctx.corpus.ipu(r);
    for (int t = 0; t < f.num_frames(); ++t)
      for (int c = 0; c < kNumChannels; ++c) mean[size_t(c)] += f.values[size_t(t * kNumChannels + c)];
    n += f.num_frames();
  }
  if (n == 0)
    throw Error("eval: split '" + sr.name + "' has no training frames for the train-mean reference");
  nlohmann::json mj = nlohmann::json::object();
  SystemPreds mp{kTrainMean, "reference", kTeacherForced, {}};
  for (size_t i = 0; i < test.size(); ++i) {
    Curves9 p;
    for (int c = 0; c < kNumChannels; ++c)
      p[size_t(c)].assign(sr.gt[i][size_t(c)].size(), ctx.units.raw(c, mean[size_t(c)] / double(n)));
    mp.pred.push_back(std::move(p));
  }
  for (int c = 0; c < kNumChannels; ++c)
    mj[std::string(name(channel_at(c)))] = ctx.units.raw(c, mean[size_t(c)] / double(n));
  sr.sj["train_mean_raw"] = mj;
  push_every_mode(ctx, sr, std::move(mp));

  SystemPreds op{kOtherIpu, "reference", kTeacherForced, {}};
  nlohmann::json pairing = nlohmann::json::object();
  for (size_t i = 0; i < test.size(); ++i) {
    std::string chosen;
    op.pred.push_back(other_ipu(ctx.corpus, ctx.all, test[i], int(sr.gt[i][0].size()), ctx.opt.seed,
                                sr.split_no, i, ctx.units, &chosen));
    pairing[ipu_id(ctx.corpus, test[i])] = chosen;
  }
  sr.sj["other_ipu_pairing"] = pairing;
  push_every_mode(ctx, sr, std::move(op));
}

// The generator's ceiling on the split's test recordings, on opt.threads workers. A recording whose
// sources cannot be re-run leaves the split without a ceiling, and the report says why.
void ceiling_pass(Ctx& ctx, SplitRun& sr) {
  if (ctx.opt.ceiling_draws <= 0 || !ctx.sources.available) return;
  const auto& test = sr.split.test;
  std::vector<int> recs;  // distinct recordings of the test set
  for (const auto& r : test) recs.push_back(r.recording);
  std::sort(recs.begin(), recs.end());
  recs.erase(std::unique(recs.begin(), recs.end()), recs.end());
  // [recording slot][ipu][T*C]: the ceiling, then the population ceiling
  std::vector<std::vector<std::vector<float>>> vals(recs.size()), pop(recs.size()), pop_ns(recs.size());
  try {
    shared_for(
        ctx, recs.size(), ctx.opt.threads,
        [&](size_t k, int) {
          ctx.count->check_stop();
          const auto& rec = ctx.corpus.recordings()[size_t(recs[k])];
          auto refs = generator_references(ctx.cc, rec, ctx.sources.at(rec.id), ctx.opt.ceiling_draws);
          vals[k] = std::move(refs.ceiling);
          pop[k] = std::move(refs.population);
          pop_ns[k] = std::move(refs.population_no_speech);
          long ipus = 0;
          for (const auto& r : test) ipus += r.recording == recs[k] ? 1 : 0;
          ctx.count->add(ipus, kCeiling);
          ctx.count->add(ipus, kPopulationCeiling);
        },
        [&](size_t k, Packer& p) {
          for (const auto* x : {&vals[k], &pop[k], &pop_ns[k]}) {
            p.put(uint64_t(x->size()));
            for (const auto& v : *x) p.put(v);
          }
        },
        [&](size_t k, Unpacker& u) {
          for (auto* x : {&vals[k], &pop[k], &pop_ns[k]}) {
            uint64_t m = 0;
            u.get(m);
            x->resize(size_t(m));
            for (auto& v : *x) u.get(v);
          }
        });
  } catch (const Error& e) {
    sr.sj["ceiling"] = {{"available", false}, {"why_not", describe(e)}};
    return;
  }
  sr.sj["ceiling"] = {{"available", true}, {"recordings", recs.size()}};
  const std::string pop_no_speech = std::string(kPopulationCeiling) + ":no-speech";
  for (const auto& [system, values] : {std::pair{std::string(kCeiling), &vals},
                                       std::pair{std::string(kPopulationCeiling), &pop},
                                       std::pair{pop_no_speech, &pop_ns}}) {
    SystemPreds cp{system, "reference", kTeacherForced, {}};
    for (const auto& r : test) {
      const size_t slot = size_t(std::lower_bound(recs.begin(), recs.end(), r.recording) - recs.begin());
      const auto& v = (*values)[slot][size_t(r.ipu)];
      const int T = int(v.size() / kNumChannels);
      Curves9 p;
      for (int c = 0; c < kNumChannels; ++c) {
        p[size_t(c)].resize(size_t(T));
        for (int t = 0; t < T; ++t) p[size_t(c)][size_t(t)] = ctx.units.raw(c, v[size_t(t * kNumChannels + c)]);
      }
      cp.pred.push_back(std::move(p));
    }
    push_every_mode(ctx, sr, std::move(cp));
  }
}

// ---- stage: scores (rows, shares of the ceiling, inputs matter, paired tests) ----

Paired paired_test(const SplitRun& sr, const char* mode, bool filtered, const std::string& a,
                   const std::string& b, const std::vector<double>& x, const std::vector<double>& y) {
  Paired p;
  p.split = sr.name, p.mode = mode, p.a = a, p.b = b, p.filtered = filtered;
  p.n = long(x.size());
  p.t.t = p.t.p = p.t.lo = p.t.hi = kNaN;
  p.wilcoxon.p = p.wilcoxon.v = kNaN;
  double md = 0;
  for (size_t i = 0; i < x.size(); ++i) md += x[i] - y[i];
  p.t.mean_diff = x.empty() ? kNaN : md / double(x.size());
  try {
    p.t = stats::paired_t(x, y);
  } catch (const Error&) {  // fewer than 2 IPUs or identical predictions: no test
  }
  try {
    p.wilcoxon = stats::wilcoxon_signed_rank(x, y);
  } catch (const Error&) {
  }
  return p;
}

// The model a dropped-input system belongs to, and what was dropped ("" for any other system).
std::pair<std::string, std::string> dropped_of(const std::string& system) {
  for (const char* suf : kDropSuffixes) {
    const std::string s = suf;
    if (system.size() > s.size() && system.compare(system.size() - s.size(), s.size(), s) == 0)
      return {system.substr(0, system.size() - s.size()), s.substr(1)};
  }
  return {system, ""};
}

Row score_system(const Ctx& ctx, const SplitRun& sr, const SystemPreds& s, const std::vector<IpuAcc>& acc,
                 bool filtered) {
  Row row;
  row.split = sr.name, row.system = s.system, row.kind = s.kind, row.mode = s.mode, row.filtered = filtered;
  std::tie(row.model, row.dropped) = dropped_of(s.system);
  row.ipus = long(sr.split.test.size());
  metrics::Accumulator pooled[kNumChannels];
  for (const auto& a : acc)
    for (int c = 0; c < kNumChannels; ++c) pooled[c] += a[size_t(c)];
  double sum = 0;
  for (int c = 0; c < kNumChannels; ++c) {
    const double pn = ctx.units.per_norm(c);
    row.ch[size_t(c)] = metrics::finish(pooled[c], pn, is_au(channel_at(c)));
    sum += row.ch[size_t(c)].rmse_norm;
    row.rmse_norm_ci[size_t(c)] = bootstrap_metric(acc, c, pn, false, ctx.opt.bootstrap, ctx.opt.seed);
    row.pcc_ci[size_t(c)] = bootstrap_metric(acc, c, pn, true, ctx.opt.bootstrap, ctx.opt.seed);
  }
  row.mean_rmse_norm = sum / kNumChannels;
  return row;
}

void score_split(const Ctx& ctx, const SplitRun& sr, Report& rep) {
  for (bool filtered : {false, true}) {
    std::map<std::string, std::vector<double>> per_ipu;  // "system/mode" -> per-IPU mean rmse_norm
    const size_t first_row = rep.rows.size();
    for (const auto& s : sr.systems) {
      const auto acc = accumulate(s.pred, sr.gt, filtered, ctx.opt.metric);
      rep.rows.push_back(score_system(ctx, sr, s, acc, filtered));
      std::vector<double> v;
      for (const auto& a : acc) {
        double m = 0;
        for (int c = 0; c < kNumChannels; ++c)
          m += metrics::finish(a[size_t(c)], ctx.units.per_norm(c), false).rmse_norm;
        v.push_back(m / kNumChannels);
      }
      per_ipu[s.system + "/" + s.mode] = std::move(v);
    }
    // Share of the ceiling, and model minus dropped, against rows of the same mode and filter.
    auto find = [&](const std::string& sys, const std::string& mode) -> const Row* {
      for (size_t i = first_row; i < rep.rows.size(); ++i)
        if (rep.rows[i].system == sys && rep.rows[i].mode == mode) return &rep.rows[i];
      return nullptr;
    };
    for (size_t i = first_row; i < rep.rows.size(); ++i) {
      Row& row = rep.rows[i];
      if (const Row* ceil = find(kCeiling, row.mode))
        for (int c = 0; c < kNumChannels; ++c)
          row.pcc_share_ceiling[size_t(c)] = row.ch[size_t(c)].pcc / ceil->ch[size_t(c)].pcc;
      if (const Row* pop = find(kPopulationCeiling, row.mode))
        for (int c = 0; c < kNumChannels; ++c)
          row.pcc_share_population[size_t(c)] = row.ch[size_t(c)].pcc / pop->ch[size_t(c)].pcc;
      if (row.dropped.empty()) continue;
      const Row* model = find(row.model, row.mode);
      if (!model) continue;
      InputsMatter im;
      im.split = sr.name, im.mode = row.mode, im.model = row.model, im.dropped = row.dropped,
      im.filtered = filtered;
      for (int c = 0; c < kNumChannels; ++c)
        im.pcc_diff[size_t(c)] = model->ch[size_t(c)].pcc - row.ch[size_t(c)].pcc;
      im.mean_rmse_norm_diff = model->mean_rmse_norm - row.mean_rmse_norm;
      rep.inputs_matter.push_back(im);
    }
    // Paired tests: every two systems of a mode, except that a dropped-input system is compared
    // with its own model only.
    for (const char* mode : ctx.modes) {
      std::vector<std::string> names;
      for (const auto& s : sr.systems)
        if (s.mode == mode && dropped_of(s.system).second.empty()) names.push_back(s.system);
      for (size_t a = 0; a < names.size(); ++a)
        for (size_t b = a + 1; b < names.size(); ++b)
          rep.paired.push_back(paired_test(sr, mode, filtered, names[a], names[b],
                                           per_ipu[names[a] + "/" + mode], per_ipu[names[b] + "/" + mode]));
      for (const auto& s : sr.systems) {
        const auto [model, dropped] = dropped_of(s.system);
        if (s.mode != mode || dropped.empty()) continue;
        rep.paired.push_back(paired_test(sr, mode, filtered, model, s.system, per_ipu[model + "/" + mode],
                                         per_ipu[s.system + "/" + mode]));
      }
    }
  }
}

// ---- stage: one split ----

train::Split split_named(const Ctx& ctx, const std::string& name) {
  if (name != "all") return ctx.corpus.split(name);
  train::Split s;  // every IPU is tested; the "training" mean is the mean of the IPUs evaluated
  s.name = "all";
  s.test = ctx.all;
  s.train = ctx.all;
  return s;
}

void evaluate_split(Ctx& ctx, size_t split_no, Report& rep) {
  SplitRun sr;
  sr.name = ctx.opt.splits[split_no];
  sr.split_no = split_no;
  sr.split = split_named(ctx, sr.name);
  const auto& test = sr.split.test;
  sr.sj = {{"test_ipus", test.size()}, {"train_ipus", sr.split.train.size()}};
  if (sr.name == "all")
    sr.sj["note"] = "every IPU of the corpus is tested; train-mean is the mean over these same IPUs";
  if (!sr.split.test_speakers.empty()) sr.sj["test_speakers"] = sr.split.test_speakers;
  long frames = 0;
  for (const auto& r : test) frames += ctx.corpus.ipu(r).num_frames();
  sr.sj["test_frames"] = frames;
  if (test.empty()) {
    sr.sj["note"] = "empty test set: nothing evaluated";
    rep.meta["splits"][sr.name] = sr.sj;
    return;
  }
  for (const auto& r : test) sr.gt.push_back(gt_raw(ctx.corpus.ipu(r), ctx.units));

  double marginal = kNaN;  // the training-histogram loss: the same for every transformer of the split
  for (const auto& m : ctx.models) {
    if (m.p.transformer())
      transformer_passes(ctx, sr, m, &marginal, rep);
    else
      lstm_passes(ctx, sr, m);
    user_passes(ctx, sr, m);
  }
  reference_passes(ctx, sr);
  ceiling_pass(ctx, sr);
  rep.meta["splits"][sr.name] = sr.sj;
  score_split(ctx, sr, rep);

  for (const auto& id : ctx.opt.plot_ipus)  // curves of the IPUs to plot
    for (size_t i = 0; i < test.size(); ++i)
      if (ipu_id(ctx.corpus, test[i]) == id) {
        IpuCurves ic;
        ic.id = id, ic.split = sr.name, ic.gt = sr.gt[i];
        for (const auto& s : sr.systems) ic.pred[s.system + "/" + s.mode] = s.pred[i];
        rep.curves.push_back(std::move(ic));
      }
}

}  // namespace

const char* headline_mode(const Options& opt) {
  if (opt.as_say) return kAsSay;
  if (opt.draws > 0) return kDraws;
  if (opt.expected) return kExpected;
  return kFreeRunning;
}

Report run(const Options& opt, const Progress& progress, const Comm& comm) {
  check_options(opt);
  const Corpus corpus = Corpus::open(opt.corpus);
  Ctx ctx{
      opt, corpus, corpus.config(), Units{corpus.config().au_max, corpus.config().rot_range_rad}, {}, {}, {},
      {},  {},     nullptr};
  for (const auto& spec : opt.models) {
    ctx.models.push_back(load_model(spec, ctx.cc));
    if (ctx.models.back().p.config().f0_relative()) {
      try {
        corpus.require_f0_refs();
      } catch (const FileError& e) {
        throw FileError(spec.path, std::string("reads f0_relative inputs, but ") + e.what());
      }
    }
  }

  // Every IPU of the corpus, for the other-IPU pairing; plot ids resolved up front.
  for (int r = 0; r < int(corpus.recordings().size()); ++r)
    for (int i = 0; i < int(corpus.recordings()[size_t(r)].ipus.size()); ++i) ctx.all.push_back({r, i});
  for (const auto& id : opt.plot_ipus) {
    bool found = false;
    for (const auto& r : ctx.all) found = found || ipu_id(corpus, r) == id;
    if (!found)
      throw UsageError("eval: --plot-ipus '" + id + "' is not an IPU of the corpus (RECORDING:INDEX)");
  }
  ctx.modes = {kTeacherForced, kFreeRunning};
  if (opt.sample_temperature > 0) ctx.modes.push_back(kSampled);
  if (opt.expected) ctx.modes.push_back(kExpected);
  if (opt.draws > 0) ctx.modes.push_back(kDraws);
  if (opt.as_say) ctx.modes.push_back(kAsSay);
  ctx.sample_opt.sample = true, ctx.sample_opt.temperature = opt.sample_temperature;
  ctx.sample_opt.top_p = opt.sample_top_p, ctx.sample_opt.seed = opt.seed;
  if (opt.ceiling_draws > 0) ctx.sources = find_generator_sources(corpus);

  Report rep;
  rep.synthetic = corpus.synthetic();
  describe_run(ctx, rep);
  ctx.comm = &comm;
  Counter count{progress, count_units(ctx)};
  count.scale = comm.size();
  ctx.count = &count;
  for (size_t split_no = 0; split_no < opt.splits.size(); ++split_no) evaluate_split(ctx, split_no, rep);
  progress(count.total, count.total, "done");
  return rep;
}

nlohmann::json to_json(const Report& r) {
  nlohmann::json j;
  j["format"] = "upperface-eval";
  j["version"] = 1;
  j["meta"] = r.meta;
  if (r.synthetic) j["warning"] = "SYNTHETIC ground truth: the corpus manifest marks recordings as synthetic";
  j["rows"] = nlohmann::json::array();
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  for (const auto& row : r.rows) {
    nlohmann::json rj = {{"split", row.split},
                         {"system", row.system},
                         {"kind", row.kind},
                         {"mode", row.mode},
                         {"filter", filter_name(row.filtered)},
                         {"ipus", row.ipus},
                         {"mean_rmse_norm", num(row.mean_rmse_norm)}};
    if (!row.dropped.empty()) rj["dropped"] = {{"model", row.model}, {"inputs", row.dropped}};
    for (int c = 0; c < kNumChannels; ++c) {
      const auto& m = row.ch[size_t(c)];
      nlohmann::json cj = {
          {"frames", m.frames},
          {"rmse_norm", num(m.rmse_norm)},
          {"rmse_norm_ci", {num(row.rmse_norm_ci[size_t(c)].lo), num(row.rmse_norm_ci[size_t(c)].hi)}},
          {"rmse_raw", num(m.rmse_raw)},
          {"pcc", num(m.pcc)},
          {"pcc_ci", {num(row.pcc_ci[size_t(c)].lo), num(row.pcc_ci[size_t(c)].hi)}}};
      if (std::isfinite(row.pcc_share_ceiling[size_t(c)]))
        cj["pcc_share_of_ceiling"] = row.pcc_share_ceiling[size_t(c)];
      if (std::isfinite(row.pcc_share_population[size_t(c)]))
        cj["pcc_share_of_population_ceiling"] = row.pcc_share_population[size_t(c)];
      if (is_au(channel_at(c))) {
        cj["ahr"] = num(m.ahr);
        cj["nahr"] = num(m.nahr);
        cj["precision"] = num(m.precision);
        cj["recall"] = num(m.recall);
        cj["f1"] = num(m.f1);
      }
      rj["channels"][std::string(name(channel_at(c)))] = cj;
    }
    j["rows"].push_back(rj);
  }
  j["reliance"] = nlohmann::json::array();
  for (const auto& x : r.reliance)
    j["reliance"].push_back({{"split", x.split},
                             {"system", x.system},
                             {"ipus", x.ipus},
                             {"statistic", "teacher-forced cross-entropy, nats per channel and real frame"},
                             {"nll", num(x.nll)},
                             {"nll_text_zeroed", num(x.nll_no_text)},
                             {"nll_f0_zeroed", num(x.nll_no_speech)},
                             {"nll_previous_tokens_bos", num(x.nll_bos_inputs)},
                             {"nll_marginal", num(x.marginal)},
                             {"memory_spread", num(x.memory_spread)}});
  if (!r.inputs_matter.empty()) {
    j["inputs_matter"] = nlohmann::json::array();
    for (const auto& x : r.inputs_matter) {
      nlohmann::json d = nlohmann::json::object();
      for (int c = 0; c < kNumChannels; ++c) d[std::string(name(channel_at(c)))] = num(x.pcc_diff[size_t(c)]);
      j["inputs_matter"].push_back({{"split", x.split},
                                    {"mode", x.mode},
                                    {"filter", filter_name(x.filtered)},
                                    {"model", x.model},
                                    {"dropped", x.dropped},
                                    {"statistic", "PCC of the model minus PCC with the inputs dropped"},
                                    {"pcc_diff", d},
                                    {"mean_rmse_norm_diff", num(x.mean_rmse_norm_diff)}});
    }
  }
  j["paired"] = nlohmann::json::array();
  for (const auto& p : r.paired)
    j["paired"].push_back({{"split", p.split},
                           {"mode", p.mode},
                           {"filter", filter_name(p.filtered)},
                           {"a", p.a},
                           {"b", p.b},
                           {"ipus", p.n},
                           {"statistic", "per-IPU rmse_norm averaged over the 9 channels, a - b"},
                           {"mean_diff", num(p.t.mean_diff)},
                           {"ci95", {num(p.t.lo), num(p.t.hi)}},
                           {"t", num(p.t.t)},
                           {"t_p", num(p.t.p)},
                           {"wilcoxon_v", num(p.wilcoxon.v)},
                           {"wilcoxon_p", num(p.wilcoxon.p)}});
  return j;
}

std::string to_csv(const Report& r) {
  std::ostringstream s;
  // ground_truth: "synthetic" when the corpus manifest says so, on every row (survives filtering).
  s << "split,system,kind,mode,filter,channel,frames,rmse_norm,rmse_norm_lo,rmse_norm_hi,rmse_raw,pcc,pcc_lo,"
       "pcc_hi,ahr,nahr,precision,recall,f1,pcc_share_ceiling,ground_truth\n";
  const char* gt = r.synthetic ? "synthetic" : "measured";
  for (const auto& row : r.rows)
    for (int c = 0; c < kNumChannels; ++c) {
      const auto& m = row.ch[size_t(c)];
      s << row.split << ',' << row.system << ',' << row.kind << ',' << row.mode << ','
        << filter_name(row.filtered) << ',' << name(channel_at(c)) << ',' << m.frames << ','
        << csv_num(m.rmse_norm) << ',' << csv_num(row.rmse_norm_ci[size_t(c)].lo) << ','
        << csv_num(row.rmse_norm_ci[size_t(c)].hi) << ',' << csv_num(m.rmse_raw) << ',' << csv_num(m.pcc)
        << ',' << csv_num(row.pcc_ci[size_t(c)].lo) << ',' << csv_num(row.pcc_ci[size_t(c)].hi) << ','
        << csv_num(m.ahr) << ',' << csv_num(m.nahr) << ',' << csv_num(m.precision) << ',' << csv_num(m.recall)
        << ',' << csv_num(m.f1) << ',' << csv_num(row.pcc_share_ceiling[size_t(c)]) << ',' << gt << '\n';
    }
  return s.str();
}

namespace {

void md_intro(std::ostringstream& s, const Report& r) {
  s << "# upperface eval\n\n";
  if (r.synthetic)
    s << "**SYNTHETIC ground truth**: the corpus manifest marks its recordings as synthetic; these numbers "
         "say how "
         "well a model learns the generator, not human behaviour.\n\n";
  s << "Corpus `" << r.meta.value("corpus", "") << "`, seed " << r.meta.value("seed", 0) << ", "
    << r.meta.value("bootstrap_resamples", 0)
    << " bootstrap resamples over IPUs (95 % intervals in brackets). "
    << "AU activation threshold " << r.meta.value("au_threshold", 0.5) << " intensity; median filter kernel "
    << r.meta.value("median_kernel", 7) << " (zero-padded, per IPU, on prediction and ground truth).\n\n"
    << "*Teacher-forced*: the ground-truth previous tokens are fed. *Free-running*: the model's own greedy "
       "tokens "
       "are fed (what a user gets). The LSTM baseline and the references do not read previous tokens: their "
       "two "
       "modes are the same numbers. *Sampled* (when asked for): free-running with tokens drawn from the "
       "model's distribution (the LSTM draws each frame). References: `train-mean` predicts each channel's "
       "training mean; "
       "`other-ipu` "
       "is the ground truth of another IPU of the same (or the next longer) length. RMSE is on the "
       "normalised [0,1] "
       "scale (raw units in the CSV/JSON). `n/a`: undefined (constant series for PCC, no (in)active frame "
       "for "
       "AHR/NAHR).\n\n";
  const auto& modes = r.meta.contains("modes") ? r.meta["modes"] : nlohmann::json::object();
  if (modes.contains(kAsSay) || modes.contains(kExpected) || modes.contains(kDraws)) {
    s << "Decodings as users get them: ";
    if (modes.contains(kAsSay)) s << "*as-say*: " << modes[kAsSay].get<std::string>() << "; ";
    if (modes.contains(kExpected)) s << "*expected*: " << modes[kExpected].get<std::string>() << "; ";
    if (modes.contains(kDraws)) s << "*draws*: " << modes[kDraws].get<std::string>() << "; ";
    s << modes.value("streams", "") << ".\n\n";
  }
  if (r.meta.contains("dropped_inputs"))
    s << "*Inputs dropped* (in the headline mode, " << r.meta.value("headline_mode", "")
      << "): `NAME:no-inputs` "
      << "has F0 and text zeroed, `NAME:no-text` the word embeddings, `NAME:no-speech` the F0 values (masks "
         "kept), as `predict --drop` does.\n\n";
  if (r.meta.contains("ceiling")) {
    const auto& c = r.meta["ceiling"];
    if (c.value("available", false))
      s << "*Ceiling*: " << c.value("how", "") << ". Scored against the ground truth like a model.\n\n";
    else
      s << "*Ceiling*: none: " << c.value("why_not", "") << ".\n\n";
  }
}

void md_reliance(std::ostringstream& s, const Report& r, const std::string& sp) {
  bool any_rel = false;
  for (const auto& x : r.reliance) any_rel |= x.split == sp;
  if (!any_rel) return;
  s << "### What each transformer uses\n\nTeacher-forced cross-entropy (nats per channel and frame; "
       "lower is better) with the inputs as they are, with one input taken away, and the cross-entropy "
       "of each channel's training histogram (what a model reaches that ignores every input). An input "
       "the model uses raises the loss when it is taken away. *Memory spread*: how much the CMAM output "
       "differs between the words of an IPU (0: the same for every word).\n\n"
       "| model | as given | text zeroed | F0 zeroed | previous tokens = BOS | training histogram | "
       "memory "
       "spread |\n|---|---|---|---|---|---|---|\n";
  for (const auto& x : r.reliance)
    if (x.split == sp)
      s << "| " << x.system << " | " << fmt(x.nll, 3) << " | " << fmt(x.nll_no_text, 3) << " | "
        << fmt(x.nll_no_speech, 3) << " | " << fmt(x.nll_bos_inputs, 3) << " | " << fmt(x.marginal, 3)
        << " | " << fmt(x.memory_spread, 3) << " |\n";
  s << '\n';
}

void md_channel_header(std::ostringstream& s, const char* first, int nch, const char* extra = nullptr) {
  s << "| " << first << " |";
  for (int c = 0; c < nch; ++c) s << ' ' << name(channel_at(c)) << " |";
  if (extra) s << ' ' << extra << " |";
  s << "\n|---|";
  for (int c = 0; c < nch; ++c) s << "---|";
  if (extra) s << "---|";
  s << '\n';
}

void md_metric_tables(std::ostringstream& s, const std::vector<const Row*>& rows) {
  struct Col {
    const char* title;
    bool au_only;
  };
  for (const Col col : {Col{"RMSE (normalised)", false}, Col{"PCC", false}, Col{"AHR (%)", true},
                        Col{"NAHR (%)", true}, Col{"F1 of activation", true}}) {
    const std::string t = col.title;
    const int nch = col.au_only ? kNumAUs : kNumChannels;
    const bool rmse = t.rfind("RMSE", 0) == 0;
    s << "**" << t << "**\n\n";
    md_channel_header(s, "model", nch, rmse ? "mean" : nullptr);
    for (const Row* row : rows) {
      s << "| " << row->system << " |";
      for (int c = 0; c < nch; ++c) {
        const auto& m = row->ch[size_t(c)];
        if (rmse)
          s << ' ' << fmt(m.rmse_norm, 3) << " [" << fmt(row->rmse_norm_ci[size_t(c)].lo, 3) << ", "
            << fmt(row->rmse_norm_ci[size_t(c)].hi, 3) << "] |";
        else if (t == "PCC")
          s << ' ' << fmt(m.pcc, 3) << " [" << fmt(row->pcc_ci[size_t(c)].lo, 3) << ", "
            << fmt(row->pcc_ci[size_t(c)].hi, 3) << "] |";
        else if (t.rfind("AHR", 0) == 0)
          s << ' ' << fmt(m.ahr, 1) << " |";
        else if (t.rfind("NAHR", 0) == 0)
          s << ' ' << fmt(m.nahr, 1) << " |";
        else
          s << ' ' << fmt(m.f1, 3) << " |";
      }
      if (rmse) s << ' ' << fmt(row->mean_rmse_norm, 3) << " |";
      s << '\n';
    }
    s << '\n';
  }
}

// The headline extras: each PCC as a share of the ceiling's, and model minus dropped inputs.
void md_headline_extras(std::ostringstream& s, const Report& r, const std::vector<const Row*>& rows,
                        const std::string& sp, const std::string& mode, bool filtered) {
  // One table per reference present: each model row's PCC over that reference's, per channel.
  auto share_table = [&](const char* reference, const char* title,
                         std::array<double, kNumChannels> Row::*share) {
    if (std::none_of(rows.begin(), rows.end(), [&](const Row* x) { return x->system == reference; })) return;
    s << title << "\n\n";
    md_channel_header(s, "model", kNumChannels);
    for (const Row* row : rows) {
      if (row->kind == "reference") continue;
      s << "| " << row->system << " |";
      for (int c = 0; c < kNumChannels; ++c) s << ' ' << fmt((row->*share)[size_t(c)], 2) << " |";
      s << '\n';
    }
    s << '\n';
  };
  share_table(kCeiling, "**PCC as a share of the ceiling's PCC** (model PCC / ceiling PCC per channel)",
              &Row::pcc_share_ceiling);
  share_table(kPopulationCeiling,
              "**PCC as a share of the population ceiling's PCC** (the generator's expectation when the gesture "
              "speaker is not known: what a model not told the speaker can at best reach)",
              &Row::pcc_share_population);
  bool any = false;
  for (const auto& x : r.inputs_matter) any |= x.split == sp && x.mode == mode && x.filtered == filtered;
  if (!any) return;
  s << "**Inputs matter**: PCC of the model minus PCC of the same model with inputs dropped (positive: the "
       "model follows that input), and the same for the mean normalised RMSE (negative: the inputs bring it "
       "closer)\n\n";
  md_channel_header(s, "model, dropped", kNumChannels, "mean RMSE diff");
  for (const auto& x : r.inputs_matter)
    if (x.split == sp && x.mode == mode && x.filtered == filtered) {
      s << "| " << x.model << ", " << x.dropped << " |";
      for (int c = 0; c < kNumChannels; ++c) s << ' ' << fmt(x.pcc_diff[size_t(c)], 3) << " |";
      s << ' ' << fmt(x.mean_rmse_norm_diff, 4) << " |\n";
    }
  s << '\n';
}

void md_paired(std::ostringstream& s, const Report& r, const std::string& sp, const std::string& mode,
               bool filtered) {
  s << "**Paired tests** (per-IPU normalised RMSE averaged over the 9 channels; difference a - b, "
       "negative: a "
       "is closer to the ground truth)\n\n| a | b | mean diff [95 % CI] | paired t p | Wilcoxon p "
       "|\n|---|---|---|---|---|\n";
  for (const auto& p : r.paired)
    if (p.split == sp && p.mode == mode && p.filtered == filtered)
      s << "| " << p.a << " | " << p.b << " | " << fmt(p.t.mean_diff, 4) << " [" << fmt(p.t.lo, 4) << ", "
        << fmt(p.t.hi, 4) << "] | " << fmt(p.t.p, 4) << " | " << fmt(p.wilcoxon.p, 4) << " |\n";
  s << '\n';
}

std::string split_title(const std::string& sp) {
  if (sp == "sd") return "SD (speaker-dependent)";
  if (sp == "si") return "SI (speaker-independent)";
  return "All IPUs of the corpus";
}

}  // namespace

std::string to_markdown(const Report& r) {
  std::ostringstream s;
  md_intro(s, r);
  std::vector<std::string> splits;
  for (const auto& row : r.rows)
    if (std::find(splits.begin(), splits.end(), row.split) == splits.end()) splits.push_back(row.split);
  const std::string headline = r.meta.value("headline_mode", kFreeRunning);
  for (const auto& sp : splits) {
    const auto& sj = r.meta["splits"][sp];
    s << "## " << split_title(sp) << " test set: " << sj.value("test_ipus", 0) << " IPUs, "
      << sj.value("test_frames", 0) << " frames\n\n";
    if (sj.contains("ceiling") && !sj["ceiling"].value("available", true))
      s << "No ceiling on this split: " << sj["ceiling"].value("why_not", "") << "\n\n";
    md_reliance(s, r, sp);
    for (const char* mode : {kAsSay, kExpected, kDraws, kFreeRunning, kSampled, kTeacherForced})
      for (bool filtered : {false, true}) {
        if (std::none_of(r.rows.begin(), r.rows.end(), [&](const Row& row) { return row.mode == mode; }))
          continue;  // the optional modes only when asked for
        s << "### " << mode << ", " << (filtered ? "median-filtered (kernel 7)" : "raw") << "\n\n";
        std::vector<const Row*> rows;
        for (const auto& row : r.rows)
          if (row.split == sp && row.mode == mode && row.filtered == filtered) rows.push_back(&row);
        md_metric_tables(s, rows);
        if (mode == headline) md_headline_extras(s, r, rows, sp, mode, filtered);
        md_paired(s, r, sp, mode, filtered);
      }
  }
  return s.str();
}

void write_reports(const Report& r, const std::filesystem::path& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw FileError(dir, "cannot create the output folder: " + ec.message());
  write_file_atomic(dir / "eval.json", to_json(r).dump(2) + "\n");
  write_file_atomic(dir / "eval.csv", to_csv(r));
  write_file_atomic(dir / "eval.md", to_markdown(r));
}

}  // namespace upperface::eval
