// `upperface study`: prepare a study folder from a plan (orders, questionnaire, job list) and
// analyse the ratings (report in Markdown, JSON and CSV plus a Fig. 2 style plot).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <optional>
#include <sstream>

#include "command.hpp"
#include "plot.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/study/study.hpp"
#include "upperface/study/study_analysis.hpp"

namespace upperface::cli {

namespace {

namespace fs = std::filesystem;

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  for (std::string item; std::getline(ss, item, ',');) {
    if (item.empty()) throw UsageError("--conditions: empty condition name in '" + s + "'");
    out.push_back(item);
  }
  return out;
}

// Fig. 2 of the paper: factors along x, one bar per condition, 95 % CI error bars, legend.
plot::BarChart figure(const study::Analysis& a, const std::string& title) {
  plot::BarChart c;
  c.title = title.empty() ? "Perception study: mean ratings per factor" : title;
  c.y_label = "rating (1-7)";
  c.note = "error bars: " + std::to_string(int(std::lround(a.options.level * 100))) +
           " % t confidence intervals; n = " + std::to_string(a.ratings_used) + " ratings from " +
           std::to_string(a.participants) + " participants";
  c.y_min = 1;
  c.y_max = 7;
  c.y_step = 1;
  for (const auto& f : a.factors) c.groups.emplace_back(study::info(f.factor).label);
  for (size_t ci = 0; ci < a.conditions.size(); ++ci) {
    plot::BarSeries s;
    s.name = a.conditions[ci];
    for (const auto& f : a.factors) {
      const auto& cs = f.conditions[ci];
      const bool has = cs.ci.n > 0;
      s.value.push_back(has ? cs.ci.mean : NAN);
      s.lo.push_back(has && cs.ci.n > 1 ? cs.ci.lo : NAN);
      s.hi.push_back(has && cs.ci.n > 1 ? cs.ci.hi : NAN);
    }
    c.series.push_back(std::move(s));
  }
  return c;
}

struct StudyOptions {
  std::string out, title;
  std::optional<std::string> conditions, attention_answer, level;
  bool per_participant = false;
};

int run_analyze(const fs::path& ratings_path, const StudyOptions& o) {
  study::AnalysisOptions opt;
  if (o.conditions) opt.condition_order = split_list(*o.conditions);
  opt.per_participant = o.per_participant;
  if (o.attention_answer) {
    try {
      size_t used = 0;
      opt.attention_answer = std::stoi(*o.attention_answer, &used);
      if (used != o.attention_answer->size()) throw std::invalid_argument("trailing");
    } catch (const std::exception&) {
      throw UsageError("--attention-answer needs a whole number, got '" + *o.attention_answer + "'");
    }
    if (opt.attention_answer < 1 || opt.attention_answer > study::kLikertPoints)
      throw UsageError("--attention-answer must be 1..7");
  }
  if (o.level) {
    try {
      size_t used = 0;
      opt.level = std::stod(*o.level, &used);
      if (used != o.level->size()) throw std::invalid_argument("trailing");
    } catch (const std::exception&) {
      throw UsageError("--level needs a number, got '" + *o.level + "'");
    }
    if (!(opt.level > 0.5 && opt.level < 1)) throw UsageError("--level must be between 0.5 and 1");
  }
  const fs::path out = o.out.empty()
                           ? ratings_path.parent_path() / (ratings_path.stem().string() + "-analysis")
                           : fs::path(o.out);
  const auto ratings = study::load_ratings(ratings_path);
  const auto a = study::analyze(ratings, opt);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw FileError(out, "cannot create the output folder: " + ec.message());
  const std::string md = study::to_markdown(a);
  upperface::write_file_atomic(out / "report.md", md);
  upperface::write_file_atomic(out / "report.json", study::to_json(a).dump(2) + "\n");
  upperface::write_file_atomic(out / "summary.csv", study::summary_csv(a));
  upperface::write_file_atomic(out / "tests.csv", study::tests_csv(a));
  plot::write_png(plot::render(figure(a, o.title)), out / "ratings.png");
  std::printf("%s\n", md.c_str());
  std::printf("wrote %s/{report.md,report.json,summary.csv,tests.csv,ratings.png}\n", out.string().c_str());
  return 0;
}

int run_prepare(const fs::path& plan_path, const StudyOptions& o) {
  if (o.out.empty()) throw UsageError("study prepare needs -o DIR");
  if (o.conditions || o.attention_answer || o.level || o.per_participant || !o.title.empty())
    throw UsageError(
        "--conditions, --per-participant, --attention-answer, --level and --title belong to study analyze");
  const auto plan = study::load_plan(plan_path);
  const auto stimuli = study::plan_stimuli(plan);
  const auto orders = study::presentation_orders(plan, stimuli);
  study::write_study_files(plan, stimuli, orders, o.out);
  std::printf(
      "plan %s: %zu conditions x %zu IPUs = %zu stimuli; %d participants, %zu trials each "
      "(incl. %d attention checks)\n",
      plan.name.c_str(), plan.conditions.size(), plan.ipus.size(), stimuli.size(), plan.participants,
      orders.participants.front().size(), plan.attention_count);
  if (!orders.position_balanced)
    std::printf(
        "note: %d participants is not a multiple of %d (the Williams square's rows): condition "
        "positions are only approximately balanced\n",
        plan.participants, orders.square_rows);
  std::printf("wrote %s/{plan.json,stimuli.json,orders.csv,questionnaire.csv}\n", o.out.c_str());
  return 0;
}

// Session files named on the command line: files as they are, folders searched (recursively, in
// sorted order) for *.session.json and session.json (what `upperface say` writes).
std::vector<fs::path> find_sessions(const std::vector<std::string>& args) {
  std::vector<fs::path> out;
  for (const auto& a : args) {
    if (fs::is_directory(a)) {
      std::vector<fs::path> found;
      for (const auto& e : fs::recursive_directory_iterator(a))
        if (e.is_regular_file() && (e.path().filename() == "session.json" ||
                                    e.path().filename().string().ends_with(".session.json")))
          found.push_back(e.path());
      if (found.empty()) throw FileError(a, "holds no session.json or *.session.json file");
      std::sort(found.begin(), found.end());
      out.insert(out.end(), found.begin(), found.end());
    } else if (fs::is_regular_file(a)) {
      out.emplace_back(a);
    } else {
      throw FileError(a, "no such session file or folder");
    }
  }
  return out;
}

// The options of `study plan`, read before the positionals (Args reads options first).
struct PlanArgs {
  std::optional<std::string> model, baseline, n, seed, participants, min_s, max_s, name, fps, width, height,
      mouth, corpus, speakers;
  std::vector<std::string> temperatures;
  void read(Args& args) {
    model = args.value({"--model", "-m"});
    baseline = args.value({"--baseline"});
    temperatures = args.values({"--temperature"});
    n = args.value({"--n"});
    seed = args.value({"--seed"});
    participants = args.value({"--participants"});
    min_s = args.value({"--min-s"});
    max_s = args.value({"--max-s"});
    name = args.value({"--name"});
    fps = args.value({"--fps"});
    width = args.value({"--width"});
    height = args.value({"--height"});
    mouth = args.value({"--mouth"});
    corpus = args.value({"--corpus"});
    speakers = args.value({"--speakers"});
  }
  bool any() const {
    return model || baseline || n || seed || participants || min_s || max_s || name || fps || width ||
           height || mouth || !temperatures.empty();
  }
};

double plan_number(const std::optional<std::string>& v, const char* name, double fallback) {
  if (!v) return fallback;
  try {
    size_t used = 0;
    const double x = std::stod(*v, &used);
    if (used == v->size() && std::isfinite(x)) return x;
  } catch (const std::exception&) {
  }
  throw UsageError(std::string(name) + " takes a number, got '" + *v + "'");
}
long plan_integer(const std::optional<std::string>& v, const char* name, long fallback) {
  const double x = plan_number(v, name, double(fallback));
  if (x != std::floor(x) || std::fabs(x) > 1e15)
    throw UsageError(std::string(name) + " takes a whole number");
  return long(x);
}

int run_plan(const PlanArgs& a, const std::optional<std::string>& conditions, const std::string& out,
             const std::vector<std::string>& session_args) {
  if (out.empty()) throw UsageError("study plan needs -o PLAN.json");
  if (session_args.empty() && !a.corpus)
    throw UsageError("study plan needs --corpus DIR or session files or folders");
  if (a.speakers && !a.corpus) throw UsageError("--speakers needs --corpus");
  if (a.speakers && *a.speakers != "si-test" && *a.speakers != "all")
    throw UsageError("--speakers must be si-test or all");
  study::PlanRequest req;
  const auto& model = a.model;
  const auto& baseline = a.baseline;
  const std::string conds = conditions.value_or("");
  const auto& temps = a.temperatures;
  req.n = int(plan_integer(a.n, "--n", 12));
  req.seed = uint64_t(plan_integer(a.seed, "--seed", 42));
  req.participants = int(plan_integer(a.participants, "--participants", 0));
  req.min_s = plan_number(a.min_s, "--min-s", 1.0);
  req.max_s = plan_number(a.max_s, "--max-s", 8.0);
  req.name = a.name.value_or(fs::path(out).stem().string());
  const double fps = plan_number(a.fps, "--fps", 24.0);
  const long width = plan_integer(a.width, "--width", 640), height = plan_integer(a.height, "--height", 480);
  const std::string mouth = a.mouth.value_or("blur");
  if (req.n < 1 || req.n > 10000) throw UsageError("--n must be 1..10000");
  if (!(req.min_s >= 0 && req.max_s > req.min_s)) throw UsageError("--min-s and --max-s: 0 <= min < max");
  req.render = {{"fps", fps}, {"width", width}, {"height", height}, {"mouth", mouth}};
  // Conditions: M, GT and E by default, BASE with --baseline, one sampling variant per --temperature.
  std::vector<std::string> ids = conds.empty() ? std::vector<std::string>{"M", "GT"} : split_list(conds);
  if (conds.empty()) {
    if (baseline) ids.push_back("BASE");
    ids.push_back("E");
  }
  auto abs = [](const std::string& p) { return fs::absolute(p).lexically_normal().string(); };
  for (const auto& id : ids) {
    if (id == "GT") {
      req.conditions.push_back({{"id", "GT"}, {"kind", "ground_truth"}});
    } else if (id == "M" || id == "E") {
      if (!model) throw UsageError("condition " + id + " needs --model CHECKPOINT");
      req.conditions.push_back(
          {{"id", id}, {"kind", id == "M" ? "model" : "mismatched"}, {"model", abs(*model)}});
    } else if (id == "BASE") {
      if (!baseline) throw UsageError("condition BASE needs --baseline CHECKPOINT");
      req.conditions.push_back({{"id", "BASE"}, {"kind", "baseline"}, {"model", abs(*baseline)}});
    } else {
      throw UsageError("--conditions: '" + id +
                       "' is not M, GT, BASE or E (add variants with --temperature)");
    }
  }
  for (const auto& t : temps) {
    if (!model) throw UsageError("--temperature needs --model CHECKPOINT");
    double v = 0;
    try {
      v = std::stod(t);
    } catch (const std::exception&) {
      throw UsageError("--temperature: '" + t + "' is not a number");
    }
    if (!(v > 0 && v <= 10)) throw UsageError("--temperature must be in (0, 10]");
    std::string id = "M_T" + t;
    for (auto& ch : id)
      if (ch == '.') ch = '_';
    req.conditions.push_back({{"id", id},
                              {"kind", "model"},
                              {"label", "M (T = " + t + ")"},
                              {"model", abs(*model)},
                              {"options", {{"temperature", v}}}});
  }
  req.sessions = session_args.empty() ? std::vector<fs::path>{} : find_sessions(session_args);
  if (a.corpus) {
    // A corpus holds features, not sessions: write one per recording beside the plan.
    const fs::path dir = fs::path(out).parent_path() / (fs::path(out).stem().string() + ".sessions");
    const auto made = study::write_corpus_sessions(*a.corpus, dir, a.speakers.value_or("si-test"));
    req.sessions.insert(req.sessions.end(), made.begin(), made.end());
    std::printf("%s: %zu sessions of the corpus's %s speakers\n", dir.c_str(), made.size(),
                a.speakers.value_or("si-test") == "all" ? "" : "SI test");
  }
  const nlohmann::json plan = study::generate_plan(req, out);
  upperface::write_file_atomic(out, plan.dump(2) + "\n");
  const auto p = study::parse_plan(plan, out);
  double lo = 1e9, hi = 0;
  for (const auto& u : p.ipus) {
    lo = std::min(lo, u.duration_s());
    hi = std::max(hi, u.duration_s());
  }
  std::printf("%s: %zu IPUs (%.2f-%.2f s) from %zu sessions x %zu conditions, design %s, %d participants\n",
              out.c_str(), p.ipus.size(), lo, hi, req.sessions.size(), p.conditions.size(),
              p.design == study::Design::Split ? "split" : "full", p.participants);
  return 0;
}

int run_study(Args& args) {
  // Args has no sub-commands: every option of both actions is read first, then the positionals
  // are the action and its file.
  StudyOptions o;
  o.out = args.value_or({"-o", "--output"}, "");
  o.conditions = args.value({"--conditions"});
  o.attention_answer = args.value({"--attention-answer"});
  o.level = args.value({"--level"});
  o.per_participant = args.flag({"--per-participant"});
  o.title = args.value_or({"--title"}, "");
  PlanArgs plan_args;
  plan_args.read(args);
  const auto pos = args.positionals(1, 100000);
  if (pos[0] == "plan") {
    if (o.attention_answer || o.level || o.per_participant || !o.title.empty())
      throw UsageError("--per-participant, --attention-answer, --level and --title belong to study analyze");
    return run_plan(plan_args, o.conditions, o.out, {pos.begin() + 1, pos.end()});
  }
  if (plan_args.any()) throw UsageError("--model, --baseline, --n, ... belong to study plan");
  if (pos[0] != "analyze" && pos[0] != "prepare")
    throw UsageError("unknown action '" + pos[0] + "' (expected plan, prepare or analyze)");
  if (pos.size() != 2) throw UsageError("study " + pos[0] + " needs one file argument");
  return pos[0] == "analyze" ? run_analyze(pos[1], o) : run_prepare(pos[1], o);
}

const char* kUsage =
    "usage: upperface study analyze RATINGS.csv [-o DIR] [--conditions M,GT,BASE,E] [--per-participant]\n"
    "                               [--attention-answer N] [--level 0.95] [--title TEXT]\n"
    "       upperface study prepare PLAN.json -o DIR\n"
    "       upperface study plan (--corpus DIR [--speakers si-test|all] | SESSIONS...) -o PLAN.json\n"
    "                            --model M.safetensors [--baseline B.safetensors]\n"
    "                            [--n 12] [--conditions M,GT,BASE,E] [--temperature T ...] [--seed 42]\n"
    "                            [--participants N] [--min-s 1] [--max-s 8] [--name NAME]\n"
    "                            [--fps 24] [--width 640] [--height 480] [--mouth blur|still|visible]\n"
    "\n"
    "plan: writes a study plan choosing --n IPUs from the sessions (files, or folders searched for\n"
    "  *.session.json and session.json, e.g. `say` outputs) or from a training corpus (--corpus: the\n"
    "  recordings of its SI test speakers, or all, as sessions in PLAN.sessions/), stratified by\n"
    "  duration: the candidates between --min-s and --max-s sorted by duration are cut into equal\n"
    "  strata and one is drawn from each (seeded); with E, n/2 strata of two IPUs of similar length\n"
    "  from different sessions, redrawn until the E pairing exists. Conditions default to M, GT, BASE (with "
    "--baseline) and E;\n"
    "  each --temperature T adds a sampling variant M_T<T>. --participants defaults to the smallest\n"
    "  multiple of the Williams square's rows >= 24 (exact balance). Then: upperface stimuli PLAN.json.\n"
    "\n"
    "analyze: per factor, per-condition means with t intervals, one-way between-subjects ANOVA (F, df,\n"
    "  p, eta squared), Fisher's LSD pairwise t tests, Shapiro-Wilk per condition and Mann-Whitney U\n"
    "  for every pair of conditions. Writes DIR/report.md, report.json, summary.csv, tests.csv and\n"
    "  ratings.png (bars per factor and condition with CI error bars). DIR defaults to\n"
    "  RATINGS-analysis beside the ratings file.\n"
    "  RATINGS.csv: header row, one row per rated video, columns participant, condition and any of\n"
    "  naturalness, coherence, human_likeness, synchronisation, alignment (whole numbers 1..7, empty\n"
    "  or NA when unanswered); optional stimulus, position, kind (trial|attention), expected_answer.\n"
    "  --conditions LIST     order of the conditions in tables and plot (default: first appearance)\n"
    "  --per-participant     analyse each participant's mean per condition instead of each rating\n"
    "  --attention-answer N  instructed answer of attention rows without an expected_answer column;\n"
    "                        participants answering otherwise on any check are excluded\n"
    "  --level L             confidence level of the intervals (default 0.95)\n"
    "  --title TEXT          plot title (say \"synthetic\" here when the ratings are)\n"
    "\n"
    "prepare: validates PLAN.json and writes the study folder without rendering: plan.json (resolved),\n"
    "  stimuli.json (the render job list), orders.csv (per-participant presentation orders) and\n"
    "  questionnaire.csv. `upperface stimuli` does the same and renders the videos.\n";

const Registration reg{
    {"study", "prepare a perception study folder or analyse its ratings", kUsage, &run_study}};

}  // namespace

}  // namespace upperface::cli
