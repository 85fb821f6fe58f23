// Study plan parsing and validation, E pairing, Williams orders, questionnaire, manifest, job runner.
#include "upperface/study/study.hpp"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <cmath>
#include <cstring>
#include <exception>
#include <fstream>
#include <map>
#include <mutex>
#include <numeric>
#include <random>
#include <set>
#include <sstream>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/csv.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/base/sha256.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface::study {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// [SECTION] portable seeded randomness (std distributions are implementation-defined)

uint64_t splitmix(uint64_t x) {
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}
uint64_t mix(uint64_t seed, uint64_t a, uint64_t b = 0) { return splitmix(splitmix(splitmix(seed) ^ a) ^ b); }

struct Rng {
  std::mt19937_64 g;
  explicit Rng(uint64_t s) : g(s) {}
  size_t below(size_t n) {  // uniform in [0, n) via the high half of a 64x64 product
    const uint64_t a = g(), b = n;
    const uint64_t a_lo = a & 0xffffffffu, a_hi = a >> 32, b_lo = b & 0xffffffffu, b_hi = b >> 32;
    const uint64_t lo_lo = a_lo * b_lo, hi_lo = a_hi * b_lo, lo_hi = a_lo * b_hi, hi_hi = a_hi * b_hi;
    const uint64_t cross = (lo_lo >> 32) + (hi_lo & 0xffffffffu) + lo_hi;
    return size_t(hi_hi + (hi_lo >> 32) + (cross >> 32));
  }
  template <class T>
  void shuffle(std::vector<T>& v) {
    for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[below(i)]);
  }
};

// [SECTION] JSON checking with paths in the messages

struct Checker {
  fs::path file;
  [[noreturn]] void fail(const std::string& where, const std::string& what) const {
    throw FileError(file, (where.empty() ? "" : where + ": ") + what);
  }
  const char* type_name(const json& v) const { return v.type_name(); }
  void only_keys(const json& obj, const std::string& where,
                 std::initializer_list<std::string_view> keys) const {
    for (auto it = obj.begin(); it != obj.end(); ++it)
      if (std::find(keys.begin(), keys.end(), it.key()) == keys.end()) {
        std::string list;
        for (auto k : keys) list += (list.empty() ? "" : ", ") + std::string(k);
        fail(where.empty() ? it.key() : where + "." + it.key(),
             "unknown key (expected one of: " + list + ")");
      }
  }
  const json* find(const json& obj, const char* key) const {
    auto it = obj.find(key);
    return it == obj.end() ? nullptr : &*it;
  }
  std::string at(const std::string& where, const char* key) const {
    return where.empty() ? key : where + "." + key;
  }
  std::string str(const json& obj, const char* key, const std::string& where,
                  std::optional<std::string> fallback = std::nullopt) const {
    const json* v = find(obj, key);
    if (!v) {
      if (fallback) return *fallback;
      fail(at(where, key), "missing");
    }
    if (!v->is_string()) fail(at(where, key), std::string("must be a string, got ") + type_name(*v));
    return v->get<std::string>();
  }
  double num(const json& obj, const char* key, const std::string& where, std::optional<double> fallback,
             double lo, double hi) const {
    const json* v = find(obj, key);
    if (!v) {
      if (fallback) return *fallback;
      fail(at(where, key), "missing");
    }
    if (!v->is_number()) fail(at(where, key), std::string("must be a number, got ") + type_name(*v));
    const double d = v->get<double>();
    if (!(d >= lo && d <= hi)) {
      std::ostringstream os;
      os << "must be in [" << lo << ", " << hi << "], got " << d;
      fail(at(where, key), os.str());
    }
    return d;
  }
  long integer(const json& obj, const char* key, const std::string& where, std::optional<long> fallback,
               long lo, long hi) const {
    const json* v = find(obj, key);
    if (!v) {
      if (fallback) return *fallback;
      fail(at(where, key), "missing");
    }
    if (!v->is_number_integer())
      fail(at(where, key), std::string("must be a whole number, got ") + v->dump());
    const long d = v->get<long>();
    if (d < lo || d > hi)
      fail(at(where, key),
           "must be in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " + std::to_string(d));
    return d;
  }
  const json& object(const json& obj, const char* key, const std::string& where) const {
    const json* v = find(obj, key);
    if (!v) fail(at(where, key), "missing");
    if (!v->is_object()) fail(at(where, key), std::string("must be an object, got ") + type_name(*v));
    return *v;
  }
  const json& array(const json& obj, const char* key, const std::string& where) const {
    const json* v = find(obj, key);
    if (!v) fail(at(where, key), "missing");
    if (!v->is_array()) fail(at(where, key), std::string("must be an array, got ") + type_name(*v));
    return *v;
  }
};

// Loads a session for the plan; its problems are nested under the plan's key path.
Session checked_session(const Checker& ck, const std::string& where, const fs::path& path, bool needs_gt) {
  Session s;
  try {
    s = load_session(path);
  } catch (const std::exception&) {
    std::throw_with_nested(FileError(ck.file, where + ": not a usable session"));
  }
  if (needs_gt && !s.ground_truth)
    ck.fail(where,
            "the plan has a ground_truth condition but session " + path.string() + " has no ground truth");
  return s;
}

bool valid_id(std::string_view s) {
  if (s.empty() || s.size() > 64) return false;
  for (char c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.')) return false;
  return s.find("__") == std::string_view::npos && s[0] != '.' && s[0] != '-';
}

// Durations and percentages in the plan's files (always finite: the plan checks them).
std::string fmt(double v, int prec = 3) { return fixed_number(v, prec); }

std::string participant_id(size_t p) {
  std::string s = std::to_string(p + 1);
  while (s.size() < 3) s.insert(s.begin(), '0');
  s.insert(s.begin(), 'P');
  return s;
}

}  // namespace

// [SECTION] factors and kinds

std::optional<Factor> factor_from_name(std::string_view s) {
  std::string norm;
  for (char c : s) {
    if (c == '-' || c == ' ' || c == '_') continue;
    norm += char(std::tolower(static_cast<unsigned char>(c)));
  }
  if (norm == "synchronization") norm = "synchronisation";
  for (const auto& f : kFactorTable) {
    std::string key;
    for (char c : f.key)
      if (c != '_') key += c;
    if (norm == key) return f.factor;
  }
  return std::nullopt;
}

std::string_view kind_name(ConditionKind k) {
  switch (k) {
    case ConditionKind::Model:
      return "model";
    case ConditionKind::GroundTruth:
      return "ground_truth";
    case ConditionKind::Baseline:
      return "baseline";
    case ConditionKind::Mismatched:
      return "mismatched";
  }
  return "?";
}

size_t Plan::condition_index(std::string_view id) const {
  for (size_t i = 0; i < conditions.size(); ++i)
    if (conditions[i].id == id) return i;
  throw Error("the plan has no condition '" + std::string(id) + "'");
}

// [SECTION] plan parsing

namespace {

// Whether p is a regular file; false also when the file system cannot look it up (a name longer
// than it allows, a loop of links), so that the plan's error names the path instead of throwing.
bool regular_file(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

// The plan's scalar settings: name, seed, participants, design, render, pairing, attention checks
// (the attention condition's id is returned: it is checked once the conditions are known).
std::string parse_settings(const Checker& ck, const json& j, const fs::path& file, Plan& plan) {
  std::string attn_condition;
  plan.name = ck.str(j, "name", "", file.stem().string());
  if (const json* s = ck.find(j, "seed")) {
    if (!s->is_number_integer() || (!s->is_number_unsigned() && s->get<long long>() < 0))
      ck.fail("seed", "must be a non-negative whole number, got " + s->dump());
    plan.seed = s->is_number_unsigned() ? s->get<uint64_t>() : uint64_t(s->get<long long>());
  }
  plan.participants = int(ck.integer(j, "participants", "", std::nullopt, 1, 100000));
  const std::string design = ck.str(j, "design", "", std::string("split"));
  if (design == "split")
    plan.design = Design::Split;
  else if (design == "full")
    plan.design = Design::Full;
  else
    ck.fail("design", "must be \"split\" or \"full\", got \"" + design + "\"");

  if (const json* r = ck.find(j, "render")) {
    if (!r->is_object()) ck.fail("render", "must be an object");
    ck.only_keys(*r, "render", {"fps", "width", "height", "mouth"});
    plan.fps = ck.num(*r, "fps", "render", 24.0, 1.0, 240.0);
    plan.width = int(ck.integer(*r, "width", "render", 640, 16, 7680));
    plan.height = int(ck.integer(*r, "height", "render", 480, 16, 4320));
    plan.mouth = ck.str(*r, "mouth", "render", std::string("blur"));
    if (plan.mouth != "blur" && plan.mouth != "still" && plan.mouth != "visible")
      ck.fail("render.mouth", "must be \"blur\", \"still\" or \"visible\", got \"" + plan.mouth + "\"");
  }
  if (const json* p = ck.find(j, "pairing")) {
    if (!p->is_object()) ck.fail("pairing", "must be an object");
    ck.only_keys(*p, "pairing", {"tolerance"});
    plan.pairing_tolerance = ck.num(*p, "tolerance", "pairing", 0.10, 0.0, 1.0);
  }
  if (const json* a = ck.find(j, "attention_checks")) {
    if (!a->is_object()) ck.fail("attention_checks", "must be an object");
    ck.only_keys(*a, "attention_checks", {"count", "answer", "condition"});
    plan.attention_count = int(ck.integer(*a, "count", "attention_checks", 2, 0, 20));
    plan.attention_answer = int(ck.integer(*a, "answer", "attention_checks", 2, 1, kLikertPoints));
    attn_condition = ck.str(*a, "condition", "attention_checks", std::string());
  }
  return attn_condition;
}

// "conditions": 2 to 26, unique ids, model files resolved against the plan's folder.
void parse_conditions(const Checker& ck, const json& j, const fs::path& base, Plan& plan) {
  const json& conds = ck.array(j, "conditions", "");
  if (conds.size() < 2)
    ck.fail("conditions", "a study needs at least 2 conditions, got " + std::to_string(conds.size()));
  if (conds.size() > 26) ck.fail("conditions", "at most 26 conditions, got " + std::to_string(conds.size()));
  std::set<std::string> seen;
  for (size_t i = 0; i < conds.size(); ++i) {
    const std::string where = "conditions[" + std::to_string(i) + "]";
    const json& c = conds[i];
    if (!c.is_object()) ck.fail(where, "must be an object");
    ck.only_keys(c, where, {"id", "kind", "label", "model", "options"});
    Condition cond;
    cond.id = ck.str(c, "id", where);
    if (!valid_id(cond.id))
      ck.fail(where + ".id", "\"" + cond.id + "\" must be 1-64 letters, digits, '_', '.' or '-' (no \"__\")");
    if (!seen.insert(cond.id).second) ck.fail(where + ".id", "duplicate condition id \"" + cond.id + "\"");
    const std::string kind = ck.str(c, "kind", where);
    if (kind == "model")
      cond.kind = ConditionKind::Model;
    else if (kind == "ground_truth")
      cond.kind = ConditionKind::GroundTruth;
    else if (kind == "baseline")
      cond.kind = ConditionKind::Baseline;
    else if (kind == "mismatched")
      cond.kind = ConditionKind::Mismatched;
    else
      ck.fail(where + ".kind", "must be model, ground_truth, baseline or mismatched, got \"" + kind + "\"");
    cond.label = ck.str(c, "label", where, cond.id);
    if (cond.kind == ConditionKind::GroundTruth) {
      if (ck.find(c, "model")) ck.fail(where + ".model", "a ground_truth condition takes no model");
    } else {
      const fs::path m = ck.str(c, "model", where);
      cond.model = (m.is_absolute() ? m : base / m).lexically_normal();
      if (!regular_file(cond.model))
        ck.fail(where + ".model", "model file " + cond.model.string() + " does not exist");
    }
    if (const json* o = ck.find(c, "options")) {
      if (!o->is_object()) ck.fail(where + ".options", "must be an object");
      cond.options = *o;
    }
    plan.conditions.push_back(std::move(cond));
  }
}

// "ipus": the listed IPUs, each with a session and/or an audio file. Their ids go into `seen`.
void parse_listed_ipus(const Checker& ck, const json& j, const fs::path& base, bool needs_gt, Plan& plan,
                       std::set<std::string>& seen) {
  static const json kEmpty = json::array();
  if (!ck.find(j, "ipus") && !ck.find(j, "sessions"))
    ck.fail("", "no IPUs: give \"ipus\" and/or \"sessions\"");
  const json& ipus = ck.find(j, "ipus") ? ck.array(j, "ipus", "") : kEmpty;
  if (ipus.size() > 100000) ck.fail("ipus", "too many IPUs (" + std::to_string(ipus.size()) + ")");
  for (size_t i = 0; i < ipus.size(); ++i) {
    const std::string where = "ipus[" + std::to_string(i) + "]";
    const json& u = ipus[i];
    if (!u.is_object()) ck.fail(where, "must be an object");
    ck.only_keys(u, where, {"id", "session", "audio", "utterance", "start_s", "end_s"});
    PlanIpu ipu;
    ipu.id = ck.str(u, "id", where);
    if (!valid_id(ipu.id))
      ck.fail(where + ".id", "\"" + ipu.id + "\" must be 1-64 letters, digits, '_', '.' or '-' (no \"__\")");
    if (!seen.insert(ipu.id).second) ck.fail(where + ".id", "duplicate IPU id \"" + ipu.id + "\"");
    // At least one of session (what the renderer reads) and audio (for external render commands).
    for (const char* key : {"session", "audio"}) {
      if (!ck.find(u, key)) continue;
      const fs::path s = ck.str(u, key, where);
      const fs::path resolved = (s.is_absolute() ? s : base / s).lexically_normal();
      if (!regular_file(resolved))
        ck.fail(where + "." + key, std::string(key) + " file " + resolved.string() + " does not exist");
      (std::string_view(key) == "session" ? ipu.session : ipu.audio) = resolved;
    }
    if (ipu.session.empty() && ipu.audio.empty())
      ck.fail(where, "needs a session (or at least an audio) file");
    if (!ipu.session.empty()) {
      const Session sess = checked_session(ck, where + ".session", ipu.session, needs_gt);
      if (ipu.audio.empty()) ipu.audio = sess.audio;
    }
    ipu.utterance = ck.str(u, "utterance", where, ipu.id);
    ipu.start_s = ck.num(u, "start_s", where, std::nullopt, 0.0, 1e6);
    ipu.end_s = ck.num(u, "end_s", where, std::nullopt, 0.0, 1e6);
    if (!(ipu.end_s > ipu.start_s)) ck.fail(where, "end_s must be after start_s");
    if (ipu.duration_s() > 600) ck.fail(where, "an IPU longer than 10 minutes is not a stimulus");
    plan.ipus.push_back(std::move(ipu));
  }
}

// "sessions" (with "select"): every IPU of the listed sessions whose duration is within
// select.min_s..max_s, named after the session file (or its folder for DIR/session.json).
void parse_session_ipus(const Checker& ck, const json& j, const fs::path& file, bool needs_gt, Plan& plan,
                        std::set<std::string>& seen) {
  const fs::path base = file.parent_path();
  double min_s = 1.0, max_s = 600.0;
  if (const json* sel = ck.find(j, "select")) {
    if (!sel->is_object()) ck.fail("select", "must be an object");
    ck.only_keys(*sel, "select", {"min_s", "max_s"});
    min_s = ck.num(*sel, "min_s", "select", 1.0, 0.0, 600.0);
    max_s = ck.num(*sel, "max_s", "select", 600.0, 0.0, 600.0);
    if (max_s < min_s) ck.fail("select", "max_s is below min_s");
  }
  if (const json* ss = ck.find(j, "sessions")) {
    if (!ss->is_array()) ck.fail("sessions", "must be an array of session file paths");
    for (size_t i = 0; i < ss->size(); ++i) {
      const std::string where = "sessions[" + std::to_string(i) + "]";
      if (!(*ss)[i].is_string()) ck.fail(where, "must be a session file path");
      const fs::path sp = (*ss)[i].get<std::string>();
      const fs::path resolved = (sp.is_absolute() ? sp : base / sp).lexically_normal();
      if (!regular_file(resolved))
        ck.fail(where, "session file " + resolved.string() + " does not exist");
      const Session sess = checked_session(ck, where, resolved, needs_gt);
      std::vector<Ipu> found;
      try {
        found = segment_ipus(read_words(sess.words.path, sess.words.tier));
      } catch (const std::exception&) {
        std::throw_with_nested(FileError(file, where + ": cannot segment the session's words into IPUs"));
      }
      std::string stem = resolved.filename().string();
      for (const char* ext : {".json", ".session"})
        if (stem.size() > std::strlen(ext) && stem.ends_with(ext))
          stem.resize(stem.size() - std::strlen(ext));
      // `upperface say` writes DIR/session.json: name its IPUs after the folder instead.
      if (stem == "session" && !resolved.parent_path().filename().empty())
        stem = resolved.parent_path().filename().string();
      for (size_t q = 0; q < found.size(); ++q) {
        if (found[q].duration_s() < min_s || found[q].duration_s() > max_s) continue;
        PlanIpu ipu;
        ipu.id = stem + "_" + std::to_string(q + 1);
        if (!valid_id(ipu.id))
          ck.fail(where, "the session's file name gives the IPU id \"" + ipu.id + "\", not a valid id");
        if (!seen.insert(ipu.id).second) ck.fail(where, "IPU id \"" + ipu.id + "\" is already used");
        ipu.session = resolved;
        ipu.audio = sess.audio;
        ipu.utterance = resolved.string();
        ipu.start_s = found[q].start_s;
        ipu.end_s = found[q].end_s;
        plan.ipus.push_back(std::move(ipu));
      }
    }
  }
}

// The checks across the parts (enough IPUs for the design, the attention condition and count),
// then the audio pairing of mismatched conditions, which must exist before any rendering starts.
void check_plan(const Checker& ck, const std::string& attn_condition, Plan& plan) {
  if (plan.ipus.empty()) ck.fail("ipus", "no IPUs (none listed, or no session IPU passes select)");

  const size_t k = plan.conditions.size(), n = plan.ipus.size();
  if (n < k)
    ck.fail("ipus", std::to_string(n) + " IPUs for " + std::to_string(k) +
                        " conditions: every block shows each condition on a different IPU, so at least " +
                        std::to_string(k) + " IPUs are needed");
  if (plan.design == Design::Split && n % k != 0)
    ck.fail("ipus", std::to_string(n) + " IPUs is not a multiple of the " + std::to_string(k) +
                        " conditions (design \"split\" shows each participant every IPU once, each condition "
                        "equally often); add or drop IPUs, or use design \"full\"");
  if (attn_condition.empty()) {
    plan.attention_condition = plan.conditions.front().id;
    for (const auto& c : plan.conditions)
      if (c.kind == ConditionKind::GroundTruth) {
        plan.attention_condition = c.id;
        break;
      }
  } else {
    if (std::none_of(plan.conditions.begin(), plan.conditions.end(),
                     [&](const Condition& c) { return c.id == attn_condition; }))
      ck.fail("attention_checks.condition", "no condition \"" + attn_condition + "\"");
    plan.attention_condition = attn_condition;
  }
  const size_t trials = plan.design == Design::Split ? n : n * k;
  if (plan.attention_count > 0 && size_t(plan.attention_count) * 2 > trials)
    ck.fail("attention_checks.count", std::to_string(plan.attention_count) + " attention checks among only " +
                                          std::to_string(trials) + " trials: use at most one per two trials");
  // The pairing must exist before any rendering starts.
  if (std::any_of(plan.conditions.begin(), plan.conditions.end(),
                  [](const Condition& c) { return c.kind == ConditionKind::Mismatched; }))
    pair_audio_donors(plan);
}

}  // namespace

Plan parse_plan(const json& j, const fs::path& file) {
  const Checker ck{file};
  if (!j.is_object()) ck.fail("", std::string("a study plan must be a JSON object, got ") + j.type_name());
  ck.only_keys(j, "",
               {"format", "version", "name", "seed", "participants", "design", "render", "pairing",
                "attention_checks", "conditions", "ipus", "sessions", "select"});
  if (ck.str(j, "format", "", std::string("upperface-study-plan")) != "upperface-study-plan")
    ck.fail("format", "must be \"upperface-study-plan\"");
  if (ck.integer(j, "version", "", 1, 1, 1000) != 1)
    ck.fail("version", "unsupported (this build reads version 1)");
  Plan plan;
  plan.file = file;
  const fs::path base = file.parent_path();
  const std::string attn_condition = parse_settings(ck, j, file, plan);
  parse_conditions(ck, j, base, plan);
  const bool needs_gt = std::any_of(plan.conditions.begin(), plan.conditions.end(),
                                    [](const Condition& c) { return c.kind == ConditionKind::GroundTruth; });
  std::set<std::string> seen;
  parse_listed_ipus(ck, j, base, needs_gt, plan, seen);
  parse_session_ipus(ck, j, file, needs_gt, plan, seen);
  check_plan(ck, attn_condition, plan);
  return plan;
}

Plan load_plan(const fs::path& file) {
  std::ifstream f(file, std::ios::binary);
  if (!f) throw FileError(file, "cannot open the study plan");
  std::stringstream ss;
  ss << f.rdbuf();
  if (ss.str().empty()) throw FileError(file, "the study plan is empty");
  const json j = parse_json(ss.str(), file);
  return with_json_errors(file, [&] { return parse_plan(j, file); });
}

// [SECTION] generating a plan

namespace {
std::vector<fs::path> corpus_sessions(const json& m, const fs::path& mf, const fs::path& out_dir,
                                      const std::string& speakers);
}  // namespace

std::vector<fs::path> write_corpus_sessions(const fs::path& corpus_dir, const fs::path& out_dir,
                                            const std::string& speakers) {
  const fs::path mf = corpus_dir / "manifest.json";
  if (speakers != "si-test" && speakers != "all")
    throw Error("corpus speakers must be si-test or all, got '" + speakers + "'");
  if (!fs::exists(mf)) throw FileError(mf, "cannot open the corpus manifest");
  const json m = read_json_file(mf);
  return with_json_errors(mf, [&] { return corpus_sessions(m, mf, out_dir, speakers); });
}

namespace {
std::vector<fs::path> corpus_sessions(const json& m, const fs::path& mf, const fs::path& out_dir,
                                      const std::string& speakers) {
  if (!m.is_object() || m.value("format", "") != "upperface-corpus" || !m.contains("recordings") ||
      !m["recordings"].is_array())
    throw FileError(mf, "not an upperface corpus manifest (format \"upperface-corpus\" with \"recordings\")");
  std::set<std::string> wanted;
  if (speakers == "si-test") {
    const json* si = m.contains("splits") && m["splits"].contains("si") ? &m["splits"]["si"] : nullptr;
    if (!si || !si->contains("test_speakers") || !(*si)["test_speakers"].is_array() ||
        (*si)["test_speakers"].empty())
      throw FileError(mf, "splits.si has no test_speakers (a corpus of fewer than three speakers); use all");
    for (const auto& s : (*si)["test_speakers"]) wanted.insert(s.get<std::string>());
  }
  std::vector<fs::path> out;
  fs::create_directories(out_dir);
  for (size_t i = 0; i < m["recordings"].size(); ++i) {
    const json& r = m["recordings"][i];
    const std::string where = "recordings[" + std::to_string(i) + "]";
    try {
      const std::string id = r.at("id"), speaker = r.at("speaker");
      if (!wanted.empty() && !wanted.count(speaker)) continue;
      const json& in = r.at("inputs");
      auto path_of = [&](const char* key) {
        if (!in.contains(key) || !in[key].is_object())
          throw FileError(mf, where + ".inputs." + key + ": missing");
        return fs::path(in[key].at("path").get<std::string>());
      };
      Session s;
      s.name = id + " (" + speaker + ")";
      s.audio = path_of("audio");
      s.words.path = path_of("words");
      s.words.tier = in.value("words_tier", "words");
      s.ground_truth =
          SessionGroundTruth{path_of("openface"), in.value("synthetic", r.value("synthetic", false))};
      const fs::path sp = out_dir / (id + ".session.json");
      save_session(s, sp);
      out.push_back(sp);
    } catch (const json::exception& e) {
      throw FileError(mf, where + ": " + e.what());
    }
  }
  if (out.empty()) throw FileError(mf, "no recording of the chosen speakers");
  return out;
}
}  // namespace

json generate_plan(const PlanRequest& req, const fs::path& plan_file) {
  if (req.n < 1 || req.n > 10000) throw FileError(plan_file, "the number of IPUs must be 1..10000");
  if (req.sessions.empty()) throw FileError(plan_file, "no sessions to choose IPUs from");
  // Exact position balance needs a multiple of the square's rows (k for even k, 2k for odd k).
  const int k_all = int(req.conditions.size()), rows = k_all % 2 ? 2 * k_all : k_all;
  const int participants = req.participants > 0
                               ? req.participants
                               : std::max(1, rows) * ((24 + std::max(1, rows) - 1) / std::max(1, rows));
  json base = {{"format", "upperface-study-plan"},
               {"version", 1},
               {"name", req.name},
               {"seed", req.seed},
               {"participants", participants},
               {"render", req.render},
               {"conditions", req.conditions}};
  // Candidates: every IPU of the sessions within the durations (the E pairing is checked later,
  // on the chosen subset, so the candidate pass leaves E out).
  json cand_plan = base;
  cand_plan["design"] = "full";
  cand_plan["attention_checks"] = {{"count", 0}};
  json non_e = json::array();
  for (const auto& c : req.conditions)
    if (c.value("kind", "") != "mismatched") non_e.push_back(c);
  const bool has_e = non_e.size() != req.conditions.size();
  if (!non_e.empty()) cand_plan["conditions"] = non_e;
  json sessions = json::array();
  for (const auto& s : req.sessions) sessions.push_back(fs::absolute(s).lexically_normal().string());
  cand_plan["sessions"] = sessions;
  cand_plan["select"] = {{"min_s", req.min_s}, {"max_s", req.max_s}};
  Plan cands;
  try {
    cands = parse_plan(cand_plan, plan_file);
  } catch (const FileError& e) {
    // A session too short for every condition is still an error about the request.
    if (std::string(e.what()).find("IPUs for") == std::string::npos) throw;
    throw FileError(plan_file, "too few IPUs in the sessions between " + std::to_string(req.min_s) + " and " +
                                   std::to_string(req.max_s) + " s (" + e.what() + ")");
  }
  const size_t N = cands.ipus.size(), n = size_t(req.n);
  if (N < n)
    throw FileError(plan_file, "the sessions have " + std::to_string(N) + " IPUs between " +
                                   std::to_string(req.min_s) + " and " + std::to_string(req.max_s) +
                                   " s, fewer than the " + std::to_string(n) + " asked for");
  std::vector<size_t> order(N);
  std::iota(order.begin(), order.end(), size_t(0));
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return cands.ipus[a].duration_s() < cands.ipus[b].duration_s();
  });
  const size_t k = req.conditions.size();
  Rng rng(mix(req.seed, 0x9A));
  std::string last_error;
  for (int attempt = 0; attempt < (has_e ? 200 : 1); ++attempt) {
    json ipus = json::array();
    auto add = [&](const PlanIpu& u) {
      ipus.push_back({{"id", u.id},
                      {"session", u.session.string()},
                      {"utterance", u.utterance},
                      {"start_s", u.start_s},
                      {"end_s", u.end_s}});
    };
    // Without E: n strata, one IPU each. With E: ceil(n / 2) strata, two IPUs each, the second
    // from another utterance with the nearest duration, so that every IPU has a donor of similar
    // length among the chosen ones.
    const size_t strata = has_e ? (n + 1) / 2 : n;
    for (size_t s = 0; s < strata && ipus.size() < n; ++s) {
      const size_t lo = s * N / strata, hi = (s + 1) * N / strata;  // stratum s of the sorted candidates
      const size_t first = order[lo + rng.below(hi - lo)];
      add(cands.ipus[first]);
      if (!has_e || ipus.size() == n) continue;
      size_t best = N;
      double best_gap = 1e18;
      uint64_t best_key = 0;
      for (size_t q = lo; q < hi; ++q) {
        const PlanIpu& c = cands.ipus[order[q]];
        if (order[q] == first) continue;
        // Another utterance first (E never pairs within one); the same one only as a last resort.
        const double gap = std::fabs(c.duration_s() - cands.ipus[first].duration_s()) +
                           (c.utterance == cands.ipus[first].utterance ? 1e9 : 0.0);
        const uint64_t key = rng.g();  // seeded tie-break
        if (gap < best_gap - 1e-9 || (std::fabs(gap - best_gap) <= 1e-9 && key < best_key)) {
          best = order[q];
          best_gap = gap;
          best_key = key;
        }
      }
      if (best < N) add(cands.ipus[best]);
    }
    json out = base;
    out["design"] = k > 0 && n % k == 0 ? "split" : "full";
    out["ipus"] = ipus;
    try {
      parse_plan(out, plan_file);  // validates, including the E pairing
      return out;
    } catch (const FileError& e) {
      last_error = e.what();
      if (!has_e) throw;
    }
  }
  throw FileError(plan_file, "no draw of " + std::to_string(n) +
                                 " IPUs in 200 tries has an E pairing (widen the durations, add sessions or "
                                 "raise the tolerance); last: " +
                                 last_error);
}

// [SECTION] pairing and stimuli

std::vector<size_t> pair_audio_donors(const Plan& plan) {
  const size_t n = plan.ipus.size();
  constexpr size_t none = size_t(-1);
  Rng rng(mix(plan.seed, 0xE));
  std::vector<uint64_t> key(n);
  for (auto& k : key) k = rng.g();
  std::vector<std::vector<size_t>> cand(n);
  for (size_t i = 0; i < n; ++i) {
    const double di = plan.ipus[i].duration_s();
    for (size_t j = 0; j < n; ++j) {
      if (j == i || plan.ipus[j].utterance == plan.ipus[i].utterance) continue;
      if (std::fabs(plan.ipus[j].duration_s() - di) <= plan.pairing_tolerance * di + 1e-9)
        cand[i].push_back(j);
    }
    std::sort(cand[i].begin(), cand[i].end(), [&](size_t a, size_t b) {
      const double da = std::fabs(plan.ipus[a].duration_s() - di),
                   db = std::fabs(plan.ipus[b].duration_s() - di);
      return da != db ? da < db : key[a] < key[b];
    });
  }
  std::vector<size_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = i;
  rng.shuffle(order);
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return cand[a].size() < cand[b].size(); });
  std::vector<size_t> donor_of(n, none), owner(n, none);
  std::vector<char> visited(n);
  std::function<bool(size_t)> augment = [&](size_t i) {
    for (size_t j : cand[i]) {
      if (visited[j]) continue;
      visited[j] = 1;
      if (owner[j] == none || augment(owner[j])) {
        owner[j] = i;
        donor_of[i] = j;
        return true;
      }
    }
    return false;
  };
  for (size_t i : order) {
    std::fill(visited.begin(), visited.end(), 0);
    augment(i);
  }
  std::string missing;
  int count = 0;
  for (size_t i = 0; i < n; ++i)
    if (donor_of[i] == none) {
      if (++count <= 5)
        missing += (missing.empty() ? "" : ", ") + plan.ipus[i].id + " (" +
                   fmt(plan.ipus[i].duration_s(), 2) + " s)";
    }
  if (count > 0)
    throw FileError(plan.file, "pairing: " + std::to_string(count) +
                                   " IPU(s) have no audio donor from another "
                                   "utterance within " +
                                   fmt(plan.pairing_tolerance * 100, 0) +
                                   " % of their duration, none reused: " + missing +
                                   (count > 5 ? ", ..." : "") +
                                   "; add IPUs of similar length or widen pairing.tolerance");
  return donor_of;
}

std::vector<Stimulus> plan_stimuli(const Plan& plan) {
  std::vector<size_t> donors;
  for (const auto& c : plan.conditions)
    if (c.kind == ConditionKind::Mismatched) {
      donors = pair_audio_donors(plan);
      break;
    }
  std::vector<Stimulus> out;
  for (size_t c = 0; c < plan.conditions.size(); ++c)
    for (size_t i = 0; i < plan.ipus.size(); ++i) {
      Stimulus s;
      s.condition = c;
      s.source_ipu = i;
      s.audio_ipu = plan.conditions[c].kind == ConditionKind::Mismatched ? donors[i] : i;
      s.duration_s = std::min(plan.ipus[i].duration_s(), plan.ipus[s.audio_ipu].duration_s());
      s.id = plan.conditions[c].id + "__" + plan.ipus[i].id;
      s.file = "stimuli/" + s.id + ".mp4";
      out.push_back(std::move(s));
    }
  return out;
}

// [SECTION] orders

std::vector<std::vector<int>> williams_square(int k) {
  if (k < 1) throw Error("Williams square needs at least one condition");
  std::vector<int> first(static_cast<size_t>(k));
  for (int i = 1; i < k; ++i) first[size_t(i)] = (i % 2 == 1) ? (i + 1) / 2 : k - i / 2;  // 0 1 k-1 2 k-2 ...
  std::vector<std::vector<int>> rows;
  for (int r = 0; r < k; ++r) {
    std::vector<int> row(static_cast<size_t>(k));
    for (int c = 0; c < k; ++c) row[size_t(c)] = (first[size_t(c)] + r) % k;
    rows.push_back(row);
  }
  if (k % 2 == 1 && k > 1)
    for (int r = 0; r < k; ++r) rows.emplace_back(rows[size_t(r)].rbegin(), rows[size_t(r)].rend());
  return rows;
}

Orders presentation_orders(const Plan& plan, const std::vector<Stimulus>& stimuli) {
  const size_t k = plan.conditions.size(), n = plan.ipus.size();
  if (stimuli.size() != k * n) throw Error("presentation orders: the stimuli do not match the plan");
  const auto W = williams_square(int(k));
  const size_t R = W.size();
  Rng rng(mix(plan.seed, 0x0D));
  std::vector<size_t> perm(n);
  for (size_t i = 0; i < n; ++i) perm[i] = i;
  rng.shuffle(perm);
  const size_t blocks = plan.design == Design::Split ? n / k : n;
  const size_t attn_c = plan.condition_index(plan.attention_condition);
  Orders out;
  out.square_rows = int(R);
  out.position_balanced = size_t(plan.participants) % R == 0;
  for (size_t p = 0; p < size_t(plan.participants); ++p) {
    Rng rp(mix(plan.seed, 0x0D, p + 1));
    std::vector<size_t> slots(blocks);
    for (size_t b = 0; b < blocks; ++b) slots[b] = b;
    rp.shuffle(slots);
    std::vector<Trial> trials;
    for (size_t s = 0; s < blocks; ++s) {
      const size_t b = slots[s];
      const auto& row = W[(p + s) % R];
      for (size_t col = 0; col < k; ++col) {
        const size_t c = size_t(row[col]);
        // split: block b holds IPUs b*k .. b*k+k-1, rotated over conditions by participant;
        // full: condition c of block b shows IPU b+c (so each participant sees every pair once).
        const size_t ipu = plan.design == Design::Split ? perm[b * k + (c + p) % k] : perm[(b + c) % n];
        trials.push_back(Trial{false, c * n + ipu, 0});
      }
    }
    // Attention checks at evenly spaced, jittered positions, never first.
    const size_t T = trials.size(), m = size_t(plan.attention_count);
    std::vector<size_t> at;
    for (size_t i = 1; i <= m; ++i) {
      const size_t gap = T / (m + 1);
      const size_t jitter = gap >= 3 ? rp.below(gap / 2 + 1) : 0;
      at.push_back(std::clamp<size_t>(i * T / (m + 1) + jitter, 1, T));
    }
    for (size_t i = m; i-- > 0;) {
      const size_t ipu = rp.below(n);
      trials.insert(trials.begin() + long(at[i]), Trial{true, attn_c * n + ipu, plan.attention_answer});
    }
    out.participants.push_back(std::move(trials));
  }
  return out;
}

// [SECTION] files

std::string questionnaire_csv(const Plan& plan) {
  std::string s = "question_id,factor,type,text,scale_min,scale_max";
  for (int i = 1; i <= kLikertPoints; ++i) s += ",label_" + std::to_string(i);
  s += "\n";
  int q = 1;
  for (const auto& f : kFactorTable) {
    s += "Q";
    s += std::to_string(q++);
    s += ',';
    s += f.key;
    s += ",likert7,";
    s += csv_field(f.statement);
    s += ",1,";
    s += std::to_string(kLikertPoints);
    for (auto l : kLikertLabels) {
      s += ',';
      s += csv_field(l);
    }
    s += '\n';
  }
  const std::string answer = std::to_string(plan.attention_answer);
  s += "ATTN,attention_check,instruction," +
       csv_field("Attention check: for this video, please answer " + answer + " (" +
                 std::string(kLikertLabels[size_t(plan.attention_answer - 1)]) + ") to every question.") +
       "," + answer + "," + answer;
  for (int i = 0; i < kLikertPoints; ++i) s += ",";
  return s + "\n";
}

std::string orders_csv(const Plan& plan, const std::vector<Stimulus>& stimuli, const Orders& orders) {
  std::string s =
      "participant,position,kind,stimulus,condition,file,source_ipu,audio_ipu,duration_s,expected_answer\n";
  for (size_t p = 0; p < orders.participants.size(); ++p) {
    int pos = 1;
    for (const auto& t : orders.participants[p]) {
      const Stimulus& st = stimuli[t.stimulus];
      s += participant_id(p) + "," + std::to_string(pos++) + "," + (t.attention ? "attention" : "trial") +
           "," + csv_field(st.id) + "," + csv_field(plan.conditions[st.condition].id) + "," +
           csv_field(st.file) + "," + csv_field(plan.ipus[st.source_ipu].id) + "," +
           csv_field(plan.ipus[st.audio_ipu].id) + "," + fmt(st.duration_s) + "," +
           (t.attention ? std::to_string(t.expected_answer) : "") + "\n";
    }
  }
  return s;
}

json stimuli_json(const Plan& plan, const std::vector<Stimulus>& stimuli) {
  json list = json::array();
  for (const auto& s : stimuli) {
    const auto& c = plan.conditions[s.condition];
    const auto& src = plan.ipus[s.source_ipu];
    const auto& aud = plan.ipus[s.audio_ipu];
    auto side = [](const PlanIpu& u) {
      json o = {{"ipu", u.id}, {"session", u.session.string()}, {"start_s", u.start_s}, {"end_s", u.end_s}};
      if (!u.audio.empty()) o["audio"] = u.audio.string();
      return o;
    };
    list.push_back({{"id", s.id},
                    {"file", s.file},
                    {"condition", c.id},
                    {"kind", kind_name(c.kind)},
                    {"model", c.model.string()},
                    {"options", c.options},
                    {"duration_s", s.duration_s},
                    {"source", side(src)},
                    {"audio", side(aud)}});
  }
  return {
      {"format", "upperface-study-stimuli"},
      {"version", 1},
      {"plan", plan.name},
      {"render", {{"fps", plan.fps}, {"width", plan.width}, {"height", plan.height}, {"mouth", plan.mouth}}},
      {"stimuli", list}};
}

std::string manifest_csv(const std::vector<ManifestEntry>& entries) {
  std::string s = "file,condition,source_ipu,audio_ipu,duration_s,sha256\n";
  for (const auto& e : entries)
    s += csv_field(e.file) + "," + csv_field(e.condition) + "," + csv_field(e.source_ipu) + "," +
         csv_field(e.audio_ipu) + "," + fmt(e.duration_s) + "," + e.sha256 + "\n";
  return s;
}

json manifest_json(const std::vector<ManifestEntry>& entries) {
  json list = json::array();
  for (const auto& e : entries)
    list.push_back({{"file", e.file},
                    {"condition", e.condition},
                    {"source_ipu", e.source_ipu},
                    {"audio_ipu", e.audio_ipu},
                    {"duration_s", e.duration_s},
                    {"sha256", e.sha256}});
  return {{"format", "upperface-study-manifest"}, {"version", 1}, {"stimuli", list}};
}

void write_study_files(const Plan& plan, const std::vector<Stimulus>& stimuli, const Orders& orders,
                       const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw FileError(dir, "cannot create the study folder: " + ec.message());
  write_file_atomic(dir / "questionnaire.csv", questionnaire_csv(plan));
  write_file_atomic(dir / "orders.csv", orders_csv(plan, stimuli, orders));
  write_file_atomic(dir / "stimuli.json", stimuli_json(plan, stimuli).dump(2) + "\n");
  json conds = json::array(), ipus = json::array();
  for (const auto& c : plan.conditions) {
    json o = {{"id", c.id}, {"kind", kind_name(c.kind)}, {"label", c.label}};
    if (!c.model.empty()) o["model"] = c.model.string();
    if (!c.options.empty()) o["options"] = c.options;
    conds.push_back(o);
  }
  for (const auto& u : plan.ipus)
    ipus.push_back({{"id", u.id},
                    {"session", u.session.string()},
                    {"utterance", u.utterance},
                    {"start_s", u.start_s},
                    {"end_s", u.end_s}});
  const json resolved = {
      {"format", "upperface-study-plan"},
      {"version", 1},
      {"name", plan.name},
      {"seed", plan.seed},
      {"participants", plan.participants},
      {"design", plan.design == Design::Split ? "split" : "full"},
      {"render", {{"fps", plan.fps}, {"width", plan.width}, {"height", plan.height}, {"mouth", plan.mouth}}},
      {"pairing", {{"tolerance", plan.pairing_tolerance}}},
      {"attention_checks",
       {{"count", plan.attention_count},
        {"answer", plan.attention_answer},
        {"condition", plan.attention_condition}}},
      {"conditions", conds},
      {"ipus", ipus}};
  write_file_atomic(dir / "plan.json", resolved.dump(2) + "\n");
}

// [SECTION] the resumable job runner

namespace {
std::map<std::string, std::string> read_partial(const fs::path& path) {
  std::map<std::string, std::string> out;  // stimulus id -> sha256
  if (!fs::exists(path)) return out;
  const json j =
      parse_json(read_file_bytes(path), path, "corrupt partial manifest (delete it to re-render everything)");
  if (!j.is_object() || !j.contains("done") || !j["done"].is_object())
    throw FileError(path, "corrupt partial manifest: expected {\"done\": {id: sha256}}");
  for (auto it = j["done"].begin(); it != j["done"].end(); ++it) {
    if (!it.value().is_string()) throw FileError(path, "corrupt partial manifest entry '" + it.key() + "'");
    out[it.key()] = it.value().get<std::string>();
  }
  return out;
}

void write_partial(const fs::path& path, const std::map<std::string, std::string>& done) {
  json j = {{"format", "upperface-study-partial-manifest"}, {"done", done}};
  write_file_atomic(path, j.dump(1) + "\n");
}
}  // namespace

BuildSummary build_stimuli(const Plan& plan, const std::vector<Stimulus>& stimuli, const fs::path& dir,
                           const RenderOne& render, int threads, const Progress& progress) {
  if (!render) throw Error("build_stimuli: no renderer given");
  if (threads < 1) threads = 1;
  std::error_code ec;
  fs::create_directories(dir / "stimuli", ec);
  if (ec) throw FileError(dir / "stimuli", "cannot create: " + ec.message());
  const fs::path partial_path = dir / "manifest.partial.json";
  auto done = read_partial(partial_path);

  BuildSummary sum;
  sum.total = int(stimuli.size());
  std::vector<size_t> pending;
  for (size_t i = 0; i < stimuli.size(); ++i) {
    const fs::path out = dir / stimuli[i].file;
    auto it = done.find(stimuli[i].id);
    if (it != done.end() && fs::is_regular_file(out) && sha256_file(out) == it->second) {
      ++sum.skipped;
    } else {
      done.erase(stimuli[i].id);
      pending.push_back(i);
    }
  }
  std::mutex mu;
  std::string error_id;
  long finished = sum.skipped;
  progress(finished, sum.total, "");
  try {
    parallel_for(pending.size(), threads, [&](size_t n) {
      if (progress.stop_requested()) return;
      const Stimulus& s = stimuli[pending[n]];
      const fs::path out = dir / s.file;
      try {
        write_atomic(out, [&](const fs::path& tmp) {
          render(plan, s, tmp);
          if (!fs::is_regular_file(tmp) || fs::file_size(tmp) == 0)
            throw Error("the renderer wrote no output to " + tmp.string());
        });
        const std::string sha = sha256_file(out);
        std::lock_guard<std::mutex> lock(mu);
        done[s.id] = sha;
        write_partial(partial_path, done);
        ++sum.rendered;
        progress(++finished, sum.total, s.id);
      } catch (const Interrupted&) {  // the renderer saw the stop request (e.g. Ctrl-C reached it)
        throw;
      } catch (...) {
        std::lock_guard<std::mutex> lock(mu);
        if (error_id.empty()) error_id = s.id;
        throw;
      }
    });
  } catch (const Interrupted&) {
    throw;
  } catch (...) {
    std::throw_with_nested(Error("stimulus " + error_id + " failed (" + std::to_string(sum.rendered) +
                                 " rendered this run are kept; rerun to resume)"));
  }
  if (progress.stop_requested() && size_t(sum.rendered) < pending.size()) throw Interrupted{};

  std::vector<ManifestEntry> entries;
  for (const auto& s : stimuli) {
    ManifestEntry e;
    e.file = s.file;
    e.condition = plan.conditions[s.condition].id;
    e.source_ipu = plan.ipus[s.source_ipu].id;
    e.audio_ipu = plan.ipus[s.audio_ipu].id;
    e.duration_s = s.duration_s;
    e.sha256 = done.at(s.id);
    entries.push_back(std::move(e));
  }
  write_file_atomic(dir / "manifest.csv", manifest_csv(entries));
  write_file_atomic(dir / "manifest.json", manifest_json(entries).dump(2) + "\n");
  return sum;
}

}  // namespace upperface::study
