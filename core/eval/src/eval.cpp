// Evaluation engine: predictions of every system on the test sets, pooled metrics, bootstrap
// intervals over IPUs, paired tests, and the JSON / CSV / Markdown reports.
#include "upperface/eval/eval.hpp"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <mutex>
#include <numeric>
#include <sstream>
#include <thread>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/model.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/lstm_model.hpp"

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
  std::unique_ptr<Model> transformer;
  std::unique_ptr<train::LstmModel> lstm;
};

void require_same(const std::filesystem::path& p, const char* key, double model, double corpus) {
  if (std::abs(model - corpus) > 1e-9 * std::max(1.0, std::abs(corpus))) {
    std::ostringstream s;
    s << "checkpoint " << key << " is " << model << " but the corpus was built with " << corpus;
    throw FileError(p, s.str());
  }
}

LoadedModel load_model(const ModelSpec& spec, const train::CorpusConfig& cc) {
  LoadedModel lm;
  lm.spec = spec;
  SafeTensors st = SafeTensors::read(spec.path);
  const auto it = st.metadata().find("config");
  if (it == st.metadata().end())
    throw FileError(spec.path, "no __metadata__.config: not an upperface checkpoint");
  nlohmann::json cfg;
  try {
    cfg = nlohmann::json::parse(it->second);
  } catch (const nlohmann::json::exception& e) {
    throw FileError(spec.path, std::string("__metadata__.config is not JSON: ") + e.what());
  }
  const std::string format = cfg.is_object() && cfg.contains("format") && cfg["format"].is_string()
                                 ? cfg["format"].get<std::string>()
                                 : std::string();
  int bins = 0, l = 0, e = 0;
  double fps = 0, au_max = 0, rot = 0;
  if (format == kModelFormat) {
    try {
      lm.transformer = std::make_unique<Model>(Model::from_safetensors(st));
    } catch (const FileError&) {
      throw;
    } catch (const Error& err) {
      throw FileError(spec.path, err.what());
    }
    lm.kind = "transformer";
    const auto& c = lm.transformer->config();
    bins = c.bins, l = c.f0_frames_per_word, e = c.text_dim, fps = c.fps, au_max = c.au_max,
    rot = c.rot_range_rad;
  } else if (format == "upperface-lstm") {
    lm.lstm = train::LstmModel::load(spec.path);
    lm.kind = "lstm";
    const auto& c = lm.lstm->cfg();
    bins = c.bins, l = c.f0_frames_per_word, e = c.text_dim, fps = c.fps, au_max = c.au_max,
    rot = c.rot_range_rad;
  } else {
    throw FileError(spec.path, "checkpoint format '" + format +
                                   "' is neither 'upperface-transformer' nor 'upperface-lstm'");
  }
  require_same(spec.path, "bins", bins, cc.bins);
  require_same(spec.path, "f0_frames_per_word", l, cc.f0_frames_per_word);
  require_same(spec.path, "text_dim", e, cc.text_dim);
  require_same(spec.path, "fps", fps, cc.fps);
  require_same(spec.path, "au_max", au_max, cc.au_max);
  require_same(spec.path, "rot_range_rad", rot, cc.rot_range_rad);
  return lm;
}

IpuInputs to_inputs(const IpuFeatures& f, int L, int E) {
  const int W = f.num_words();
  IpuInputs in;
  in.f0 = nn::RowMat::Zero(W, L);
  in.f0_mask = nn::RowMat::Zero(W, L);
  in.text = nn::RowMat::Zero(W, E);
  in.word_pos = Eigen::VectorXf::Zero(W);
  in.word_mask = Eigen::VectorXf::Ones(W);
  for (int w = 0; w < W; ++w) {
    for (int i = 0; i < L; ++i) in.f0(w, i) = f.f0[size_t(w * L + i)];
    for (int i = 0; i < f.f0_len[size_t(w)]; ++i) in.f0_mask(w, i) = 1.f;
    for (int i = 0; i < E; ++i) in.text(w, i) = f.text[size_t(w * E + i)];
    in.word_pos(w) = f.word_pos[size_t(w)];
  }
  in.frames = f.num_frames();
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

}  // namespace

Report run(const Options& opt, const Progress& progress) {
  if (opt.splits.empty()) throw UsageError("eval: no split to evaluate");
  for (const auto& s : opt.splits)
    if (s != "sd" && s != "si") throw UsageError("eval: unknown split '" + s + "' (sd or si)");
  if (opt.metric.median_kernel < 1 || opt.metric.median_kernel % 2 == 0)
    throw UsageError("eval: the median kernel must be odd and positive");
  if (opt.bootstrap < 10) throw UsageError("eval: --bootstrap needs at least 10 resamples");
  if (opt.batch < 1) throw UsageError("eval: batch must be positive");
  for (const auto& m : opt.models) {
    const bool ok = !m.name.empty() && std::all_of(m.name.begin(), m.name.end(), [](char ch) {
      return std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_' || ch == '.' || ch == '+';
    });
    if (!ok) throw UsageError("eval: model name '" + m.name + "' must be letters, digits and - _ . + only");
  }
  for (size_t i = 0; i < opt.models.size(); ++i)
    for (size_t j = 0; j < i; ++j)
      if (opt.models[i].name == opt.models[j].name)
        throw UsageError("eval: two models are named '" + opt.models[i].name + "'");

  const Corpus corpus = Corpus::open(opt.corpus);
  const auto& cc = corpus.config();
  const Units units{cc.au_max, cc.rot_range_rad};
  std::vector<LoadedModel> models;
  for (const auto& spec : opt.models) {
    if (spec.name == kTrainMean || spec.name == kOtherIpu)
      throw UsageError("eval: model name '" + spec.name + "' is reserved for a reference");
    models.push_back(load_model(spec, cc));
  }

  // Every IPU of the corpus, for the other-IPU pairing; plot ids resolved up front.
  std::vector<IpuRef> all;
  for (int r = 0; r < int(corpus.recordings().size()); ++r)
    for (int i = 0; i < int(corpus.recordings()[size_t(r)].ipus.size()); ++i) all.push_back({r, i});
  for (const auto& id : opt.plot_ipus) {
    bool found = false;
    for (const auto& r : all) found = found || ipu_id(corpus, r) == id;
    if (!found)
      throw UsageError("eval: --plot-ipus '" + id + "' is not an IPU of the corpus (RECORDING:INDEX)");
  }

  Report rep;
  rep.synthetic = corpus.synthetic();
  nlohmann::json& meta = rep.meta;
  meta["corpus"] = opt.corpus.string();
  meta["synthetic"] = rep.synthetic;
  meta["seed"] = opt.seed;
  meta["fps"] = cc.fps;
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
  meta["models"] = nlohmann::json::array();
  for (const auto& m : models)
    meta["models"].push_back({{"name", m.spec.name}, {"path", m.spec.path.string()}, {"kind", m.kind}});
  meta["splits"] = nlohmann::json::object();

  const bool sampled = opt.sample_temperature > 0;
  if (opt.sample_temperature < 0 || !(opt.sample_top_p > 0 && opt.sample_top_p <= 1))
    throw UsageError("eval: the sampling temperature must be >= 0 and top-p in (0, 1]");
  std::vector<const char*> modes{kTeacherForced, kFreeRunning};
  if (sampled) {
    modes.push_back(kSampled);
    meta["modes"][kSampled] = "the model's own tokens fed, drawn at temperature " +
                              std::to_string(opt.sample_temperature) + ", top-p " +
                              std::to_string(opt.sample_top_p) + " (seed " + std::to_string(opt.seed) +
                              " and the IPU's index fix every draw)";
    meta["sample"] = {{"temperature", opt.sample_temperature}, {"top_p", opt.sample_top_p}};
  }
  DecodeOptions sample_opt;
  sample_opt.sample = true, sample_opt.temperature = opt.sample_temperature,
  sample_opt.top_p = opt.sample_top_p;
  sample_opt.seed = opt.seed;
  // Progress units: one per IPU per model pass.
  long total = 0, done = 0;
  for (const auto& s : opt.splits) {
    const long n = long(corpus.split(s).test.size());
    for (const auto& m : models) total += n * ((m.kind == "transformer" ? 2 : 1) + (sampled ? 1 : 0));
  }
  auto check_stop = [&] {
    if (progress.stop_requested()) throw Interrupted{};
  };

  for (size_t split_no = 0; split_no < opt.splits.size(); ++split_no) {
    const std::string& sname = opt.splits[split_no];
    const train::Split& split = corpus.split(sname);
    const auto& test = split.test;
    nlohmann::json sj = {{"test_ipus", test.size()}, {"train_ipus", split.train.size()}};
    if (!split.test_speakers.empty()) sj["test_speakers"] = split.test_speakers;
    long frames = 0;
    for (const auto& r : test) frames += corpus.ipu(r).num_frames();
    sj["test_frames"] = frames;
    if (test.empty()) {
      sj["note"] = "empty test set: nothing evaluated";
      meta["splits"][sname] = sj;
      continue;
    }
    std::vector<Curves9> gt;
    for (const auto& r : test) gt.push_back(gt_raw(corpus.ipu(r), units));

    std::vector<SystemPreds> systems;
    double marginal = kNaN;  // the training-histogram loss: the same for every transformer of the split
    for (const auto& m : models) {
      SystemPreds tf{m.spec.name, m.kind, kTeacherForced, {}}, fr{m.spec.name, m.kind, kFreeRunning, {}};
      SystemPreds sm{m.spec.name, m.kind, kSampled, {}};
      if (m.transformer) {
        const Model& model = *m.transformer;
        const auto& mc = model.config();
        // Batches run on opt.threads workers; every result goes to its IPU's slot and the sums are
        // taken in IPU order afterwards, so the numbers do not depend on the threads.
        const size_t n = test.size(), nb = (n + size_t(opt.batch) - 1) / size_t(opt.batch);
        tf.pred.resize(n), fr.pred.resize(n);
        if (sampled) sm.pred.resize(n);
        std::vector<std::array<double, 4>> ce(n);  // as given, text zeroed, F0 zeroed, BOS inputs
        std::vector<double> spread(n, kNaN);
        std::atomic<size_t> next{0};
        std::atomic<bool> failed{false};
        std::mutex mu;  // progress and the first error
        std::exception_ptr error;
        auto run_batch = [&](size_t b, size_t e) {
          std::vector<IpuInputs> ins;
          for (size_t i = b; i < e; ++i) {
            const auto& f = corpus.ipu(test[i]);
            ins.push_back(to_inputs(f, cc.f0_frames_per_word, cc.text_dim));
            try {
              ins.back().check(mc);
            } catch (const Error& err) {
              throw FileError(m.spec.path, "IPU " + ipu_id(corpus, test[i]) + ": " + err.what());
            }
          }
          // Teacher-forced: BOS then the ground-truth tokens shifted right; argmax per frame.
          for (size_t i = b; i < e; ++i) {
            const auto& f = corpus.ipu(test[i]);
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
                cross_entropy_sum(forward_logits(model, no_text, forward_memory(model, no_text), tin),
                                  f.targets),
                cross_entropy_sum(forward_logits(model, no_f0, forward_memory(model, no_f0), tin), f.targets),
                cross_entropy_sum(forward_logits(model, in, mem, bos), f.targets)};
            if (in.words() >= 2) spread[i] = memory_spread(mem);
            Tokens tok(kNumChannels, T);
            for (int c = 0; c < kNumChannels; ++c)
              for (int t = 0; t < T; ++t) tok(c, t) = argmax(logits.row(c * T + t).data(), mc.bins);
            tf.pred[i] = tokens_to_raw(tok, mc.bins, units);
          }
          std::vector<const IpuInputs*> ptrs;
          for (const auto& in : ins) ptrs.push_back(&in);
          const auto toks = decode_batch(model, ptrs, DecodeOptions{});
          for (size_t i = b; i < e; ++i) fr.pred[i] = tokens_to_raw(toks[i - b], mc.bins, units);
          if (sampled) {
            std::vector<uint64_t> streams;
            for (size_t i = b; i < e; ++i) streams.push_back(sample_stream(split_no, i));
            const auto st = decode_batch(model, ptrs, sample_opt, streams);
            for (size_t i = b; i < e; ++i) sm.pred[i] = tokens_to_raw(st[i - b], mc.bins, units);
          }
        };
        auto worker = [&] {
          for (size_t k; !failed && (k = next++) < nb;) {
            try {
              const size_t b = k * size_t(opt.batch), e = std::min(n, b + size_t(opt.batch));
              run_batch(b, e);
              const std::lock_guard<std::mutex> lock(mu);
              done += long(e - b) * (sampled ? 3 : 2);
              progress(done, total, m.spec.name);
              if (progress.stop_requested()) throw Interrupted{};
            } catch (...) {
              const std::lock_guard<std::mutex> lock(mu);
              if (!error) error = std::current_exception();
              failed = true;
            }
          }
        };
        check_stop();
        std::vector<std::thread> pool;
        for (int t = 1; t < std::min<int>(opt.threads, int(nb)); ++t) pool.emplace_back(worker);
        worker();
        for (auto& th : pool) th.join();
        if (error) std::rethrow_exception(error);
        Reliance rel;
        rel.split = sname, rel.system = m.spec.name, rel.ipus = long(n);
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
        if (std::isnan(marginal)) marginal = marginal_cross_entropy(corpus, split, cc.bins);
        rel.marginal = marginal;
        rep.reliance.push_back(rel);
      } else {
        auto& lstm = *m.lstm;
        const int V = lstm.cfg().bins;
        for (size_t b = 0; b < test.size(); b += size_t(opt.batch)) {
          check_stop();
          const size_t e = std::min(test.size(), b + size_t(opt.batch));
          const std::vector<IpuRef> refs(test.begin() + long(b), test.begin() + long(e));
          for (const auto& r : refs)
            if (corpus.ipu(r).num_words() > lstm.cfg().max_words ||
                corpus.ipu(r).num_frames() > lstm.cfg().max_frames)
              throw FileError(m.spec.path,
                              "IPU " + ipu_id(corpus, r) + " exceeds the model's max_words/max_frames");
          const train::Batch batch = corpus.make_batch(refs);
          const std::vector<float> lg = lstm.logits(batch);  // [B,C,T,V]
          for (int bi = 0; bi < batch.B; ++bi) {
            const int T = batch.frames(bi);
            Tokens tok(kNumChannels, T);
            for (int c = 0; c < kNumChannels; ++c)
              for (int t = 0; t < T; ++t)
                tok(c, t) =
                    argmax(&lg[((size_t(bi) * size_t(batch.C) + size_t(c)) * size_t(batch.T) + size_t(t)) *
                               size_t(V)],
                           V);
            tf.pred.push_back(tokens_to_raw(tok, V, units));
            if (sampled) {  // this IPU's logits without the batch's padding: [C,T,V]
              std::vector<float> own(size_t(kNumChannels) * size_t(T) * size_t(V));
              for (int c = 0; c < kNumChannels; ++c)
                std::copy_n(&lg[((size_t(bi) * size_t(batch.C) + size_t(c)) * size_t(batch.T)) * size_t(V)],
                            size_t(T) * size_t(V), &own[size_t(c) * size_t(T) * size_t(V)]);
              const Tokens st =
                  choose_tokens(own.data(), T, V, sample_opt, sample_stream(split_no, b + size_t(bi)));
              sm.pred.push_back(tokens_to_raw(st, V, units));
            }
          }
          done += long(e - b) * (sampled ? 2 : 1);
          progress(done, total, m.spec.name);
        }
        fr.pred = tf.pred;
      }
      systems.push_back(std::move(tf));
      systems.push_back(std::move(fr));
      if (sampled) systems.push_back(std::move(sm));
    }

    // References.
    {
      std::array<double, kNumChannels> mean{};
      long n = 0;
      for (const auto& r : split.train) {
        const auto& f = corpus.ipu(r);
        for (int t = 0; t < f.num_frames(); ++t)
          for (int c = 0; c < kNumChannels; ++c) mean[size_t(c)] += f.values[size_t(t * kNumChannels + c)];
        n += f.num_frames();
      }
      if (n == 0)
        throw Error("eval: split '" + sname + "' has no training frames for the train-mean reference");
      nlohmann::json mj = nlohmann::json::object();
      SystemPreds mp{kTrainMean, "reference", kTeacherForced, {}};
      for (size_t i = 0; i < test.size(); ++i) {
        Curves9 p;
        for (int c = 0; c < kNumChannels; ++c)
          p[size_t(c)].assign(gt[i][size_t(c)].size(), units.raw(c, mean[size_t(c)] / double(n)));
        mp.pred.push_back(std::move(p));
      }
      for (int c = 0; c < kNumChannels; ++c)
        mj[std::string(name(channel_at(c)))] = units.raw(c, mean[size_t(c)] / double(n));
      sj["train_mean_raw"] = mj;
      for (size_t k = 1; k < modes.size(); ++k) {
        SystemPreds copy = mp;
        copy.mode = modes[k];
        systems.push_back(std::move(copy));
      }
      systems.push_back(std::move(mp));

      SystemPreds op{kOtherIpu, "reference", kTeacherForced, {}};
      nlohmann::json pairing = nlohmann::json::object();
      for (size_t i = 0; i < test.size(); ++i) {
        std::string chosen;
        op.pred.push_back(
            other_ipu(corpus, all, test[i], int(gt[i][0].size()), opt.seed, split_no, i, units, &chosen));
        pairing[ipu_id(corpus, test[i])] = chosen;
      }
      sj["other_ipu_pairing"] = pairing;
      for (size_t k = 1; k < modes.size(); ++k) {
        SystemPreds copy = op;
        copy.mode = modes[k];
        systems.push_back(std::move(copy));
      }
      systems.push_back(std::move(op));
    }
    meta["splits"][sname] = sj;

    // Metrics, intervals and paired tests, raw and filtered.
    for (bool filtered : {false, true}) {
      std::map<std::string, std::vector<double>> per_ipu;  // "system/mode" -> per-IPU mean rmse_norm
      for (const auto& s : systems) {
        const auto acc = accumulate(s.pred, gt, filtered, opt.metric);
        Row row;
        row.split = sname, row.system = s.system, row.kind = s.kind, row.mode = s.mode,
        row.filtered = filtered;
        row.ipus = long(test.size());
        metrics::Accumulator pooled[kNumChannels];
        for (const auto& a : acc)
          for (int c = 0; c < kNumChannels; ++c) pooled[c] += a[size_t(c)];
        double sum = 0;
        for (int c = 0; c < kNumChannels; ++c) {
          row.ch[size_t(c)] = metrics::finish(pooled[c], units.per_norm(c), is_au(channel_at(c)));
          sum += row.ch[size_t(c)].rmse_norm;
          row.rmse_norm_ci[size_t(c)] =
              bootstrap_metric(acc, c, units.per_norm(c), false, opt.bootstrap, opt.seed);
          row.pcc_ci[size_t(c)] = bootstrap_metric(acc, c, units.per_norm(c), true, opt.bootstrap, opt.seed);
        }
        row.mean_rmse_norm = sum / kNumChannels;
        rep.rows.push_back(row);
        std::vector<double> v;
        for (const auto& a : acc) {
          double m = 0;
          for (int c = 0; c < kNumChannels; ++c)
            m += metrics::finish(a[size_t(c)], units.per_norm(c), false).rmse_norm;
          v.push_back(m / kNumChannels);
        }
        per_ipu[s.system + "/" + s.mode] = std::move(v);
      }
      for (const char* mode : modes) {
        std::vector<std::string> names;
        for (const auto& s : systems)
          if (s.mode == mode) names.push_back(s.system);
        for (size_t a = 0; a < names.size(); ++a)
          for (size_t b = a + 1; b < names.size(); ++b) {
            Paired p;
            p.split = sname, p.mode = mode, p.a = names[a], p.b = names[b], p.filtered = filtered;
            const auto& x = per_ipu[names[a] + "/" + mode];
            const auto& y = per_ipu[names[b] + "/" + mode];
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
            rep.paired.push_back(p);
          }
      }
    }

    // Curves of the IPUs to plot.
    for (const auto& id : opt.plot_ipus)
      for (size_t i = 0; i < test.size(); ++i)
        if (ipu_id(corpus, test[i]) == id) {
          IpuCurves ic;
          ic.id = id, ic.split = sname, ic.gt = gt[i];
          for (const auto& s : systems) ic.pred[s.system + "/" + s.mode] = s.pred[i];
          rep.curves.push_back(std::move(ic));
        }
  }
  progress(total, total, "done");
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
    for (int c = 0; c < kNumChannels; ++c) {
      const auto& m = row.ch[size_t(c)];
      nlohmann::json cj = {
          {"frames", m.frames},
          {"rmse_norm", num(m.rmse_norm)},
          {"rmse_norm_ci", {num(row.rmse_norm_ci[size_t(c)].lo), num(row.rmse_norm_ci[size_t(c)].hi)}},
          {"rmse_raw", num(m.rmse_raw)},
          {"pcc", num(m.pcc)},
          {"pcc_ci", {num(row.pcc_ci[size_t(c)].lo), num(row.pcc_ci[size_t(c)].hi)}}};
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
       "pcc_hi,ahr,nahr,precision,recall,f1,ground_truth\n";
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
        << ',' << csv_num(m.f1) << ',' << gt << '\n';
    }
  return s.str();
}

std::string to_markdown(const Report& r) {
  std::ostringstream s;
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
  std::vector<std::string> splits;
  for (const auto& row : r.rows)
    if (std::find(splits.begin(), splits.end(), row.split) == splits.end()) splits.push_back(row.split);
  for (const auto& sp : splits) {
    const auto& sj = r.meta["splits"][sp];
    s << "## " << (sp == "sd" ? "SD (speaker-dependent)" : "SI (speaker-independent)")
      << " test set: " << sj.value("test_ipus", 0) << " IPUs, " << sj.value("test_frames", 0)
      << " frames\n\n";
    bool any_rel = false;
    for (const auto& x : r.reliance) any_rel |= x.split == sp;
    if (any_rel) {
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
    for (const char* mode : {kFreeRunning, kSampled, kTeacherForced})
      for (bool filtered : {false, true}) {
        if (std::none_of(r.rows.begin(), r.rows.end(), [&](const Row& row) { return row.mode == mode; }))
          continue;  // kSampled only when asked for
        s << "### " << mode << ", " << (filtered ? "median-filtered (kernel 7)" : "raw") << "\n\n";
        std::vector<const Row*> rows;
        for (const auto& row : r.rows)
          if (row.split == sp && row.mode == mode && row.filtered == filtered) rows.push_back(&row);
        struct Col {
          const char* title;
          bool au_only;
          int prec;
        };
        for (const Col col :
             {Col{"RMSE (normalised)", false, 3}, Col{"PCC", false, 3}, Col{"AHR (%)", true, 1},
              Col{"NAHR (%)", true, 1}, Col{"F1 of activation", true, 3}}) {
          const std::string t = col.title;
          const int nch = col.au_only ? kNumAUs : kNumChannels;
          s << "**" << t << "**\n\n| model |";
          for (int c = 0; c < nch; ++c) s << ' ' << name(channel_at(c)) << " |";
          if (t.rfind("RMSE", 0) == 0) s << " mean |";
          s << "\n|---|";
          for (int c = 0; c < nch; ++c) s << "---|";
          if (t.rfind("RMSE", 0) == 0) s << "---|";
          s << '\n';
          for (const Row* row : rows) {
            s << "| " << row->system << " |";
            for (int c = 0; c < nch; ++c) {
              const auto& m = row->ch[size_t(c)];
              if (t.rfind("RMSE", 0) == 0)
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
            if (t.rfind("RMSE", 0) == 0) s << ' ' << fmt(row->mean_rmse_norm, 3) << " |";
            s << '\n';
          }
          s << '\n';
        }
        s << "**Paired tests** (per-IPU normalised RMSE averaged over the 9 channels; difference a - b, "
             "negative: a "
             "is closer to the ground truth)\n\n| a | b | mean diff [95 % CI] | paired t p | Wilcoxon p "
             "|\n|---|---|---|---|---|\n";
        for (const auto& p : r.paired)
          if (p.split == sp && p.mode == mode && p.filtered == filtered)
            s << "| " << p.a << " | " << p.b << " | " << fmt(p.t.mean_diff, 4) << " [" << fmt(p.t.lo, 4)
              << ", " << fmt(p.t.hi, 4) << "] | " << fmt(p.t.p, 4) << " | " << fmt(p.wilcoxon.p, 4) << " |\n";
        s << '\n';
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
