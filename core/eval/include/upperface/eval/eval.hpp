// Evaluation of checkpoints on a corpus's SD / SI test sets or all its IPUs (MODEL.md, "Evaluation"):
// every model teacher-forced and free-running (greedy, sampled, the expectation, the mean of draws,
// and as `say` decodes it), the same models with their inputs dropped, the references (training
// mean, another IPU, and on a synthetic corpus that keeps its sources the generator's ceiling), raw
// and median-filtered metrics with bootstrap intervals over IPUs, paired tests between systems;
// reports as JSON, CSV and Markdown.
//
//   upperface::eval::Options opt;
//   opt.corpus = "corpus/";
//   opt.models = {{"transformer", "m.safetensors"}, {"lstm", "lstm.safetensors"}};
//   opt.as_say = true, opt.drop_inputs = true, opt.ceiling_draws = 6;   // the headline rows
//   auto report = upperface::eval::run(opt, progress);
//   upperface::eval::write_reports(report, "eval/");   // eval.json, eval.csv, eval.md
#pragma once
#include <array>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/base/comm.hpp"
#include "upperface/base/progress.hpp"
#include "upperface/base/stats.hpp"
#include "upperface/eval/metrics.hpp"

namespace upperface::eval {

struct ModelSpec {
  std::string name;
  std::filesystem::path path;  // a checkpoint: format "upperface-transformer" or "upperface-lstm"
};

struct Options {
  std::filesystem::path corpus;
  std::vector<ModelSpec> models;
  std::vector<std::string> splits{"sd", "si"};  // "all": every IPU of the corpus (a check corpus)
  uint64_t seed = 1;                            // bootstrap resamples and the "other IPU" pairing
  metrics::Options metric;
  int bootstrap = 1000;                // resamples of the 95 % intervals
  int batch = 16;                      // IPUs decoded together
  int threads = 2;                     // transformer batches run in parallel (results do not depend on it)
  std::vector<std::string> plot_ipus;  // "RECORDING:INDEX"; their curves are kept in the report
  // A third mode, kSampled, when temperature > 0: every model free-running with tokens drawn at this
  // temperature and nucleus mass (the transformer's sampler; the LSTM samples each frame's logits);
  // draws depend on `seed` and the IPU's index in the test set only, so runs repeat exactly.
  float sample_temperature = 0.f;
  float sample_top_p = 1.f;
  // Free-running decodings as users get them, each a mode of its own (off by default):
  // kExpected: the expectation of the model's per-frame distribution over bins, the greedy tokens fed
  // back (UtteranceOptions::expected); kDraws when draws > 0: the mean of `draws` sampled decodes with
  // seeds seed .. seed+draws-1, at sample_temperature (1 when that is 0) and sample_top_p; kAsSay:
  // each model's demo_predict_options(Predictor) decoding, what `say` shows. In these modes IPU i of a
  // recording uses random stream i, as predict does for that recording.
  bool expected = false;
  int draws = 0;
  bool as_say = false;
  // Every model again with its inputs dropped as PredictOptions::drop_speech / drop_text drop them
  // (F0 values zeroed with the masks kept; word embeddings zeroed): systems "NAME:no-inputs",
  // "NAME:no-text", "NAME:no-speech", in the headline mode only (headline_mode()).
  bool drop_inputs = false;
  // > 0: the ceiling reference with this many generator re-draws (ceiling.hpp), and beside it the
  // population ceiling (the same number of draws by speakers drawn from the generator's population,
  // the best a model not told the gesture speaker can do), when the corpus is
  // synthetic and keeps its sources; otherwise the report says why there is none.
  int ceiling_draws = 0;
};

// The mode the dropped-input rows, the share of the ceiling and the "inputs matter" differences are
// reported in: kAsSay when asked for, else kDraws, kExpected, kFreeRunning in that order.
const char* headline_mode(const Options& opt);

// Names of the two references (systems that are not models).
inline constexpr const char* kTrainMean = "train-mean";
inline constexpr const char* kOtherIpu = "other-ipu";
inline constexpr const char* kTeacherForced = "teacher-forced";
inline constexpr const char* kFreeRunning = "free-running";
inline constexpr const char* kSampled = "sampled";    // free-running with sampled tokens (Options::sample)
inline constexpr const char* kExpected = "expected";  // Options::expected
inline constexpr const char* kDraws = "draws";        // Options::draws
inline constexpr const char* kAsSay = "as-say";       // Options::as_say
inline constexpr const char* kCeiling = "ceiling";    // the reference of Options::ceiling_draws
inline constexpr const char* kPopulationCeiling = "ceiling-population";  // ceiling.hpp, same draws
// Suffixes of the dropped-input systems (Options::drop_inputs): "NAME" + one of these.
inline constexpr const char* kDropSuffixes[3] = {":no-inputs", ":no-text", ":no-speech"};

inline std::array<double, kNumChannels> nan_channels() {
  std::array<double, kNumChannels> a;
  a.fill(std::numeric_limits<double>::quiet_NaN());
  return a;
}

// One system's metrics on one split, one mode (teacher-forced / free-running), one filter.
struct Row {
  std::string split, system, kind;  // kind: "transformer", "lstm", "reference"
  std::string mode;                 // kTeacherForced or kFreeRunning
  bool filtered = false;            // median filter (kernel Options::metric.median_kernel) applied
  long ipus = 0;
  std::array<metrics::ChannelMetrics, kNumChannels> ch;
  std::array<stats::BootstrapCI, kNumChannels> rmse_norm_ci, pcc_ci;  // NaN bounds when undefined
  double mean_rmse_norm = 0;                                          // mean over the 9 channels of rmse_norm
  // pcc / the ceiling's pcc on the same split, mode and filter; NaN without a ceiling.
  std::array<double, kNumChannels> pcc_share_ceiling = nan_channels();
  // pcc / the population ceiling's pcc, likewise.
  std::array<double, kNumChannels> pcc_share_population = nan_channels();
  std::string dropped;  // for a dropped-input system: "no-inputs", "no-text" or "no-speech"; else empty
  std::string model;    // for a dropped-input system: the model it is; else the system itself
};

// Paired comparison of two systems over the same IPUs: per-IPU normalised RMSE averaged over the
// nine channels, a - b.
struct Paired {
  std::string split, mode, a, b;
  bool filtered = false;
  long n = 0;
  stats::TTest t;
  stats::SignedRank wilcoxon;
};

// Raw-unit curves of one IPU kept for plotting: [channel][frame].
using Curves9 = std::array<std::vector<double>, kNumChannels>;
struct IpuCurves {
  std::string id, split;
  Curves9 gt;
  std::map<std::string, Curves9> pred;  // key "SYSTEM/MODE"
};

// What a transformer uses, measured teacher-forced on a split's test IPUs: the mean cross-entropy
// (nats per channel and real frame) with the inputs as they are, with the word embeddings zeroed,
// with the F0 zeroed, and with every previous-frame token replaced by BOS (speech and text alone);
// `marginal` is the cross-entropy of each channel's training-token histogram (add-one), which a model
// that ignores every input can reach. memory_spread: mean over IPUs of >= 2 words of the spread of
// the CMAM output M across words (RMS deviation from the IPU's mean row / RMS of M); near 0 means M is
// the same for every word, so no decoder can tell words apart.
struct Reliance {
  std::string split, system;
  long ipus = 0;
  double nll = 0, nll_no_text = 0, nll_no_speech = 0, nll_bos_inputs = 0, marginal = 0, memory_spread = 0;
};

// "Inputs matter": a model's PCC minus its PCC with inputs dropped, per channel, in the headline mode.
struct InputsMatter {
  std::string split, mode, model, dropped;  // dropped: "no-inputs", "no-text", "no-speech"
  bool filtered = false;
  std::array<double, kNumChannels> pcc_diff = nan_channels();
  double mean_rmse_norm_diff = 0;  // model minus dropped (negative: the inputs bring it closer)
};

struct Report {
  nlohmann::json meta;  // corpus, synthetic, seed, options, models, splits' sizes, pairing rule, ceiling
  std::vector<Row> rows;
  std::vector<InputsMatter> inputs_matter;
  std::vector<Paired> paired;
  std::vector<Reliance> reliance;  // per transformer and split
  std::vector<IpuCurves> curves;   // for Options::plot_ipus found in a test set
  bool synthetic = false;
};

// Runs everything. Throws FileError for an unreadable corpus or checkpoint, Error when a
// checkpoint's config disagrees with the corpus (bins, fps, F0 frames per word, text_dim),
// UsageError for an unknown split or a --plot-ipus id not in the corpus, Interrupted on stop.
// Under MPI (`comm` of several ranks) every pass shares its batches (and the ceiling its
// recordings) between the ranks, contiguous shares in rank order, and every rank gathers every
// result: each rank returns the Report one process returns.
Report run(const Options& opt, const Progress& progress = {}, const Comm& comm = single_process());

nlohmann::json to_json(const Report& r);
std::string to_csv(const Report& r);
std::string to_markdown(const Report& r);
// eval.json, eval.csv, eval.md in `dir` (created), each written atomically.
void write_reports(const Report& r, const std::filesystem::path& dir);

}  // namespace upperface::eval
