// Bench `train`: training throughput (IPUs per second, forward + backward + optimiser step) on
// synthetic batches of a typical IPU's shapes: the LSTM baseline and the transformer, each also with
// one thread (the same-run baseline of the threading ratio), and PyTorch running the same shapes in
// the same run (tools/torch_reference.py bench, nn.LSTM for the baseline) as each one's baseline.
#include <sys/wait.h>
#include <time.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <utility>
#include <variant>

#include "bench.hpp"
#include "upperface/base/error.hpp"
#include "upperface/train/lstm_model.hpp"
#include "upperface/train/optim.hpp"
#include "upperface/train/trainer.hpp"

namespace upperface::cli {

namespace {

using namespace upperface::train;

// Synthetic batch: B IPUs of W words (L F0 frames each, E-dim embeddings) and T frames, every
// word and frame real; tokens_in is BOS (= V) then the targets shifted right, as in training.
Batch synthetic_batch(int B, int W, int L, int E, int T, int V, uint64_t seed) {
  Batch b;
  b.resize(B, W, L, E, T);
  Rng r(seed);
  for (int i = 0; i < B; ++i) {
    for (int w = 0; w < W; ++w) {
      const size_t bw = size_t(i) * W + w;
      b.word_mask[bw] = 1;
      b.word_pos[bw] = float(w * T) / float(W);
      const int len = 20 + int(r.below(size_t(L - 20)));
      for (int l = 0; l < len; ++l) b.f0[bw * L + l] = float(r.uniform()), b.f0_mask[bw * L + l] = 1;
      for (int e = 0; e < E; ++e) b.text[bw * E + e] = r.normal();
    }
    for (int t = 0; t < T; ++t) {
      b.frame_mask[size_t(i) * T + t] = 1;
      for (int c = 0; c < b.C; ++c) b.targets[(size_t(i) * b.C + c) * T + t] = int32_t(r.below(size_t(V)));
    }
    for (int c = 0; c < b.C; ++c) {
      const size_t row = (size_t(i) * b.C + c) * T;
      b.tokens_in[row] = int32_t(V);
      for (int t = 1; t < T; ++t) b.tokens_in[row + t] = b.targets[row + t - 1];
    }
  }
  return b;
}

// Process CPU seconds (all threads): with other jobs on the machine, wall time measures the share
// the scheduler gave us as much as our work, so the CPU time per IPU is reported beside it.
double cpu_seconds() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

struct Speed {
  double ipus_per_s = 0;
  double cpu_s_per_ipu = 0;
};

// Full training steps (sharded forward+backward over `threads` replicas, then one optimiser
// update), after `warmup` steps that are run but not timed.
Speed measure(TrainableModel& model, Optimizer& opt, const Batch& batch, int threads, int warmup, int steps) {
  std::vector<std::unique_ptr<TrainableModel>> replicas;
  for (int i = 0; i < threads; ++i) replicas.push_back(model.clone());
  auto step = [&](int s) {
    parallel_forward_backward(model, replicas, batch, true, 1, uint64_t(s + 1));
    opt.step(model.params(), model.grads());
  };
  for (int s = 0; s < warmup; ++s) step(s);
  const double cpu0 = cpu_seconds();
  const auto t0 = std::chrono::steady_clock::now();
  for (int s = 0; s < steps; ++s) step(warmup + s);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double ipus = double(batch.B) * steps;
  return {ipus / secs, (cpu_seconds() - cpu0) / ipus};
}

// The 1-minute load average: the machine is shared, and a loaded one slows both sides of a ratio
// unevenly, so every training figure carries the load it was measured under.
double load_1min() {
  double l[1] = {-1};
  return getloadavg(l, 1) == 1 ? l[0] : -1;
}

// The LSTM baseline's bench shapes (the PyTorch run gets the same).
constexpr int kLstmBatch = 32, kLstmWords = 16, kLstmFrames = 124;

void bench_lstm(const BenchOptions& opt, nlohmann::json& out) {
  LstmConfig cfg;  // the baseline's default sizes: 200/100 units, 64 bins, 100 F0 frames, 768-dim text
  LstmModel model(cfg, 1);
  const int B = kLstmBatch, W = kLstmWords, T = kLstmFrames;
  const Batch batch = synthetic_batch(B, W, cfg.f0_frames_per_word, cfg.text_dim, T, cfg.bins, 7);
  // One step of 32 full-size IPUs is ~7 GFLOP per IPU. One warm-up step (as PyTorch's run has)
  // keeps the first touch of the activations and the replicas out of the timing.
  const int warmup = opt.quick ? 0 : 1, steps = opt.quick ? 1 : 2;
  RmsProp opt1(model.num_params(), RmsPropConfig{}), optn(model.num_params(), RmsPropConfig{});
  const Speed sp1 = measure(model, opt1, batch, 1, warmup, steps);
  const Speed spn = measure(model, optn, batch, opt.threads, warmup, steps);
  const double one = sp1.ipus_per_s, many = spn.ipus_per_s;
  out["train_lstm_ipus_per_s"] = many;
  out["train_lstm_thread_speedup"] = many / one;
  out["train_lstm"] = {{"data", "synthetic batches"},
                       {"batch", B},
                       {"words", W},
                       {"frames", T},
                       {"threads", opt.threads},
                       {"params", model.num_params()},
                       {"warmup_steps", warmup},
                       {"steps", steps},
                       {"ipus_per_s", many},
                       {"cpu_s_per_ipu", spn.cpu_s_per_ipu},
                       {"one_thread_ipus_per_s", one},
                       {"one_thread_cpu_s_per_ipu", sp1.cpu_s_per_ipu},
                       {"thread_speedup", many / one},
                       {"load_1min", load_1min()}};
  std::fprintf(stderr,
               "  LSTM baseline training (synthetic batches of %d IPUs, %d words, %d frames): %.2f IPUs/s "
               "with %d threads, %.2f with 1 (x%.2f)\n",
               B, W, T, many, opt.threads, one, many / one);
}

// The transformer's default config on the bundled GloVe text (text_dim 100).
constexpr int kBatch = 32, kWords = 16, kFrames = 124, kTextDim = 100;

// C++ transformer training; returns IPUs/s, or 0 with `train_transformer.skipped` set when the
// trainer refuses the architecture (before the transformer's backward pass exists).
double bench_transformer(const BenchOptions& opt, nlohmann::json& out) {
  TrainOptions to;
  to.arch = "transformer";
  to.threads = opt.threads;
  CorpusConfig cc;
  cc.text_dim = kTextDim;
  nlohmann::json& j = out["train_transformer"];
  j = {{"data", "synthetic batches"}, {"batch", kBatch},      {"words", kWords},
       {"frames", kFrames},           {"text_dim", kTextDim}, {"threads", opt.threads}};
  std::unique_ptr<TrainableModel> model;
  try {
    model = make_model(to, cc);
  } catch (const Error& e) {
    j["skipped"] = std::string("the trainer refuses the transformer: ") + e.what();
    std::fprintf(stderr, "  transformer training: skipped (%s)\n", e.what());
    return 0;
  }
  const nlohmann::json cfg = model->config();
  AdamConfig ac;
  ac.d_model = cfg.value("d_model", 64.0);
  Adam adam(model->num_params(), ac);
  const Batch batch =
      synthetic_batch(kBatch, kWords, cc.f0_frames_per_word, cc.text_dim, kFrames, cc.bins, 7);
  const int warmup = opt.quick ? 1 : 2, steps = opt.quick ? 1 : 3;
  const double load0 = load_1min();
  const Speed sp = measure(*model, adam, batch, opt.threads, warmup, steps);
  const double ips = sp.ipus_per_s;
  // The same steps with one thread (a fresh model and optimiser from the same seed), for the
  // threading ratio in the same run.
  auto model1 = make_model(to, cc);
  Adam adam1(model1->num_params(), ac);
  const Speed sp1 = measure(*model1, adam1, batch, 1, warmup, steps);
  j.update({{"one_thread_ipus_per_s", sp1.ipus_per_s},
            {"one_thread_cpu_s_per_ipu", sp1.cpu_s_per_ipu},
            {"thread_speedup", ips / sp1.ipus_per_s}});
  out["train_thread_speedup"] = ips / sp1.ipus_per_s;
  j.update({{"params", model->num_params()},
            {"cpu_s_per_ipu", sp.cpu_s_per_ipu},
            {"d_model", cfg.value("d_model", 0)},
            {"warmup_steps", warmup},
            {"steps", steps},
            {"ipus_per_s", ips},
            {"load_1min_before", load0},
            {"load_1min_after", load_1min()}});
  out["train_ipus_per_s"] = ips;
  std::fprintf(stderr,
               "  transformer training (synthetic batches of %d IPUs, %d words, %d frames, %zu params): "
               "%.2f IPUs/s with %d threads (%.2f CPU s per IPU), %.2f with 1 (x%.2f)\n",
               kBatch, kWords, kFrames, model->num_params(), ips, opt.threads, sp.cpu_s_per_ipu, sp1.ipus_per_s,
               ips / sp1.ipus_per_s);
  return ips;
}

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

// One run of `tools/torch_reference.py bench` under `env` (an `env ...` prefix); the result line it
// prints, or a string saying why there is none.
std::variant<nlohmann::json, std::string> run_pytorch(const std::string& env, const std::string& args,
                                                      const std::string& script_name) {
  const std::string cmd = env + " " + args;
  std::fprintf(stderr, "  PyTorch training: %s\n", cmd.c_str());
  const double load0 = load_1min();
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return std::string("cannot start ") + cmd;
  std::string text;
  char buf[4096];
  for (size_t n; (n = std::fread(buf, 1, sizeof buf, p)) > 0;) text.append(buf, n);
  const int status = pclose(p);
  if (status != 0 || !WIFEXITED(status) || WEXITSTATUS(status) != 0)
    return script_name + " bench failed (exit status " + std::to_string(status) + ")";
  // The result is the last line of its stdout.
  const size_t end = text.find_last_not_of('\n');
  const size_t begin = end == std::string::npos ? 0 : text.rfind('\n', end) + 1;
  nlohmann::json r = nlohmann::json::parse(text.substr(begin, end - begin + 1), nullptr, false);
  if (!r.is_object() || !r.contains("ipus_per_s") || !r["ipus_per_s"].is_number() ||
      !(r["ipus_per_s"].get<double>() > 0))
    return script_name + " bench printed no result line";
  r["load_1min_before"] = load0;
  r["load_1min_after"] = load_1min();
  std::fprintf(stderr, "  PyTorch %s %s training (%s BLAS), same shapes: %.2f IPUs/s with %d threads\n",
               r.value("torch", std::string("?")).c_str(), r.value("arch", std::string("?")).c_str(), r.value("blas", std::string("?")).c_str(),
               r["ipus_per_s"].get<double>(), r.value("threads", 0));
  return r;
}

// PyTorch on the same shapes, through tools/torch_reference.py in child processes: `arch`
// "transformer" (key train_pytorch) or "lstm" (nn.LSTM, key train_pytorch_lstm). Returns the best
// IPUs/s, or 0 with `<key>.skipped` saying why (no python3-torch, no script, it failed).
// It runs twice: with OpenMP's default wait policy and with OMP_WAIT_POLICY=PASSIVE. On a loaded
// machine the default (spinning at every barrier while the partner thread is descheduled) made
// PyTorch's two threads ~4x slower than passive waiting; the baseline is the faster of the two, so
// that the ratio is against the best PyTorch we can configure, not against a scheduling accident.
double bench_pytorch(const BenchOptions& opt, const std::string& arch, nlohmann::json& out) {
  const std::string python = "/usr/bin/python3";
  const std::filesystem::path script =
      std::filesystem::path(UPPERFACE_ASSETS_DIR).parent_path() / "tools" / "torch_reference.py";
  const bool lstm = arch == "lstm";
  const std::string key = lstm ? "train_pytorch_lstm" : "train_pytorch";
  nlohmann::json& j = out[key];
  j = nlohmann::json::object();
  auto skip = [&](const std::string& why) {
    j["skipped"] = why;
    std::fprintf(stderr, "  PyTorch %s training: skipped (%s)\n", arch.c_str(), why.c_str());
    return 0.0;
  };
  if (!std::filesystem::exists(script)) return skip(script.string() + " not found");
  if (std::system((python + " -c 'import torch' >/dev/null 2>&1").c_str()) != 0)
    return skip(python +
                " -c 'import torch' failed: install Debian's python3-torch and libopenblas0-pthread "
                "(optional, for this baseline only)");
  // One warm-up step; the LSTM's steps are long (~7 GFLOP per IPU), so it times as many as the C++ run.
  const int warmup = 1, steps = opt.quick ? 1 : lstm ? 2 : 3;
  std::string args = python + " " + shell_quote(script.string()) + " bench --json --arch " + arch + " --threads " +
                     std::to_string(opt.threads) + " --warmup " + std::to_string(warmup) + " --steps " +
                     std::to_string(steps);
  if (lstm)
    args += " --batch " + std::to_string(kLstmBatch) + " --words " + std::to_string(kLstmWords) + " --frames " +
            std::to_string(kLstmFrames);
  else
    args += " --batch " + std::to_string(kBatch) + " --words " + std::to_string(kWords) + " --frames " +
            std::to_string(kFrames) + " --text-dim " + std::to_string(kTextDim);
  nlohmann::json runs = nlohmann::json::array(), best;
  for (const auto& [policy, env] : {std::pair<std::string, std::string>{"default", "env -u OMP_WAIT_POLICY"},
                                    {"PASSIVE", "env OMP_WAIT_POLICY=PASSIVE"}}) {
    auto r = run_pytorch(env, args, script.filename().string());
    if (auto* why = std::get_if<std::string>(&r)) return skip(*why);
    auto& res = std::get<nlohmann::json>(r);
    res["omp_wait_policy"] = policy;
    if (best.is_null() || res["ipus_per_s"].get<double>() > best["ipus_per_s"].get<double>()) best = res;
    runs.push_back(res);
  }
  j = best;  // the baseline's figures at the top level, every run under "runs"
  j["data"] = "synthetic batches";
  j["runs"] = runs;
  const double ips = best["ipus_per_s"].get<double>();
  out[key + "_ipus_per_s"] = ips;
  return ips;
}

// The ratios of one model against PyTorch: IPUs/s (key `speedup`) and CPU time per IPU (`cpu_speedup`),
// from out[ours_key] and out[torch_key] as bench_lstm / bench_transformer / bench_pytorch wrote them.
void report_ratio(nlohmann::json& out, const char* what, double ours, double torch, const char* ours_key,
                  const char* torch_key, const char* speedup, const char* cpu_speedup) {
  out[speedup] = ours / torch;
  const double cpu_ours = out[ours_key]["cpu_s_per_ipu"].get<double>();
  const double cpu_torch = out[torch_key].value("cpu_s_per_ipu", 0.0);
  const bool cpu = cpu_ours > 0 && cpu_torch > 0;
  if (cpu) out[cpu_speedup] = cpu_torch / cpu_ours;
  std::fprintf(stderr, "  %s: x%.2f in IPUs/s, x%.2f in CPU time per IPU\n", what, ours / torch,
               cpu ? cpu_torch / cpu_ours : 0.0);
}

void run(const BenchOptions& opt, nlohmann::json& out) {
  bench_lstm(opt, out);
  const double lstm_torch = bench_pytorch(opt, "lstm", out);
  if (lstm_torch > 0)
    report_ratio(out, "LSTM baseline training vs PyTorch's nn.LSTM", out["train_lstm_ipus_per_s"].get<double>(),
                 lstm_torch, "train_lstm", "train_pytorch_lstm", "train_lstm_speedup_vs_pytorch",
                 "train_lstm_cpu_speedup_vs_pytorch");
  const double ours = bench_transformer(opt, out);
  const double torch = bench_pytorch(opt, "transformer", out);
  if (ours > 0 && torch > 0)
    report_ratio(out, "transformer training vs PyTorch", ours, torch, "train_transformer", "train_pytorch",
                 "train_speedup_vs_pytorch", "train_cpu_speedup_vs_pytorch");
  else
    std::fprintf(stderr, "  transformer training vs PyTorch: no ratio (%s)\n",
                 ours > 0 ? "PyTorch was skipped" : "the C++ transformer trainer was skipped");
}

const BenchRegistration reg{{"train",
                             "training throughput (synthetic batches): LSTM baseline and transformer, with "
                             "1 and N threads, and PyTorch on the same shapes when /usr/bin/python3 has torch",
                             &run}};

}  // namespace
}  // namespace upperface::cli
