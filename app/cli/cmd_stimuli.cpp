// `upperface stimuli`: a complete study folder from a plan: orders, questionnaire, job list, every
// stimulus video (in parallel, resumable) and the manifest with checksums.
#include <sys/wait.h>

#include <Eigen/Core>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <future>
#include <map>
#include <mutex>
#include <string>

#include "command.hpp"
#include "compose.hpp"
#include "export_video.hpp"
#include "progress_line.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/study/study.hpp"
#include "upperface/text/embedding_table.hpp"

namespace upperface::cli {

namespace {

namespace fs = std::filesystem;

std::string shell_quote(const std::string& s) {
  std::string out(1, '\'');
  for (char c : s) {
    if (c == '\'')
      out.append("'\\''");
    else
      out.push_back(c);
  }
  out.push_back('\'');
  return out;
}

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", v);
  return buf;
}

// The placeholders a --render-cmd template may use, for one stimulus.
std::map<std::string, std::string> placeholders(const study::Plan& plan, const study::Stimulus& s,
                                                const fs::path& out) {
  const auto& c = plan.conditions[s.condition];
  const auto& src = plan.ipus[s.source_ipu];
  const auto& aud = plan.ipus[s.audio_ipu];
  return {{"out", out.string()},
          {"id", s.id},
          {"condition", c.id},
          {"kind", std::string(study::kind_name(c.kind))},
          {"model", c.model.string()},
          {"options", c.options.dump()},
          {"session", src.session.string()},
          {"start", num(src.start_s)},
          {"end", num(src.start_s + s.duration_s)},
          {"audio_session", aud.session.string()},
          {"audio_wav", aud.audio.string()},
          {"audio_start", num(aud.start_s)},
          {"audio_end", num(aud.start_s + s.duration_s)},
          {"duration", num(s.duration_s)},
          {"fps", num(plan.fps)},
          {"width", std::to_string(plan.width)},
          {"height", std::to_string(plan.height)},
          {"mouth", plan.mouth}};
}

// Replaces every {name} with the shell-quoted value; unknown names are a usage error.
std::string expand(const std::string& tmpl, const std::map<std::string, std::string>& values) {
  std::string out;
  for (size_t i = 0; i < tmpl.size();) {
    if (tmpl[i] != '{') {
      out += tmpl[i++];
      continue;
    }
    const size_t close = tmpl.find('}', i);
    if (close == std::string::npos) throw UsageError("--render-cmd: unclosed '{' in the template");
    const std::string name = tmpl.substr(i + 1, close - i - 1);
    auto it = values.find(name);
    if (it == values.end()) {
      std::string known;
      for (const auto& [k, v] : values) {
        if (!known.empty()) known.push_back(' ');
        known.push_back('{');
        known.append(k);
        known.push_back('}');
      }
      throw UsageError("--render-cmd: unknown placeholder {" + name + "} (known: " + known + ")");
    }
    out += shell_quote(it->second);
    i = close + 1;
  }
  return out;
}

// [SECTION] render one stimulus with an external command

// The --render-cmd alternative: runs the user's command once per stimulus.
study::RenderOne command_renderer(const std::string& render_cmd) {
  return [render_cmd](const study::Plan& plan, const study::Stimulus& s, const fs::path& out) {
    const std::string cmd = expand(render_cmd, placeholders(plan, s, out));
    const int status = std::system(cmd.c_str());
    if (status == -1) throw Error("cannot run the render command: " + cmd);
    // Ctrl-C reaches the command (system() ignores SIGINT in this process meanwhile): stop cleanly.
    if ((WIFSIGNALED(status) && (WTERMSIG(status) == SIGINT || WTERMSIG(status) == SIGTERM)) ||
        (WIFEXITED(status) && WEXITSTATUS(status) == 128 + SIGINT)) {
      stop_flag().store(true);
      throw Interrupted{};
    }
    if (status != 0) {
      const std::string why = WIFEXITED(status) ? "exit code " + std::to_string(WEXITSTATUS(status))
                                                : "signal " + std::to_string(WTERMSIG(status));
      throw Error("render command failed (" + why + "): " + cmd);
    }
  };
}

// [SECTION] render one stimulus in process

// A condition's decoding settings from its plan `options`: "sample" (bool), "temperature",
// "top_p", "seed", "rest_ramp_s". Giving a temperature or top_p turns sampling on unless
// "sample": false. Anything else is an error naming the plan and the condition.
PredictOptions condition_predict_options(const study::Plan& plan, size_t ci) {
  const auto& c = plan.conditions[ci];
  const std::string where = "conditions[" + std::to_string(ci) + "].options";
  PredictOptions p;
  p.utterance.threads = 1;  // stimuli render in parallel already
  auto& d = p.utterance.decode;
  auto number = [&](const std::string& key, double lo, double hi) {
    const auto& v = c.options.at(key);
    if (!v.is_number() || !(v.get<double>() >= lo && v.get<double>() <= hi))
      throw FileError(plan.file, where + "." + key + ": must be a number in " + std::to_string(lo) + ".." +
                                     std::to_string(hi) + ", got " + v.dump());
    return v.get<double>();
  };
  bool sample_given = false;
  for (const auto& [key, v] : c.options.items()) {
    if (key == "sample") {
      if (!v.is_boolean()) throw FileError(plan.file, where + ".sample: must be true or false");
      d.sample = v.get<bool>();
      sample_given = true;
    } else if (key == "temperature") {
      d.temperature = float(number(key, 1e-3, 100));
    } else if (key == "top_p") {
      d.top_p = float(number(key, 1e-6, 1));
    } else if (key == "seed") {
      d.seed = uint64_t(number(key, 0, 9.0e15));
    } else if (key == "rest_ramp_s") {
      p.utterance.rest_ramp_s = number(key, 0, 10);
    } else if (key == "expected") {
      if (!v.is_boolean()) throw FileError(plan.file, where + ".expected: must be true or false");
      p.utterance.expected = v.get<bool>();
    } else if (key == "draws") {
      p.draws = int(number(key, 1, 1000));
    } else {
      throw FileError(plan.file, where + ": unknown option '" + key +
                                     "' (known: sample, temperature, top_p, seed, rest_ramp_s, expected, draws)");
    }
  }
  if (!sample_given && (c.options.contains("temperature") || c.options.contains("top_p") || p.draws > 1))
    d.sample = true;
  if (p.utterance.expected && (d.sample || p.draws > 1))
    throw FileError(plan.file, where + ": expected is the distribution's own mean: no sampling, no draws");
  return p;
}

// Renders stimuli with the in-process renderer: every worker thread gets its own OSMesa context;
// the head, the checkpoints, the embedding table and each (condition, session) prediction are
// loaded or computed once and shared.
class InProcessRenderer {
 public:
  InProcessRenderer(const study::Plan& plan, const std::string& head_path, const std::string& mapping_path)
      : head_(load_head_or_default(head_path)), mapping_(load_mapping_or_default(mapping_path)) {
    for (size_t ci = 0; ci < plan.conditions.size(); ++ci)
      if (plan.conditions[ci].kind != study::ConditionKind::GroundTruth) {
        options_[ci] = condition_predict_options(plan, ci);
        if (!models_.count(plan.conditions[ci].model)) {
          models_.emplace(plan.conditions[ci].model, Predictor::load(plan.conditions[ci].model));
          if (models_.at(plan.conditions[ci].model).config().text_embedding == "precomputed")
            throw FileError(plan.conditions[ci].model,
                            "expects per-word vectors (text_embedding \"precomputed\"), which stimuli "
                            "cannot supply; use a model with the built-in embeddings");
        }
      }
    if (!models_.empty())
      table_ = std::make_unique<EmbeddingTable>(
          EmbeddingTable::load(fs::path(UPPERFACE_ASSETS_DIR) / kBuiltinEmbeddingFile));
  }

  void operator()(const study::Plan& plan, const study::Stimulus& s, const fs::path& out) {
    const auto& src = plan.ipus[s.source_ipu];
    const auto& aud = plan.ipus[s.audio_ipu];
    const Curves& motion = curves(plan, s.condition, src.session);
    ComposeOptions co;
    co.width = plan.width;
    co.height = plan.height;
    // "visible": the heads have no lip motion, so showing the mouth means leaving it closed.
    co.mouth = plan.mouth == "blur" ? MouthMode::blur : MouthMode::still;
    // No labels: participants must not see which condition they are rating. One compositor (GL
    // context, compiled shaders, uploaded head) per worker thread, reused for all its stimuli:
    // llvmpipe compiles shaders on first use, which costs more than a short stimulus.
    thread_local std::unique_ptr<Compositor> comp;
    if (!comp) comp = std::make_unique<Compositor>(head_, mapping_, co);
    ExportJob job;
    job.panels = {&motion};
    job.start_s = src.start_s;
    job.frames = frames_for(s.duration_s, plan.fps);
    render::VideoOptions vo;
    vo.width = plan.width;
    vo.height = plan.height;
    vo.fps = plan.fps;
    vo.threads = 1;  // one encoder thread per stimulus: the stimuli themselves run in parallel
    vo.preset = default_preset(plan.width, plan.height);
    vo.audio = aud.audio.empty() ? load_session(aud.session).audio : aud.audio;
    vo.audio_offset_s = aud.start_s;
    vo.audio_duration_s = s.duration_s;
    Progress stop_only;
    stop_only.stop = &stop_flag();
    export_video(*comp, job, vo, out, stop_only);
  }

 private:
  // The curves a condition shows for a session: its ground truth, or the condition's model's
  // prediction over the whole session (predicted once; the IPU is then a cut of it, which is the
  // same as predicting the IPU alone since the model decodes IPU by IPU).
  const Curves& curves(const study::Plan& plan, size_t ci, const fs::path& session) {
    const auto& c = plan.conditions[ci];
    const std::string key = c.kind == study::ConditionKind::GroundTruth
                                ? "GT|" + session.string()
                                : std::to_string(ci) + "|" + session.string();
    std::shared_future<Curves> f;
    bool mine = false;
    std::promise<Curves> promise;
    {
      std::lock_guard lk(m_);
      auto it = cache_.find(key);
      if (it == cache_.end()) {
        f = promise.get_future().share();
        cache_.emplace(key, f);
        mine = true;
      } else {
        f = it->second;
      }
    }
    if (mine) {
      try {
        promise.set_value(compute(plan, ci, session));
      } catch (...) {
        promise.set_exception(std::current_exception());
      }
    }
    return f.get();
  }

  Curves compute(const study::Plan& plan, size_t ci, const fs::path& session_path) const {
    const auto& c = plan.conditions[ci];
    if (session_path.empty())
      throw FileError(plan.file, "condition " + c.id +
                                     ": an IPU has no session (audio alone), which the in-process "
                                     "renderer needs; add \"session\" to the IPU or use --render-cmd");
    const Session session = load_session(session_path);
    if (c.kind == study::ConditionKind::GroundTruth) {
      if (!session.ground_truth) throw FileError(session_path, "has no ground truth for condition " + c.id);
      return read_curves_csv(session.ground_truth->path);
    }
    const Predictor& model = models_.at(c.model);  // the transformer or the LSTM baseline
    const Audio audio = read_audio(session.audio);
    const Tier words = read_words(session.words.path, session.words.tier);
    Curves out = predict_curves(model, audio, words, *table_, options_.at(ci));
    out.source = "model:" + c.model.filename().string();
    out.synthetic = false;
    return out;
  }

  render::Head head_;
  render::AuMapping mapping_;
  std::map<fs::path, Predictor> models_;
  std::map<size_t, PredictOptions> options_;
  std::unique_ptr<EmbeddingTable> table_;
  std::mutex m_;
  std::map<std::string, std::shared_future<Curves>> cache_;
};

int run_stimuli(Args& args) {
  const std::string out = args.required({"-o", "--output"});
  const long jobs = args.integer({"-j", "--jobs"}, 2);
  const std::string render_cmd = args.value_or({"--render-cmd"}, "");
  const std::string head_path = args.value_or({"--head"}, "");
  const std::string mapping_path = args.value_or({"--mapping"}, "");
  const bool plan_only = args.flag({"--plan-only"});
  const auto pos = args.positionals(1, 1);
  if (jobs < 1 || jobs > 64) throw UsageError("--jobs must be 1..64");
  if (plan_only && !render_cmd.empty()) throw UsageError("--plan-only and --render-cmd exclude each other");
  if (!render_cmd.empty() && (!head_path.empty() || !mapping_path.empty()))
    throw UsageError("--head and --mapping are for the in-process renderer, not --render-cmd");

  const auto plan = study::load_plan(pos[0]);
  const auto stimuli = study::plan_stimuli(plan);
  const auto orders = study::presentation_orders(plan, stimuli);
  if (!render_cmd.empty()) expand(render_cmd, placeholders(plan, stimuli.front(), "x.mp4"));  // check early
  // Load the head and every checkpoint before writing anything, so a bad one fails fast.
  std::unique_ptr<InProcessRenderer> inproc;
  if (!plan_only && render_cmd.empty()) {
    Eigen::setNbThreads(1);  // parallel over stimuli, never inside one
    inproc = std::make_unique<InProcessRenderer>(plan, head_path, mapping_path);
  }
  study::write_study_files(plan, stimuli, orders, out);
  std::printf(
      "plan %s: %zu stimuli, %d participants x %zu trials; wrote plan.json, stimuli.json, orders.csv, "
      "questionnaire.csv\n",
      plan.name.c_str(), stimuli.size(), plan.participants, orders.participants.front().size());
  if (!orders.position_balanced)
    std::printf("note: %d participants is not a multiple of %d: positions only approximately balanced\n",
                plan.participants, orders.square_rows);
  if (plan_only) return 0;

  study::RenderOne render;
  if (inproc)
    render = [&inproc](const study::Plan& p, const study::Stimulus& s, const fs::path& o) {
      (*inproc)(p, s, o);
    };
  else
    render = command_renderer(render_cmd);
  install_stop_handler();
  ProgressLine line("stimuli");
  try {
    const auto sum = study::build_stimuli(plan, stimuli, out, render, int(jobs), line.sink());
    std::printf(
        "%d stimuli: %d rendered, %d already done (checksum verified); wrote manifest.csv, manifest.json\n",
        sum.total, sum.rendered, sum.skipped);
  } catch (const Interrupted&) {
    std::fprintf(stderr, "\nstopped; rerun the same command to resume\n");
    return 1;
  }
  return 0;
}

const Registration reg{
    {"stimuli", "render every stimulus of a study plan, with orders, questionnaire and manifest",
     "usage: upperface stimuli PLAN.json -o DIR [-j N] [--head FILE.glb] [--mapping FILE.json]\n"
     "                         [--render-cmd TEMPLATE | --plan-only]\n"
     "  Validates the plan and writes DIR/plan.json, stimuli.json (job list), orders.csv (per-participant\n"
     "  presentation orders with attention checks) and questionnaire.csv; then renders every stimulus\n"
     "  to DIR/stimuli/<condition>__<ipu>.mp4 with N parallel jobs (default 2) and writes manifest.csv\n"
     "  and manifest.json (file, condition, source IPU, audio IPU, duration, SHA-256).\n"
     "  Resumable: DIR/manifest.partial.json records each finished stimulus' checksum; a rerun skips\n"
     "  stimuli whose file still has that checksum. Ctrl-C stops after the running jobs.\n"
     "  Rendering is in process (OSMesa, as `upperface render`): the plan's fps, size and mouth, no\n"
     "  labels; M/BASE/E/variants show the condition's checkpoint's prediction (decoded once per\n"
     "  session, options: sample, temperature, top_p, seed, rest_ramp_s), GT the ground truth; E plays\n"
     "  the paired IPU's audio. --head/--mapping as for `render`.\n"
     "  --render-cmd T  instead: a shell command run once per stimulus; it must write {out}.\n"
     "                  Placeholders (substituted shell-quoted): {out} {id} {condition} {kind} {model}\n"
     "                  {options} {session} {start} {end} {audio_session} {audio_wav} {audio_start}\n"
     "                  {audio_end}\n"
     "                  {duration} {fps} {width} {height} {mouth}; {start}/{end} and\n"
     "                  {audio_start}/{audio_end} span the stimulus' duration in the source recordings\n"
     "  --plan-only     write the plan files only (no rendering, no manifest)\n"
     "  -j, --jobs N    stimuli rendered at once (default 2)\n",
     &run_stimuli}};

}  // namespace

}  // namespace upperface::cli
