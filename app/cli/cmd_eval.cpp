// `upperface eval`: objective evaluation of checkpoints on a corpus's test sets (reports and plots).
#include <cctype>
#include <cstdio>
#include <opencv2/core.hpp>

#include "command.hpp"
#include "mpi_run.hpp"
#include "plot.hpp"
#include "progress_line.hpp"
#include "upperface/eval/eval.hpp"

namespace upperface::cli {

namespace {

std::string safe_name(std::string s) {
  for (char& ch : s)
    if (!(std::isalnum(static_cast<unsigned char>(ch)) || ch == '-' || ch == '_' || ch == '.')) ch = '_';
  return s;
}

// One PNG per metric and split: groups = channels, series = systems (free-running, raw).
void metric_plots(const eval::Report& r, const std::filesystem::path& dir) {
  struct M {
    const char* key;
    const char* title;
    bool au_only;
  };
  for (const auto& [sp, sj] : r.meta["splits"].items()) {
    if (sj.value("test_ipus", 0) == 0) continue;
    for (const std::string mode : {eval::kFreeRunning, eval::kSampled}) {
      if (std::none_of(r.rows.begin(), r.rows.end(), [&](const eval::Row& row) { return row.mode == mode; }))
        continue;
      for (const M m :
           {M{"rmse_norm", "RMSE (normalised [0,1])", false}, M{"pcc", "Pearson correlation", false},
            M{"ahr", "AHR (%)", true}, M{"nahr", "NAHR (%)", true}, M{"f1", "F1 of activation", true}}) {
        plot::BarChart c;
        c.title = std::string(m.title) + ", " + sp + " test set, " + mode + ", raw" +
                  (r.synthetic ? "  [SYNTHETIC ground truth]" : "");
        c.y_label = m.title;
        const std::string key = m.key;
        if (key == "rmse_norm" || key == "pcc") c.note = "error bars: 95 % bootstrap interval over IPUs";
        const int nch = m.au_only ? kNumAUs : kNumChannels;
        for (int ch = 0; ch < nch; ++ch) c.groups.emplace_back(name(channel_at(ch)));
        for (const auto& row : r.rows) {
          if (row.split != sp || row.mode != mode || row.filtered) continue;
          plot::BarSeries s;
          s.name = row.system;
          for (int ch = 0; ch < nch; ++ch) {
            const auto& cm = row.ch[size_t(ch)];
            if (key == "rmse_norm") {
              s.value.push_back(cm.rmse_norm);
              s.lo.push_back(row.rmse_norm_ci[size_t(ch)].lo);
              s.hi.push_back(row.rmse_norm_ci[size_t(ch)].hi);
            } else if (key == "pcc") {
              s.value.push_back(cm.pcc);
              s.lo.push_back(row.pcc_ci[size_t(ch)].lo);
              s.hi.push_back(row.pcc_ci[size_t(ch)].hi);
            } else {
              s.value.push_back(key == "ahr" ? cm.ahr : key == "nahr" ? cm.nahr : cm.f1);
            }
          }
          c.series.push_back(std::move(s));
        }
        plot::write_png(plot::render(c),
                        dir / (sp + "_" + key + (mode == eval::kSampled ? "_sampled" : "") + ".png"));
      }
    }
  }
}

// Per chosen IPU: nine stacked line charts, ground truth against every model free-running.
void curve_plots(const eval::Report& r, double fps, const std::filesystem::path& dir) {
  for (const auto& ic : r.curves) {
    std::vector<cv::Mat> panels;
    for (int ch = 0; ch < kNumChannels; ++ch) {
      plot::LineChart c;
      c.title = std::string(name(channel_at(ch)));
      if (ch == 0)
        c.title += "  IPU " + ic.id + " (" + ic.split + "), free-running (greedy; sampled when asked), raw" +
                   (r.synthetic ? ", SYNTHETIC" : "");
      c.x_label = "time (s)";
      c.y_label = is_au(channel_at(ch)) ? "intensity" : "rad";
      c.width = 1200;
      c.height = 320;
      auto series = [&](const std::string& n, const std::vector<double>& y) {
        plot::LineSeries s;
        s.name = n;
        for (size_t t = 0; t < y.size(); ++t) s.x.push_back(double(t) / fps);
        s.y = y;
        c.series.push_back(std::move(s));
      };
      series("ground truth", ic.gt[size_t(ch)]);
      for (const auto& [key, pred] : ic.pred) {
        const auto slash = key.rfind('/');
        const std::string sys = key.substr(0, slash), mode = key.substr(slash + 1);
        if (sys == eval::kTrainMean) continue;
        if (mode == eval::kFreeRunning) series(sys, pred[size_t(ch)]);
        if (mode == eval::kSampled && sys != eval::kOtherIpu) series(sys + " sampled", pred[size_t(ch)]);
      }
      panels.push_back(plot::render(c));
    }
    cv::Mat all;
    cv::vconcat(panels, all);
    plot::write_png(all, dir / (ic.split + "_ipu_" + safe_name(ic.id) + ".png"));
  }
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  size_t b = 0;
  while (b <= s.size()) {
    const size_t e = s.find(',', b);
    const std::string item = s.substr(b, e == std::string::npos ? std::string::npos : e - b);
    if (!item.empty()) out.push_back(item);
    if (e == std::string::npos) break;
    b = e + 1;
  }
  return out;
}

int run_eval(Args& args) {
  eval::Options opt;
  opt.corpus = args.required({"--corpus"});
  for (const auto& m : args.values({"--model"})) {
    const auto eq = m.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == m.size())
      throw UsageError("--model needs NAME=CHECKPOINT, got '" + m + "'");
    opt.models.push_back({m.substr(0, eq), m.substr(eq + 1)});
  }
  const std::string split = args.value_or({"--split"}, "both");
  if (split == "both")
    opt.splits = {"sd", "si"};
  else if (split == "sd" || split == "si" || split == "all")
    opt.splits = {split};
  else
    throw UsageError("--split must be sd, si, both or all, got '" + split + "'");
  const long seed = args.integer({"--seed"}, 1);
  if (seed < 0) throw UsageError("--seed must be non-negative");
  opt.seed = uint64_t(seed);
  opt.bootstrap = int(args.integer({"--bootstrap"}, 1000));
  opt.metric.au_threshold = args.number({"--threshold"}, 0.5);
  opt.metric.median_kernel = int(args.integer({"--median-kernel"}, 7));
  opt.batch = int(args.integer({"--batch"}, 16));
  opt.threads = int(args.integer({"--threads"}, 2));
  if (opt.threads < 1 || opt.threads > 256) throw UsageError("--threads must be 1..256");
  opt.sample_temperature = float(args.number({"--sample"}, 0.0));
  opt.sample_top_p = float(args.number({"--top-p"}, 1.0));
  if (!(opt.sample_temperature >= 0 && opt.sample_temperature <= 10))
    throw UsageError("--sample must be a temperature in (0, 10] (0: no sampled mode)");
  if (!(opt.sample_top_p > 0 && opt.sample_top_p <= 1)) throw UsageError("--top-p must be in (0, 1]");
  if (auto p = args.value({"--plot-ipus"})) opt.plot_ipus = split_list(*p);
  opt.expected = args.flag({"--expected"});
  opt.draws = int(args.integer({"--draws"}, 0));
  if (opt.draws < 0 || opt.draws > 1000) throw UsageError("--draws must be 0..1000 (0: no draws mode)");
  opt.as_say = !args.flag({"--no-as-say"});
  opt.drop_inputs = !args.flag({"--no-drop-inputs"});
  opt.ceiling_draws = int(args.integer({"--ceiling-draws"}, 6));
  if (opt.ceiling_draws < 1 || opt.ceiling_draws > 1000) throw UsageError("--ceiling-draws must be 1..1000");
  if (args.flag({"--no-ceiling"})) opt.ceiling_draws = 0;
  const std::filesystem::path out = args.value_or({"-o", "--output"}, "eval");
  const bool no_plots = args.flag({"--no-plots"});
  args.positionals(0, 0);
  if (opt.bootstrap < 10 || opt.bootstrap > 1000000) throw UsageError("--bootstrap must be 10..1000000");
  if (!(opt.metric.au_threshold >= 0 && opt.metric.au_threshold <= 5))
    throw UsageError("--threshold must be in [0, 5]");

  MpiRun mpi;  // under mpirun/srun the ranks share the batches; rank 0 writes the reports
  install_stop_handler();
  ProgressLine line("eval");
  eval::Report rep;
  try {
    rep = eval::run(opt, mpi.root() ? line.sink() : Progress{{}, &stop_flag()}, mpi.comm());
  } catch (const Interrupted&) {
    if (mpi.root()) std::fprintf(stderr, "\neval: stopped; nothing written (run it again to start over)\n");
    return 1;
  }
  if (!mpi.root()) return 0;
  eval::write_reports(rep, out);
  if (!no_plots) {
    const std::filesystem::path pd = out / "plots";
    std::filesystem::create_directories(pd);
    metric_plots(rep, pd);
    curve_plots(rep, rep.meta.value("fps", 24.0), pd);
  }
  std::fprintf(stderr, "eval: %zu result rows, %zu paired tests -> %s/eval.{md,csv,json}%s%s\n",
               rep.rows.size(), rep.paired.size(), out.string().c_str(), no_plots ? "" : " and plots/",
               rep.synthetic ? " (SYNTHETIC ground truth)" : "");
  return 0;
}

const Registration reg{
    {"eval", "objective evaluation of models on a corpus's SD/SI test sets (Table I style)",
     "usage: upperface eval --corpus DIR [--model NAME=M.safetensors ...] [--split sd|si|both|all]\n"
     "                      [--seed S] [--bootstrap N] [--threshold I] [--median-kernel K]\n"
     "                      [--plot-ipus REC:IDX,...] [--batch N] [--threads N] [--sample T [--top-p P]]\n"
     "                      [--expected] [--draws N] [--no-as-say] [--no-drop-inputs]\n"
     "                      [--ceiling-draws K | --no-ceiling] [--no-plots] [-o DIR]\n"
     "  Evaluates each checkpoint (transformer or LSTM baseline, told apart by the checkpoint's format)\n"
     "  teacher-forced and free-running on the test IPUs of the corpus's SD and/or SI split, with two\n"
     "  references: 'train-mean' (each channel's training mean) and 'other-ipu' (the ground truth of\n"
     "  another IPU of the same length, drawn with --seed). Metrics per channel, raw and median-filtered\n"
     "  (kernel 7): RMSE (normalised and raw units), PCC, and for AUs AHR, NAHR, precision/recall/F1 of\n"
     "  activation (intensity > --threshold, default 0.5). 95 % bootstrap intervals over IPUs\n"
     "  (--bootstrap resamples, default 1000) and paired tests between every two systems.\n"
     "  --sample T adds a third mode, 'sampled': free-running with tokens drawn at temperature T\n"
     "  (nucleus mass --top-p, default 1); the draws depend on --seed and the IPU only.\n"
     "  Decodings as users get them: 'as-say' (the headline rows; --no-as-say leaves them out): each\n"
     "  model decoded as `say` decodes it (the expectation of its per-frame distribution for a model\n"
     "  that scores every frame at once, the mean of 8 draws for an autoregressive transformer);\n"
     "  --expected adds 'expected' (the expectation, greedy tokens fed back) and --draws N 'draws' (the\n"
     "  mean of N sampled decodes, seeds S..S+N-1, at --sample T or 1).\n"
     "  Beside every model, in the headline mode, the same model with its inputs dropped (NAME:no-inputs,\n"
     "  NAME:no-text, NAME:no-speech; --no-drop-inputs leaves them out), and 'inputs matter': the PCC\n"
     "  differences. On a synthetic corpus that keeps its sources (the demo corpus), the 'ceiling'\n"
     "  reference: the mean of K re-draws of the generator for the same words, F0 and speaker\n"
     "  (--ceiling-draws K, default 6), and each PCC as a share of the ceiling's; otherwise the report\n"
     "  says why there is none. --split all evaluates every IPU of the corpus (a check corpus).\n"
     "  Writes DIR/eval.md, eval.csv, eval.json and DIR/plots/*.png (default DIR: eval).\n"
     "  Same models, corpus and seed give identical numbers, also under `mpirun -np R` (or srun), where\n"
     "  the ranks share the batches (--threads each) and rank 0 writes the reports.\n",
     &run_eval}};
}  // namespace

}  // namespace upperface::cli
