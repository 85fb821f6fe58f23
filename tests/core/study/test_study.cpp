// Study kit: plan validation, E pairing, Williams orders, questionnaire, resumable stimuli, ratings.
#include <doctest/doctest.h>

#include <algorithm>
#include <atomic>
#include <fstream>
#include <map>
#include <mutex>
#include <set>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/sha256.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/study/study.hpp"
#include "upperface/study/study_analysis.hpp"

using namespace upperface;
using namespace upperface::study;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

void touch(const fs::path& p, const std::string& text = "x") {
  fs::create_directories(p.parent_path());
  std::ofstream(p) << text;
}

// A plan over `n` IPUs with the paper's four conditions; session and model files exist.
json base_plan(const fs::path& dir, int n = 8) {
  for (const char* name : {"a", "b"}) {
    const std::string nm(name);
    touch(dir / "sessions" / (nm + ".wav"));
    touch(dir / "sessions" / (nm + ".TextGrid"));
    touch(dir / "sessions" / (nm + ".gt.csv"));
    touch(dir / "sessions" / (nm + ".json"), json{{"format", "upperface-session"},
                                                  {"version", 1},
                                                  {"audio", nm + ".wav"},
                                                  {"words", {{"path", nm + ".TextGrid"}}},
                                                  {"ground_truth", {{"path", nm + ".gt.csv"}}}}
                                                 .dump());
  }
  touch(dir / "models/m.safetensors");
  touch(dir / "models/lstm.safetensors");
  json ipus = json::array();
  for (int i = 0; i < n; ++i) {
    const double start = 1.0 + 4.0 * i, dur = 2.0 + 0.05 * i;  // neighbours within 10 %
    ipus.push_back({{"id", "ipu" + std::to_string(i)},
                    {"session", i % 2 ? "sessions/b.json" : "sessions/a.json"},
                    {"utterance", "utt" + std::to_string(i)},
                    {"start_s", start},
                    {"end_s", start + dur}});
  }
  return {{"format", "upperface-study-plan"},
          {"version", 1},
          {"name", "test"},
          {"seed", 7},
          {"participants", 8},
          {"conditions",
           {{{"id", "M"}, {"kind", "model"}, {"model", "models/m.safetensors"}},
            {{"id", "GT"}, {"kind", "ground_truth"}},
            {{"id", "BASE"}, {"kind", "baseline"}, {"model", "models/lstm.safetensors"}},
            {{"id", "E"}, {"kind", "mismatched"}, {"model", "models/m.safetensors"}}}},
          {"ipus", ipus}};
}

Plan parse(const json& j, const fs::path& dir) { return parse_plan(j, dir / "plan.json"); }

std::string error_of(const json& j, const fs::path& dir) {
  try {
    parse(j, dir);
  } catch (const FileError& e) {
    return e.what();
  }
  return "(no error)";
}

}  // namespace

TEST_CASE("a valid plan parses with defaults and resolved paths") {
  const auto dir = test::scratch("study_plan_ok");
  const Plan p = parse(base_plan(dir), dir);
  CHECK(p.conditions.size() == 4);
  CHECK(p.ipus.size() == 8);
  CHECK(p.design == Design::Split);
  CHECK(p.mouth == "blur");
  CHECK(p.pairing_tolerance == doctest::Approx(0.10));
  CHECK(p.attention_condition == "GT");  // ground truth serves as attention check by default
  CHECK(p.conditions[0].model == (dir / "models/m.safetensors").lexically_normal());
  CHECK(p.ipus[1].session == (dir / "sessions/b.json").lexically_normal());
}

TEST_CASE("plan validation names the file, the JSON path and the problem") {
  const auto dir = test::scratch("study_plan_bad");
  const json good = base_plan(dir);
  struct Case {
    std::function<void(json&)> mutate;
    std::string expect;
  };
  std::vector<Case> cases = {
      {[](json& j) { j.erase("participants"); }, "participants: missing"},
      {[](json& j) { j["participants"] = 0; }, "participants: must be in 1..100000"},
      {[](json& j) { j["participnts"] = 3; }, "participnts: unknown key"},
      {[](json& j) { j["design"] = "mixed"; }, "design: must be \"split\" or \"full\""},
      {[](json& j) { j["conditions"][1]["id"] = "M"; }, "conditions[1].id: duplicate condition id"},
      {[](json& j) { j["conditions"][0]["id"] = "M__x"; }, "conditions[0].id"},
      {[](json& j) { j["conditions"][2]["kind"] = "lstm"; }, "conditions[2].kind: must be model"},
      {[](json& j) { j["conditions"][0].erase("model"); }, "conditions[0].model: missing"},
      {[](json& j) { j["conditions"][0]["model"] = "models/none.safetensors"; }, "does not exist"},
      {[](json& j) { j["conditions"][1]["model"] = "models/m.safetensors"; },
       "ground_truth condition takes no model"},
      {[](json& j) { j["conditions"] = json::array({j["conditions"][0]}); }, "at least 2 conditions"},
      {[](json& j) { j["ipus"][3]["end_s"] = 1.0; }, "ipus[3]: end_s must be after start_s"},
      {[](json& j) { j["ipus"][2]["start_s"] = "zero"; }, "ipus[2].start_s: must be a number"},
      {[](json& j) { j["ipus"][5]["session"] = "sessions/zz.json"; }, "ipus[5].session: session file"},
      {[](json& j) { j["ipus"][6].erase("session"); }, "ipus[6]: needs a session"},
      {[](json& j) { j["ipus"][4]["id"] = "ipu0"; }, "ipus[4].id: duplicate IPU id"},
      {[](json& j) { j["ipus"].erase(7); }, "7 IPUs is not a multiple of the 4 conditions"},
      {[](json& j) {
         j["render"] = {{"mouth", "open"}};
       },
       "render.mouth"},
      {[](json& j) {
         j["attention_checks"] = {{"answer", 9}};
       },
       "attention_checks.answer: must be in 1..7"},
      {[](json& j) {
         j["attention_checks"] = {{"condition", "X"}};
       },
       "attention_checks.condition: no condition"},
      {[](json& j) {
         j["attention_checks"] = {{"count", 5}};
       },
       "attention_checks.count"},
      {[](json& j) { j["version"] = 2; }, "version: unsupported"},
      {[](json& j) {  // every IPU from one utterance: no E donor exists
         for (auto& u : j["ipus"]) u["utterance"] = "same";
       },
       "pairing: 8 IPU(s) have no audio donor"},
  };
  for (const auto& c : cases) {
    json j = good;
    c.mutate(j);
    const std::string err = error_of(j, dir);
    CAPTURE(err);
    CHECK(err.find((dir / "plan.json").string()) == 0);
    CHECK(err.find(c.expect) != std::string::npos);
  }
  // Files: missing, empty, not JSON.
  CHECK_THROWS_WITH_AS(load_plan(dir / "nope.json"), doctest::Contains("cannot open"), FileError);
  touch(dir / "empty.json", "");
  CHECK_THROWS_WITH_AS(load_plan(dir / "empty.json"), doctest::Contains("empty"), FileError);
  touch(dir / "broken.json", "{\"participants\": 3,");
  CHECK_THROWS_WITH_AS(load_plan(dir / "broken.json"), doctest::Contains("not valid JSON"), FileError);
}

TEST_CASE("E pairing: nearest duration within tolerance, other utterance, no donor reused, seeded") {
  const auto dir = test::scratch("study_pairing");
  json j = base_plan(dir, 12);
  // Two utterances of 6 IPUs each, durations spread so that several donors qualify.
  for (int i = 0; i < 12; ++i) {
    j["ipus"][size_t(i)]["utterance"] = i < 6 ? "left" : "right";
    j["ipus"][size_t(i)]["end_s"] = j["ipus"][size_t(i)]["start_s"].get<double>() + 2.0 + 0.03 * (i % 6);
  }
  const Plan p = parse(j, dir);
  const auto donors = pair_audio_donors(p);
  std::set<size_t> used;
  for (size_t i = 0; i < donors.size(); ++i) {
    CHECK(donors[i] != i);
    CHECK(p.ipus[donors[i]].utterance != p.ipus[i].utterance);
    CHECK(std::fabs(p.ipus[donors[i]].duration_s() - p.ipus[i].duration_s()) <=
          0.10 * p.ipus[i].duration_s());
    CHECK(used.insert(donors[i]).second);
  }
  CHECK(pair_audio_donors(p) == donors);  // deterministic
  // Equal durations on both sides: the nearest (identical length) donor is always taken.
  for (size_t i = 0; i < 6; ++i)
    CHECK(p.ipus[donors[i]].duration_s() == doctest::Approx(p.ipus[i].duration_s()));
  // The E stimulus plays the donor's audio and lasts as long as the shorter IPU.
  const auto stimuli = plan_stimuli(p);
  const size_t e = p.condition_index("E");
  for (const auto& s : stimuli) {
    if (s.condition == e) {
      CHECK(s.audio_ipu == donors[s.source_ipu]);
    } else {
      CHECK(s.audio_ipu == s.source_ipu);
    }
    CHECK(s.duration_s ==
          doctest::Approx(std::min(p.ipus[s.source_ipu].duration_s(), p.ipus[s.audio_ipu].duration_s())));
  }
  // No perfect matching: c only fits b, leaving a, b and d two donors (a, d) for three IPUs.
  json t = base_plan(dir, 4);
  const double durs[4] = {1.0, 1.05, 1.16, 1.0};  // c fits only b; a, b, d compete for a and d
  for (int i = 0; i < 4; ++i)
    t["ipus"][size_t(i)]["end_s"] = t["ipus"][size_t(i)]["start_s"].get<double>() + durs[i];
  CHECK(error_of(t, dir).find("no audio donor") != std::string::npos);
}

TEST_CASE("Williams squares are Latin and balance first-order carry-over") {
  for (int k = 1; k <= 7; ++k) {
    CAPTURE(k);
    const auto W = williams_square(k);
    const size_t R = W.size();
    CHECK(R == size_t(k % 2 == 0 || k == 1 ? k : 2 * k));
    std::map<std::pair<int, int>, int> follows;
    for (const auto& row : W) {
      CHECK(std::set<int>(row.begin(), row.end()).size() == size_t(k));
      for (size_t c = 0; c + 1 < row.size(); ++c) ++follows[{row[c], row[c + 1]}];
    }
    for (int c = 0; c < k; ++c) {
      std::map<int, int> column;
      for (const auto& row : W) ++column[row[size_t(c)]];
      for (int x = 0; x < k; ++x) CHECK(column[x] == int(R) / k);
    }
    if (k > 1) {
      CHECK(follows.size() == size_t(k * (k - 1)));                  // every ordered pair occurs ...
      for (const auto& [pair, n] : follows) CHECK(n == int(R) / k);  // ... equally often
    }
  }
}

TEST_CASE("presentation orders are balanced per position and seeded") {
  const auto dir = test::scratch("study_orders");
  for (const std::string design : {"split", "full"}) {
    CAPTURE(design);
    json j = base_plan(dir, 8);
    j["design"] = design;
    j["participants"] = 8;  // two full Williams squares for k = 4
    const Plan p = parse(j, dir);
    const auto stimuli = plan_stimuli(p);
    const Orders o = presentation_orders(p, stimuli);
    REQUIRE(o.participants.size() == 8);
    CHECK(o.square_rows == 4);
    CHECK(o.position_balanced);
    const size_t k = 4, n = 8, T = design == "split" ? n : n * k;
    std::map<std::pair<size_t, size_t>, int> at_position;  // (position, condition) -> count
    std::map<size_t, int> seen_stimulus;
    for (const auto& trials : o.participants) {
      size_t pos = 0, attention = 0;
      std::map<size_t, int> per_condition;
      std::set<size_t> ipus;
      for (const auto& t : trials) {
        if (t.attention) {
          ++attention;
          CHECK(stimuli[t.stimulus].condition == p.condition_index("GT"));
          CHECK(t.expected_answer == 2);
          continue;
        }
        const auto& s = stimuli[t.stimulus];
        ++at_position[{pos++, s.condition}];
        ++per_condition[s.condition];
        ++seen_stimulus[t.stimulus];
        ipus.insert(s.source_ipu);
      }
      CHECK(pos == T);
      CHECK(attention == 2);
      CHECK_FALSE(trials.front().attention);
      for (size_t c = 0; c < k; ++c) CHECK(per_condition[c] == int(T / k));
      CHECK(ipus.size() == n);  // every IPU, and in split design each exactly once
    }
    // Each condition equally often at each position across participants (8 / 4 = 2 times).
    for (size_t pos = 0; pos < T; ++pos)
      for (size_t c = 0; c < k; ++c) CHECK(at_position[{pos, c}] == 2);
    // Every stimulus equally often over participants: split shows each (IPU, condition) twice
    // over 8 participants, full shows every stimulus to everyone.
    CHECK(seen_stimulus.size() == stimuli.size());
    for (const auto& [s, count] : seen_stimulus) CHECK(count == (design == "split" ? 2 : 8));
    // Seeded: same seed, same orders; another seed, other orders.
    const Orders again = presentation_orders(p, stimuli);
    CHECK(orders_csv(p, stimuli, again) == orders_csv(p, stimuli, o));
    j["seed"] = 8;
    const Plan q = parse(j, dir);
    CHECK(orders_csv(q, plan_stimuli(q), presentation_orders(q, plan_stimuli(q))) !=
          orders_csv(p, stimuli, o));
  }
  // Participants that are not a multiple of the square are allowed but reported unbalanced.
  json j = base_plan(dir, 8);
  j["participants"] = 5;
  const Plan p = parse(j, dir);
  CHECK_FALSE(presentation_orders(p, plan_stimuli(p)).position_balanced);
}

TEST_CASE("questionnaire template: five factors on a 7-point scale plus the attention instruction") {
  const auto dir = test::scratch("study_questionnaire");
  const Plan p = parse(base_plan(dir), dir);
  const std::string q = questionnaire_csv(p);
  std::vector<std::string> lines;
  std::stringstream ss(q);
  for (std::string l; std::getline(ss, l);) lines.push_back(l);
  REQUIRE(lines.size() == 7);
  CHECK(lines[0] ==
        "question_id,factor,type,text,scale_min,scale_max,label_1,label_2,label_3,label_4,label_5,"
        "label_6,label_7");
  const char* keys[] = {"naturalness", "coherence", "human_likeness", "synchronisation", "alignment"};
  for (int i = 0; i < 5; ++i) {
    CHECK(lines[size_t(i + 1)].find(std::string(",") + keys[i] + ",likert7,") != std::string::npos);
    CHECK(lines[size_t(i + 1)].find(",1,7,Strongly disagree,") != std::string::npos);
    CHECK(lines[size_t(i + 1)].rfind(",Strongly agree") == lines[size_t(i + 1)].size() - 15);
  }
  CHECK(lines[6].find("please answer 2 (Disagree)") != std::string::npos);
  CHECK(factor_from_name("Human-likeness") == Factor::HumanLikeness);
  CHECK(factor_from_name("synchronization") == Factor::Synchronisation);
  CHECK_FALSE(factor_from_name("realism").has_value());
}

TEST_CASE("build_stimuli renders in parallel, records checksums and resumes") {
  const auto dir = test::scratch("study_build");
  const Plan p = parse(base_plan(dir, 4), dir);
  const auto stimuli = plan_stimuli(p);
  const auto out = dir / "study";
  std::mutex mu;
  std::map<std::string, int> calls;
  auto render = [&](const Plan&, const Stimulus& s, const fs::path& tmp) {
    CHECK(tmp.extension() == ".mp4");  // renderers choose the container by extension
    {
      std::lock_guard<std::mutex> lock(mu);
      ++calls[s.id];
    }
    std::ofstream(tmp) << "video of " << s.id;
  };
  auto sum = build_stimuli(p, stimuli, out, render, 2);
  CHECK(sum.total == 16);
  CHECK(sum.rendered == 16);
  CHECK(sum.skipped == 0);
  CHECK(calls.size() == 16);
  const json manifest = json::parse(std::ifstream(out / "manifest.json"));
  REQUIRE(manifest["stimuli"].size() == 16);
  for (const auto& e : manifest["stimuli"]) {
    CHECK(e["sha256"] == sha256_file(out / e["file"].get<std::string>()));
    CHECK(e["sha256"] == sha256_hex("video of " + fs::path(e["file"].get<std::string>()).stem().string()));
  }
  CHECK(fs::exists(out / "manifest.csv"));
  // Rerun: everything skipped. Tamper one file: only it is rendered again.
  calls.clear();
  sum = build_stimuli(p, stimuli, out, render, 2);
  CHECK(sum.skipped == 16);
  CHECK(calls.empty());
  std::ofstream(out / "stimuli/GT__ipu2.mp4") << "truncated";
  fs::remove(out / "stimuli/M__ipu0.mp4");
  sum = build_stimuli(p, stimuli, out, render, 2);
  CHECK(sum.rendered == 2);
  CHECK(calls.size() == 2);
  CHECK(calls.count("GT__ipu2"));
  CHECK(calls.count("M__ipu0"));
  // A failing stimulus: the error names it, others rendered this run are kept for the next run.
  fs::remove_all(out);
  auto failing = [&](const Plan& pl, const Stimulus& s, const fs::path& tmp) {
    if (s.id == "BASE__ipu1") throw Error("renderer exploded");
    render(pl, s, tmp);
  };
  try {
    build_stimuli(p, stimuli, out, failing, 1);
    FAIL("expected an error");
  } catch (const Error& e) {
    const std::string msg = describe(e);
    CHECK(msg.find("stimulus BASE__ipu1 failed") != std::string::npos);
    CHECK(msg.find("renderer exploded") != std::string::npos);
  }
  CHECK_FALSE(fs::exists(out / "manifest.json"));
  CHECK_FALSE(fs::exists(out / "stimuli/BASE__ipu1.partial.mp4"));
  calls.clear();
  sum = build_stimuli(p, stimuli, out, render, 2);
  CHECK(sum.rendered + sum.skipped == 16);
  CHECK(sum.skipped >= 1);
  CHECK(calls.count("BASE__ipu1"));
  // Stop requested: no new work starts, Interrupted is thrown.
  fs::remove_all(out);
  std::atomic<bool> stop{true};
  Progress prog;
  prog.stop = &stop;
  CHECK_THROWS_AS(build_stimuli(p, stimuli, out, render, 2, prog), Interrupted);
  // A renderer that writes nothing is an error, not an empty video.
  fs::remove_all(out);
  CHECK_THROWS_WITH(build_stimuli(
                        p, stimuli, out, [](const Plan&, const Stimulus&, const fs::path&) {}, 1),
                    doctest::Contains("failed"));
  // A corrupt partial manifest is reported, not silently discarded.
  touch(out / "manifest.partial.json", "{ nope");
  CHECK_THROWS_WITH_AS(build_stimuli(p, stimuli, out, render, 1),
                       doctest::Contains("corrupt partial manifest"), FileError);
}

TEST_CASE("write_study_files writes the plan copy, orders, questionnaire and job list") {
  const auto dir = test::scratch("study_files");
  const Plan p = parse(base_plan(dir), dir);
  const auto stimuli = plan_stimuli(p);
  write_study_files(p, stimuli, presentation_orders(p, stimuli), dir / "out");
  for (const char* f : {"plan.json", "orders.csv", "questionnaire.csv", "stimuli.json"})
    CHECK(fs::file_size(dir / "out" / f) > 0);
  // The resolved plan copy parses again to the same plan.
  const Plan again = load_plan(dir / "out/plan.json");
  CHECK(again.conditions.size() == p.conditions.size());
  CHECK(again.attention_condition == "GT");
  const json jobs = json::parse(std::ifstream(dir / "out/stimuli.json"));
  CHECK(jobs["stimuli"].size() == 32);
  CHECK(jobs["render"]["mouth"] == "blur");
}

TEST_CASE("ratings CSV: errors name the file and the line") {
  const fs::path f = "ratings.csv";
  auto err = [&](const std::string& text) {
    try {
      parse_ratings(text, f);
    } catch (const FileError& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  CHECK(err("") == "ratings.csv: the ratings file is empty");
  CHECK(err("participant,condition,naturalness\n").find("no ratings after the header") != std::string::npos);
  CHECK(err("participant,naturalness\nP1,3\n").find("line 1: no 'condition' column") != std::string::npos);
  CHECK(err("participant,condition\nP1,M\n").find("no factor column") != std::string::npos);
  CHECK(err("participant,condition,naturalnes\n").find("line 1: unknown column 'naturalnes'") !=
        std::string::npos);
  CHECK(err("participant,condition,naturalness\nP1,M,4\nP2,M,8\n") ==
        "ratings.csv: line 3: naturalness is 8, outside the 1..7 scale");
  CHECK(err("participant,condition,naturalness\nP1,M,4.5\n")
            .find("line 2: naturalness must be a whole number") != std::string::npos);
  CHECK(err("participant,condition,naturalness\nP1,M\n").find("line 2: 2 fields, the header has 3") !=
        std::string::npos);
  CHECK(err("participant,condition,naturalness\n\"P1,M,4\n").find("line 2: a quoted field is never closed") !=
        std::string::npos);
  CHECK(err("participant,condition,naturalness\n,M,4\n").find("line 2: empty participant") !=
        std::string::npos);
  // Quoted fields, CRLF, a BOM, blank lines and NA are fine.
  const auto r = parse_ratings(
      "\xEF\xBB\xBFparticipant,condition,Human-likeness,coherence\r\n\"P,1\",M,4,NA\r\n\r\nP2,GT,,7\r\n", f);
  REQUIRE(r.rows.size() == 2);
  CHECK(r.rows[0].participant == "P,1");
  CHECK(r.rows[0].value[size_t(Factor::HumanLikeness)] == 4);
  CHECK(std::isnan(r.rows[0].value[size_t(Factor::Coherence)]));
  CHECK(r.rows[1].line == 4);
  CHECK(r.factors == std::vector<Factor>{Factor::Coherence, Factor::HumanLikeness});
}

TEST_CASE("analysis wires the statistics per factor and condition, with attention exclusions") {
  // Hand-computable: A = {1, 2, 3}, B = {4, 5, 6}: grand mean 3.5, SS_between = 13.5, SS_within = 4,
  // F(1, 4) = 13.5; eta² = 13.5 / 17.5. Participant P9 fails an attention check and is dropped.
  const std::string csv =
      "participant,condition,kind,expected_answer,naturalness\n"
      "P1,A,trial,,1\nP2,A,trial,,2\nP3,A,trial,,3\nP1,B,trial,,4\nP2,B,trial,,5\nP3,B,trial,,6\n"
      "P1,GT,attention,2,2\nP9,A,trial,,7\nP9,B,trial,,1\nP9,GT,attention,2,5\n";
  const auto a = analyze(parse_ratings(csv, "r.csv"));
  CHECK(a.conditions == std::vector<std::string>{"A", "B"});
  CHECK(a.excluded_participants == std::vector<std::string>{"P9"});
  CHECK(a.participants == 3);
  CHECK(a.ratings_used == 6);
  REQUIRE(a.factors.size() == 1);
  const auto& f = a.factors[0];
  CHECK(f.conditions[0].ci.mean == doctest::Approx(2.0));
  CHECK(f.conditions[1].ci.mean == doctest::Approx(5.0));
  REQUIRE(f.anova_ok);
  CHECK(f.anova.f == doctest::Approx(13.5));
  CHECK(f.anova.df_between == 1);
  CHECK(f.anova.df_within == 4);
  CHECK(f.anova.eta_squared == doctest::Approx(13.5 / 17.5));
  REQUIRE(f.pairs.size() == 1);
  CHECK(f.pairs[0].lsd.p == doctest::Approx(f.anova.p));  // with two groups LSD t^2 = F
  CHECK(f.pairs[0].mw.u == 0);
  CHECK(f.pairs[0].mw.exact);
  CHECK(f.pairs[0].mw.p == doctest::Approx(0.1));  // exact: 2 / C(6, 3)
  CHECK(f.conditions[0].normality_tested);
  CHECK(f.conditions[0].shapiro.w == doctest::Approx(1.0));  // three equally spaced values
  // A given condition order must match the data.
  AnalysisOptions o;
  o.condition_order = {"B", "A"};
  CHECK(analyze(parse_ratings(csv, "r.csv"), o).conditions[0] == "B");
  o.condition_order = {"B"};
  CHECK_THROWS_WITH(analyze(parse_ratings(csv, "r.csv"), o),
                    doctest::Contains("not in the given condition order"));
  // Reports mention every number's context.
  const std::string md = to_markdown(a);
  CHECK(md.find("F(1, 4) = 13.500") != std::string::npos);
  CHECK(md.find("participants excluded for a wrong answer: P9") != std::string::npos);
  CHECK(tests_csv(a).find("naturalness,anova,,,13.500000,1,4,") != std::string::npos);
  CHECK(summary_csv(a).find("naturalness,A,3,2.000000,1.000000,") != std::string::npos);
}

TEST_CASE("plan sessions: IPUs found by segmenting real recordings' word tiers") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.TextGrid");
  const auto dir = test::scratch("study_sessions");
  json plan = base_plan(dir, 4);
  plan.erase("ipus");
  plan["design"] = "full";
  plan["pairing"] = {{"tolerance", 0.25}};
  plan["conditions"] =
      json::array({plan["conditions"][0], plan["conditions"][2]});  // M, BASE: no ground truth
  for (const char* name : {"acoustic_corpus", "cold_corpus"}) {
    const std::string nm(name);
    touch(dir / (nm + ".session.json"),
          json{{"format", "upperface-session"},
               {"version", 1},
               {"audio", test::shared("data/speech/mfa/" + nm + ".wav").string()},
               {"words", {{"path", test::shared("data/speech/mfa/" + nm + ".TextGrid").string()}}}}
              .dump());
  }
  plan["sessions"] = {"acoustic_corpus.session.json", "cold_corpus.session.json"};
  plan["select"] = {{"min_s", 1.5}, {"max_s", 6.0}};
  const Plan p = parse(plan, dir);
  REQUIRE(p.ipus.size() >= 4);
  std::set<std::string> utterances;
  for (const auto& u : p.ipus) {
    CAPTURE(u.id);
    CHECK(u.duration_s() >= 1.5);
    CHECK(u.duration_s() <= 6.0);
    CHECK((u.id.rfind("acoustic_corpus_", 0) == 0 || u.id.rfind("cold_corpus_", 0) == 0));
    CHECK(u.audio.filename().string().ends_with("_corpus.wav"));
    utterances.insert(u.utterance);
  }
  CHECK(utterances.size() == 2);
  // With `upperface ipus`' segmentation these two recordings have 4 acoustic and 3 cold IPUs of
  // 1.5-6 s within 25 % of each other: E cannot give every acoustic IPU its own cold donor, and
  // the plan says which IPUs are left over instead of reusing audio.
  json with_e = plan;
  with_e["conditions"].push_back({{"id", "E"}, {"kind", "mismatched"}, {"model", "models/m.safetensors"}});
  const std::string err = error_of(with_e, dir);
  CHECK(err.find("pairing: ") != std::string::npos);
  CHECK(err.find("acoustic_corpus_") != std::string::npos);
  // A ground_truth condition needs sessions with ground truth.
  json gt = plan;
  gt["conditions"].push_back({{"id", "GT"}, {"kind", "ground_truth"}});
  CHECK(error_of(gt, dir).find("sessions[0]: the plan has a ground_truth condition but session") !=
        std::string::npos);
  // A broken session is reported under the plan's key, with the session's own message nested.
  touch(dir / "broken.session.json", "{\"format\": \"upperface-session\"");
  json bad = plan;
  bad["sessions"] = {"broken.session.json"};
  try {
    parse(bad, dir);
    FAIL("expected an error");
  } catch (const FileError& e) {
    const std::string msg = describe(e);
    CHECK(msg.find("plan.json: sessions[0]: not a usable session: ") != std::string::npos);
    CHECK(msg.find("broken.session.json") != std::string::npos);
  }
}

TEST_CASE("study plan generation: n IPUs stratified by duration, E paired, seeded") {
  const auto dir = test::scratch("study_generate");
  // Three sessions, each with 8 IPUs of 1.0, 1.5, ..., 4.5 s separated by 0.5 s pauses (words of
  // 0.4 s with 0.1 s gaps inside an IPU, shorter than the 0.2 s IPU threshold).
  std::vector<fs::path> sessions;
  for (const char* name : {"s1", "s2", "s3"}) {
    const std::string nm(name);
    std::string words = "start_s,end_s,word\n";
    double t = 0.5;
    for (int i = 0; i < 8; ++i) {
      const double dur = 1.0 + 0.5 * i, end = t + dur;
      for (double w = t; w < end - 1e-9; w += 0.5)
        words += std::to_string(w) + "," + std::to_string(w + 0.5 >= end - 1e-9 ? end : w + 0.4) + ",la\n";
      t = end + 0.5;
    }
    touch(dir / (nm + ".wav"));
    touch(dir / (nm + ".words.csv"), words);
    touch(dir / (nm + ".gt.csv"));
    touch(dir / (nm + ".session.json"), json{{"format", "upperface-session"},
                                             {"version", 1},
                                             {"audio", nm + ".wav"},
                                             {"words", {{"path", nm + ".words.csv"}}},
                                             {"ground_truth", {{"path", nm + ".gt.csv"}}}}
                                            .dump());
    sessions.push_back(dir / (nm + ".session.json"));
  }
  touch(dir / "m.safetensors");
  PlanRequest req;
  req.sessions = sessions;
  req.n = 8;
  req.min_s = 0.9;
  req.max_s = 5.0;
  req.participants = 8;
  req.conditions =
      json::array({{{"id", "M"}, {"kind", "model"}, {"model", (dir / "m.safetensors").string()}},
                   {{"id", "GT"}, {"kind", "ground_truth"}},
                   {{"id", "E"}, {"kind", "mismatched"}, {"model", (dir / "m.safetensors").string()}},
                   {{"id", "M2"}, {"kind", "model"}, {"model", (dir / "m.safetensors").string()}}});
  const json j = generate_plan(req, dir / "plan.json");
  const Plan p = parse(j, dir);
  REQUIRE(p.ipus.size() == 8);
  CHECK(p.design == Design::Split);
  // 24 candidates (8 durations x 3 sessions) sorted by duration; with E, 4 strata of 6: stratum s
  // holds the IPUs of 1.0 + s and 1.5 + s seconds. Each gives one drawn IPU and the nearest-length
  // IPU of another session, i.e. one of the same length.
  std::vector<double> d;
  for (const auto& u : p.ipus) d.push_back(u.duration_s());
  std::sort(d.begin(), d.end());
  for (int s = 0; s < 4; ++s) {
    CHECK(d[size_t(2 * s)] == doctest::Approx(d[size_t(2 * s + 1)]).epsilon(0.01));
    CHECK(d[size_t(2 * s)] >= 1.0 + s - 0.02);
    CHECK(d[size_t(2 * s)] <= 1.5 + s + 0.02);
  }
  const auto donors = pair_audio_donors(p);
  for (size_t i = 0; i < donors.size(); ++i) CHECK(p.ipus[donors[i]].utterance != p.ipus[i].utterance);
  // Without E: 8 strata of 3, one IPU each, so the chosen durations are exactly 1.0, 1.5, ..., 4.5.
  PlanRequest no_e = req;
  no_e.conditions.erase(2);
  const Plan pn = parse(generate_plan(no_e, dir / "plan.json"), dir);
  REQUIRE(pn.ipus.size() == 8);
  std::vector<double> dn;
  for (const auto& u : pn.ipus) dn.push_back(u.duration_s());
  std::sort(dn.begin(), dn.end());
  for (int s = 0; s < 8; ++s) CHECK(dn[size_t(s)] == doctest::Approx(1.0 + 0.5 * s).epsilon(0.02));
  // Seeded: same seed, same plan; another seed, another draw of sessions.
  CHECK(generate_plan(req, dir / "plan.json") == j);
  bool differs = false;
  for (uint64_t seed = 1; seed < 6 && !differs; ++seed) {
    PlanRequest r2 = req;
    r2.seed = seed;
    differs = generate_plan(r2, dir / "plan.json")["ipus"] != j["ipus"];
  }
  CHECK(differs);
  // Too few candidates: one clear error naming the plan file.
  PlanRequest big = req;
  big.n = 30;
  try {
    generate_plan(big, dir / "plan.json");
    FAIL("expected an error");
  } catch (const FileError& e) {
    CHECK(std::string(e.what()).find("plan.json: the sessions have 24 IPUs") != std::string::npos);
  }
}

TEST_CASE("a corpus manifest's SI test speakers become sessions for a study plan") {
  const auto dir = test::scratch("study_corpus_sessions");
  // A hand-written manifest in the layout corpus build writes: three recordings of speakers a, b, c,
  // with b the SI test speaker.
  json recs = json::array();
  for (const char* id : {"a1", "b1", "b2", "c1"}) {
    const std::string nm(id);
    touch(dir / "src" / (nm + ".wav"));
    touch(dir / "src" / (nm + ".words.csv"), "start_s,end_s,word\n0.1,1.5,hello\n");
    touch(dir / "src" / (nm + ".gt.csv"));
    auto stamp = [&](const std::string& f) {
      return json{{"path", (dir / "src" / f).string()}, {"size", 1}};
    };
    recs.push_back({{"id", nm},
                    {"speaker", nm.substr(0, 1)},
                    {"file", "recordings/" + nm + ".safetensors"},
                    {"inputs",
                     {{"audio", stamp(nm + ".wav")},
                      {"words", stamp(nm + ".words.csv")},
                      {"openface", stamp(nm + ".gt.csv")},
                      {"embeddings", nullptr},
                      {"words_tier", "words"},
                      {"synthetic", true}}}});
  }
  touch(dir / "corpus/manifest.json",
        json{{"format", "upperface-corpus"},
             {"version", 1},
             {"recordings", recs},
             {"splits", {{"si", {{"test_speakers", {"b"}}, {"val_speakers", {"c"}}}}}}}
            .dump());
  const auto made = write_corpus_sessions(dir / "corpus", dir / "sessions");
  REQUIRE(made.size() == 2);
  CHECK(made[0].filename() == "b1.session.json");
  CHECK(made[1].filename() == "b2.session.json");
  const Session s = load_session(made[1]);
  CHECK(fs::equivalent(s.audio, dir / "src/b2.wav"));
  REQUIRE(s.ground_truth);
  CHECK(s.ground_truth->synthetic);
  CHECK(write_corpus_sessions(dir / "corpus", dir / "all", "all").size() == 4);
  // A manifest without SI test speakers, or no manifest: one error naming the manifest.
  touch(dir / "two/manifest.json", json{{"format", "upperface-corpus"}, {"recordings", recs}}.dump());
  try {
    write_corpus_sessions(dir / "two", dir / "x");
    FAIL("expected an error");
  } catch (const FileError& e) {
    CHECK(std::string(e.what()).find("manifest.json: splits.si has no test_speakers") != std::string::npos);
  }
  CHECK_THROWS_AS(write_corpus_sessions(dir / "none", dir / "x"), FileError);
}
