// `upperface bench --only model`: inference speed and memory of the default-sized model on synthetic
// IPUs with random weights, against the re-run-the-prefix decoding baseline measured in the same run.
#include <sys/resource.h>
#include <time.h>
#include <unistd.h>

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <string>

#include "bench.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/model/utterance.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/packed.hpp"

namespace upperface::cli {

namespace {
using clk = std::chrono::steady_clock;

// A synthetic IPU: `words` words spread over `frames` frames, smooth F0 and random text vectors.
IpuInputs synthetic_ipu(const ModelConfig& cfg, int words, int frames, std::mt19937& rng) {
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::normal_distribution<float> nd(0.f, 1.f);
  IpuInputs in;
  const int L = cfg.f0_frames_per_word;
  in.frames = frames;
  in.f0 = nn::RowMat::Zero(words, L);
  in.f0_mask = nn::RowMat::Zero(words, L);
  in.text.resize(words, cfg.text_dim);
  in.word_pos.resize(words);
  in.word_mask = Eigen::VectorXf::Ones(words);
  for (int w = 0; w < words; ++w) in.word_pos(w) = float(frames) * (float(w) + 0.3f * u(rng)) / float(words);
  for (int w = 0; w < words; ++w) {
    const float end = w + 1 < words ? in.word_pos(w + 1) : float(frames);
    const double dur_s = (end - in.word_pos(w)) / cfg.fps;
    const int n = std::clamp(int(dur_s / cfg.f0_hop_s), 1, L);
    for (int i = 0; i < n; ++i) {
      in.f0(w, i) = 0.2f + 0.05f * std::sin(0.05f * float(i + 40 * w)) + 0.01f * nd(rng);
      in.f0_mask(w, i) = 1.f;
    }
    for (int e = 0; e < cfg.text_dim; ++e) in.text(w, e) = nd(rng);
  }
  return in;
}

Tokens random_tokens(const ModelConfig& cfg, int frames, std::mt19937& rng) {
  std::uniform_int_distribution<int> ud(0, cfg.bins - 1);
  Tokens t(kNumChannels, frames);
  for (int c = 0; c < kNumChannels; ++c) {
    t(c, 0) = cfg.bos();
    for (int f = 1; f < frames; ++f) t(c, f) = ud(rng);
  }
  return t;
}

double thread_cpu_ms() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return double(t.tv_sec) * 1e3 + double(t.tv_nsec) / 1e6;
}
double process_cpu_ms() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) * 1e3 +
         double(u.ru_utime.tv_usec + u.ru_stime.tv_usec) / 1e3;
}

// Best of `reps` (the least disturbed run on a shared machine): wall-clock ms, and CPU ms of this
// thread (single-threaded work) or of the process (multi-threaded work).
struct Timing {
  double wall_ms = 1e300, cpu_ms = 1e300;
};
template <class F>
Timing best_of(int reps, bool process_cpu, F&& f) {
  Timing best;
  for (int r = 0; r < reps; ++r) {
    const double c0 = process_cpu ? process_cpu_ms() : thread_cpu_ms();
    const auto t0 = clk::now();
    f();
    const double wall = std::chrono::duration<double, std::milli>(clk::now() - t0).count();
    const double cpu = (process_cpu ? process_cpu_ms() : thread_cpu_ms()) - c0;
    best.wall_ms = std::min(best.wall_ms, wall);
    best.cpu_ms = std::min(best.cpu_ms, cpu);
  }
  return best;
}

double loadavg1() {
  std::ifstream f("/proc/loadavg");
  double l = -1;
  f >> l;
  return l;
}

long status_kb(const char* key) {  // a VmXXX line of /proc/self/status, in kB (-1 when unavailable)
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind(key, 0) == 0) return std::stol(line.substr(std::string(key).size()));
  return -1;
}

// IPUs of an utterance of `seconds`: IPUs of 3.5..5.2 s with 0.3..0.8 s pauses, ~3 words per second.
std::vector<PlacedIpu> synthetic_utterance(const ModelConfig& cfg, double seconds, std::mt19937& rng,
                                           long& total_frames) {
  std::uniform_real_distribution<double> len(3.5, 5.15), gap(0.3, 0.8);
  std::vector<PlacedIpu> out;
  double t = 0.4;
  while (true) {
    const double l = len(rng);
    if (t + l > seconds) break;
    const int frames = std::min(cfg.max_frames, int(std::lround(l * cfg.fps)));
    const int words = std::clamp(int(std::lround(l * 3.1)), 1, cfg.max_words);
    out.push_back({synthetic_ipu(cfg, words, frames, rng), std::lround(t * cfg.fps)});
    t += l + gap(rng);
  }
  total_frames = std::lround(seconds * cfg.fps);
  return out;
}

void run_model_bench(const BenchOptions& opt, nlohmann::json& out) {
  Eigen::setNbThreads(1);  // parallelism is over IPUs, never inside one
  ModelConfig cfg;         // the default (paper-sized) model
  // Random weights stored as F16 (what `checkpoint convert --dtype F16` writes) and loaded back, so
  // that decoding reads them as a loaded F16 checkpoint does: packed in F16, widened in registers.
  // The F32 model of the same seed is timed beside it.
  const Model model32 = Model::random(cfg, 1);
  const auto tmp = std::filesystem::temp_directory_path() /
                   ("upperface-bench-model-" + std::to_string(::getpid()) + ".safetensors");
  model32.save(tmp, DType::F16);
  std::optional<Predictor> loaded;
  try {
    loaded.emplace(Model::load(tmp));
  } catch (...) {
    std::filesystem::remove(tmp);
    throw;
  }
  std::filesystem::remove(tmp);
  const Predictor& predictor = *loaded;           // utterances go through the prediction entry point
  const Model& model = *predictor.transformer();  // one IPU's forward and decode: the model layer
  std::mt19937 rng(7);
  const int reps = opt.quick ? 2 : 9;

  // Memory first, while the heap is fresh: peak RSS of decoding a 10-minute utterance beyond the
  // weights (VmHWM reset through /proc/self/clear_refs, so the weights' loading does not count).
  {
    long frames = 0;
    std::mt19937 r10(11);
    const double seconds = opt.quick ? 120.0 : 600.0;
    { std::ofstream("/proc/self/clear_refs") << "5"; }
    const long rss0 = status_kb("VmRSS:");
    const auto t0 = clk::now();
    auto ipus = synthetic_utterance(cfg, seconds, r10, frames);
    UtteranceOptions uo;
    uo.threads = opt.threads;
    const Curves c = decode_utterance(predictor, ipus, frames, uo);
    const double s = std::chrono::duration<double>(clk::now() - t0).count();
    const long hwm = status_kb("VmHWM:");
    out["model_long_utterance_s"] = seconds;
    out["model_long_utterance_ipus"] = ipus.size();
    out["model_long_utterance_decode_s"] = s;
    out["model_long_utterance_peak_rss_beyond_weights_mb"] =
        (rss0 >= 0 && hwm >= 0) ? double(hwm - rss0) / 1024.0 : -1.0;
    out["model_weights_mb"] = double(model.params().size() * sizeof(float)) / (1024.0 * 1024.0);
    std::fprintf(
        stderr,
        "  %.0f s utterance (%zu IPUs, synthetic): %.2f s to decode, peak RSS +%.1f MB beyond weights\n",
        seconds, ipus.size(), s, double(hwm - rss0) / 1024.0);
    if (c.frames() != frames) out["model_long_utterance_error"] = "wrong frame count";
  }

  const int W = 16, T = 124;
  const IpuInputs ipu = synthetic_ipu(cfg, W, T, rng);
  const Tokens tok = random_tokens(cfg, T, rng);
  const Timing fwd = best_of(reps, false, [&] {
    const nn::RowMat M = forward_memory(model, ipu);
    volatile float sink = forward_logits(model, ipu, M, tok)(0, 0);
    (void)sink;
  });
  const Timing mem = best_of(reps, false, [&] {
    volatile float s = forward_memory(model, ipu)(0, 0);
    (void)s;
  });
  DecodeOptions greedy;
  const Timing dec = best_of(reps, false, [&] {
    volatile int s = decode(model, ipu, greedy)(0, 0);
    (void)s;
  });
  const Timing dec32 = best_of(reps, false, [&] {
    volatile int s = decode(model32, ipu, greedy)(0, 0);
    (void)s;
  });
  // A lockstep batch of 8 IPUs on this one thread, against 8 single decodes: the weight reuse.
  const std::vector<const IpuInputs*> eight(8, &ipu);
  const Timing dec8 = best_of(opt.quick ? 1 : 3, false, [&] {
    volatile int s = decode_batch(model, eight, greedy)[7](0, 0);
    (void)s;
  });
  // The same two without running ahead (every channel one row a step): what the batch's shared weight
  // reads buy when a single IPU does not share them across its own steps.
  DecodeOptions step1;
  step1.run_ahead = 0;
  const Timing dec1 = best_of(reps, false, [&] {
    volatile int s = decode(model, ipu, step1)(0, 0);
    (void)s;
  });
  const Timing dec8_1 = best_of(opt.quick ? 1 : 3, false, [&] {
    volatile int s = decode_batch(model, eight, step1)[7](0, 0);
    (void)s;
  });
  DecodeOptions samp{true, 1.0f, 0.9f, 5};
  const Timing dec_s = best_of(reps, false, [&] {
    volatile int s = decode(model, ipu, samp)(0, 0);
    (void)s;
  });
  const Timing naive = best_of(1, false, [&] {
    volatile int s = decode_naive(model, ipu, greedy)(0, 0);
    (void)s;
  });
  out["model_params"] = model.params().size();
  out["model_ipu"] =
      "synthetic inputs: 16 words, 124 frames; random weights stored as F16; default config; 1 thread";
  out["model_kernels"] = nn::kernels_use_avx512() ? "avx512"
                         : nn::kernels_use_avx2() ? "avx2+fma"
                                                  : "portable";
  out["forward_ipu_ms"] = fwd.wall_ms;
  out["forward_ipu_cpu_ms"] = fwd.cpu_ms;
  out["memory_ipu_ms"] = mem.wall_ms;
  out["model_weights_dtype"] = model.decode_dtype();
  out["model_kv_cache_dtype"] = model.decode_cache_dtype();
  out["decode_ipu_ms"] = dec.wall_ms;
  out["decode_ipu_cpu_ms"] = dec.cpu_ms;
  out["decode_ipu_f32_ms"] = dec32.wall_ms;
  out["decode_ipu_f32_cpu_ms"] = dec32.cpu_ms;
  out["decode_batch8_per_ipu_ms"] = dec8.wall_ms / 8.0;
  out["decode_batch8_per_ipu_cpu_ms"] = dec8.cpu_ms / 8.0;
  out["decode_batch8_cost_vs_single"] = (dec8.cpu_ms / 8.0) / dec.cpu_ms;
  out["decode_no_run_ahead_ipu_cpu_ms"] = dec1.cpu_ms;
  out["decode_no_run_ahead_batch8_per_ipu_cpu_ms"] = dec8_1.cpu_ms / 8.0;
  out["decode_no_run_ahead_batch8_cost_vs_single"] = (dec8_1.cpu_ms / 8.0) / dec1.cpu_ms;
  out["decode_sampled_ipu_ms"] = dec_s.wall_ms;
  out["decode_naive_ipu_ms"] = naive.wall_ms;
  out["decode_naive_ipu_cpu_ms"] = naive.cpu_ms;
  out["decode_speedup_vs_naive"] = naive.cpu_ms / dec.cpu_ms;
  // The packed products' rate by row count: a channel decoder's self-attention projection (d -> 3d)
  // with F16 weights, hot in cache, one thread. One row is what a single IPU's changed channels run;
  // a lockstep batch's products have 8 rows and more.
  {
    const int C = cfg.d_model, OC = 3 * cfg.d_model;
    std::normal_distribution<float> nd(0.f, 0.1f);
    std::vector<float> wt(size_t(C) * OC), xin(size_t(C) * 48), yout(size_t(OC) * 48);
    for (auto& v : wt) v = nd(rng);
    for (auto& v : xin) v = nd(rng);
    const nn::PackedLinear pl = nn::pack_linear(wt.data(), nullptr, OC, C, nn::WeightType::f16);
    nlohmann::json rates;
    for (const int rows : {1, 2, 4, 8, 48}) {
      const long iters = (opt.quick ? 2000000L : 40000000L) / (long(rows) * C * OC / 64);
      const Timing tp = best_of(opt.quick ? 1 : 3, false, [&] {
        for (long i = 0; i < iters; ++i) nn::packed_linear_forward(yout.data(), OC, xin.data(), C, rows, pl);
      });
      rates[std::to_string(rows)] = double(iters) * rows * C * OC / (tp.cpu_ms * 1e-3) / 1e9;
    }
    out["packed_f16_gmacs_by_rows"] = rates;  // G multiply-adds per CPU second, by rows per product
  }
  std::fprintf(stderr,
               "  without running ahead: one IPU %.1f ms CPU, a lockstep batch of 8 %.1f per IPU (%.2f of one "
               "alone)\n",
               dec1.cpu_ms, dec8_1.cpu_ms / 8.0, (dec8_1.cpu_ms / 8.0) / dec1.cpu_ms);
  std::fprintf(
      stderr,
      "  one IPU (16 words, 124 frames, synthetic), 1 thread, best of %d (wall / cpu ms): forward %.1f / "
      "%.1f "
      "(memory %.1f), decode greedy %.1f / %.1f (%s weights, %s caches; F32 %.1f / %.1f), sampled %.1f; "
      "lockstep batch of "
      "8 %.1f / %.1f per IPU (%.2f of one alone); naive re-run decode %.0f / %.0f = %.1fx the CPU time\n",
      reps, fwd.wall_ms, fwd.cpu_ms, mem.wall_ms, dec.wall_ms, dec.cpu_ms, model.decode_dtype().c_str(),
      model.decode_cache_dtype().c_str(), dec32.wall_ms, dec32.cpu_ms, dec_s.wall_ms, dec8.wall_ms / 8.0,
      dec8.cpu_ms / 8.0, (dec8.cpu_ms / 8.0) / dec.cpu_ms, naive.wall_ms, naive.cpu_ms,
      naive.cpu_ms / dec.cpu_ms);

  // Whole utterance: 60 s, ~12 IPUs, on opt.threads threads; lockstep batches vs one IPU per task.
  long frames = 0;
  std::mt19937 r60(3);
  const auto ipus = synthetic_utterance(cfg, 60.0, r60, frames);
  nlohmann::json by_batch = nlohmann::json::object();
  const std::vector<int> batches = opt.quick ? std::vector<int>{0, 1} : std::vector<int>{0, 1, 2, 4, 8};
  for (int batch : batches) {
    UtteranceOptions uo;
    uo.threads = opt.threads;
    uo.batch = batch;
    const Timing t = best_of(opt.quick ? 1 : 3, true, [&] { decode_utterance(predictor, ipus, frames, uo); });
    const double rtf = 60.0 / (t.wall_ms / 1000.0);
    // CPU-bound figure: speech seconds per second of the threads' CPU time, as if each had a core.
    const double rtf_cpu = 60.0 / (t.cpu_ms / 1000.0 / opt.threads);
    by_batch[batch == 0 ? "default" : "batch_" + std::to_string(batch)] = {{"wall_rtf", rtf},
                                                                           {"cpu_rtf", rtf_cpu}};
    if (batch == 0) {
      out["utterance_realtime_factor"] = rtf;
      out["utterance_realtime_factor_cpu"] = rtf_cpu;
    }
    std::fprintf(
        stderr,
        "  60 s utterance (%zu IPUs, synthetic), %d threads, batch %s: %.1f ms wall (%.0fx real time), "
        "%.1f ms CPU (%.0fx per thread-second)\n",
        ipus.size(), opt.threads, batch == 0 ? "default" : std::to_string(batch).c_str(), t.wall_ms, rtf,
        t.cpu_ms, rtf_cpu);
  }
  {  // how the default batches split the work: their frame totals (a batch costs about its frames)
    UtteranceOptions uo;
    uo.threads = opt.threads;
    nlohmann::json sums = nlohmann::json::array();
    for (const auto& b : lockstep_batches(ipus, uo)) {
      long f = 0;
      for (int i : b) f += ipus[size_t(i)].inputs.frames;
      sums.push_back(f);
    }
    out["utterance_default_batch_frames"] = sums;
    nlohmann::json lens = nlohmann::json::array();
    for (const auto& q : ipus) lens.push_back(q.inputs.frames);
    out["utterance_ipu_frames"] = lens;
  }
  out["utterance_ipus"] = ipus.size();
  out["utterance_threads"] = opt.threads;
  out["utterance_realtime_factor_by_batch"] = by_batch;
  out["model_bench_loadavg_1min"] = loadavg1();  // other work on the machine inflates wall-clock figures
}

const BenchRegistration reg{
    {"model", "transformer forward / decode per IPU, utterance real-time factor, memory", &run_model_bench}};
}  // namespace

}  // namespace upperface::cli
