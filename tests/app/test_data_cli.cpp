// `upperface ipus`, `session` and `openface` as a user runs them on the real data, and their errors.
#include <doctest/doctest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>

#include "app/run.hpp"
#include "shared_data.hpp"

namespace fs = std::filesystem;

namespace {
std::string cli(const std::string& args) { return std::string(UPPERFACE_CLI) + " " + args; }
// Appended rather than "'" + s + "'", which trips a GCC 12 -Wrestrict false positive.
std::string q(const fs::path& p) {
  std::string s = "'";
  s += p.string();
  s += '\'';
  return s;
}
const char* kMfa = "data/speech/mfa/acoustic_corpus.TextGrid";
const char* kWav = "data/speech/mfa/acoustic_corpus.wav";
const char* kGreta = "data/openface/greta_AUParser_example.csv";
}  // namespace

TEST_CASE("upperface ipus prints the IPUs of a real TextGrid, as text and JSON") {
  REQUIRE_SHARED(kMfa);
  auto r = test::run(cli("ipus " + q(test::shared(kMfa))));
  REQUIRE_MESSAGE(r.code == 0, r.err);
  CHECK(r.out.find("10 IPUs, 58 words") != std::string::npos);
  CHECK(r.out.find("   1     1.050     3.930     70     11  this is the acoustic corpus") !=
        std::string::npos);
  auto j = test::run(cli("ipus " + q(test::shared(kMfa)) + " --json --min-pause 0.5"));
  REQUIRE(j.code == 0);
  auto doc = nlohmann::json::parse(j.out);
  CHECK(doc["min_pause_s"] == 0.5);
  CHECK(doc["ipus"].size() < 10);  // fewer cuts with a longer threshold
  CHECK(doc["ipus"][0]["words"][0]["word"] == "this");
  CHECK(doc["ipus"][0]["words"][0]["index"] == 0);
}

TEST_CASE("upperface ipus: help, usage errors (2) and bad files (1)") {
  auto h = test::run(cli("ipus --help"));
  CHECK(h.code == 0);
  CHECK(h.out.find("usage: upperface ipus WORDS") != std::string::npos);
  CHECK(test::run(cli("ipus")).code == 2);
  CHECK(test::run(cli("ipus a.TextGrid --fps 0")).code == 2);
  CHECK(test::run(cli("ipus a.TextGrid --bogus")).code == 2);
  auto dir = test::scratch("cli_ipus_bad");
  std::ofstream(dir / "bad.TextGrid") << "File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n0\n";
  auto r = test::run(cli("ipus " + q(dir / "bad.TextGrid")));
  CHECK(r.code == 1);
  CHECK(r.err.find("bad.TextGrid: line 3: truncated") != std::string::npos);
  auto m = test::run(cli("ipus " + q(dir / "missing.TextGrid")));
  CHECK(m.code == 1);
  CHECK(m.err.find("missing.TextGrid: file not found") != std::string::npos);
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid");
  auto t = test::run(
      cli("ipus " + q(test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid"))));
  CHECK(t.code == 1);
  CHECK(t.err.find("tiers present: \"phonemes\" (interval tier), \"syllable nuclei\" (point tier)") !=
        std::string::npos);
}

TEST_CASE("openface -> session new -> add-prediction -> show, on real files") {
  REQUIRE_SHARED(kMfa);
  REQUIRE_SHARED(kGreta);
  auto dir = test::scratch("cli_session");
  auto o = test::run(cli("openface " + q(test::shared(kGreta)) + " -o " + q(dir / "gt.csv")));
  REQUIRE_MESSAGE(o.code == 0, o.err);
  CHECK(o.out.find("45 OpenFace frames") != std::string::npos);
  CHECK(o.out.find("71 frames at 24 fps") != std::string::npos);

  auto n = test::run(cli("session new --audio " + q(test::shared(kWav)) + " --words " +
                         q(test::shared(kMfa)) + " --gt " + q(dir / "gt.csv") + " --annotations " +
                         q(dir / "notes.TextGrid") + " -o " + q(dir / "s.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  std::ifstream f(dir / "s.json");
  auto doc = nlohmann::json::parse(f);
  CHECK(doc["format"] == "upperface-session");
  CHECK(doc["ground_truth"]["path"] == "gt.csv");  // relative to the session file
  CHECK(doc["ground_truth"]["synthetic"] == false);
  CHECK(fs::path(std::string(doc["words"]["path"])).is_relative());

  auto a = test::run(cli("session add-prediction " + q(dir / "s.json") + " --name copy --path " +
                         q(dir / "gt.csv") + " --decoding '{\"mode\":\"greedy\"}'"));
  REQUIRE_MESSAGE(a.code == 0, a.err);
  CHECK(test::run(
            cli("session add-prediction " + q(dir / "s.json") + " --name copy --path " + q(dir / "gt.csv")))
            .code == 1);  // exists already
  CHECK(test::run(cli("session add-prediction " + q(dir / "s.json") + " --name copy --path " +
                      q(dir / "gt.csv") + " --replace"))
            .code == 0);
  auto s = test::run(cli("session show " + q(dir / "s.json")));
  REQUIRE_MESSAGE(s.code == 0, s.err);
  CHECK(s.out.find("58 words, 10 IPUs") != std::string::npos);
  CHECK(s.out.find("71 frames at 24 fps") != std::string::npos);
  CHECK(s.out.find("predicted copy:") != std::string::npos);
  CHECK(s.out.find("(not created yet)") != std::string::npos);
  auto sj = test::run(cli("session show " + q(dir / "s.json") + " --json"));
  REQUIRE(sj.code == 0);
  CHECK(nlohmann::json::parse(sj.out)["summary"]["ipus"] == 10);
  // ipus accepts the session itself.
  CHECK(test::run(cli("ipus " + q(dir / "s.json"))).out.find("10 IPUs") != std::string::npos);

  // A referenced file that disappears: show fails with the session named.
  fs::remove(dir / "gt.csv");
  auto bad = test::run(cli("session show " + q(dir / "s.json")));
  CHECK(bad.code == 1);
  CHECK(bad.err.find("s.json: ground truth file") != std::string::npos);
}

TEST_CASE("session and openface usage errors and bad input") {
  CHECK(test::run(cli("session --help")).code == 0);
  CHECK(test::run(cli("openface --help")).code == 0);
  CHECK(test::run(cli("session")).code == 2);
  CHECK(test::run(cli("session frobnicate x.json")).code == 2);
  CHECK(test::run(cli("session new --audio a.wav -o s.json")).code == 2);  // no --words
  CHECK(test::run(cli("session show s.json --audio a.wav")).code == 2);
  CHECK(test::run(cli("openface x.csv")).code == 2);  // no -o
  auto dir = test::scratch("cli_session_bad");
  std::ofstream(dir / "s.json") << "{\"format\": \"upperface-session\", \"version\": 9}";
  auto v = test::run(cli("session show " + q(dir / "s.json")));
  CHECK(v.code == 1);
  CHECK(v.err.find("unknown session version 9") != std::string::npos);
  std::ofstream(dir / "of.csv") << "timestamp,AU01_r\n0,1\n";
  auto of = test::run(cli("openface " + q(dir / "of.csv") + " -o " + q(dir / "out.csv")));
  CHECK(of.code == 1);
  CHECK(of.err.find("of.csv: line 1: missing column 'AU02_r'") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "out.csv"));
}

TEST_CASE("upperface bench --only data --quick reports reading speeds with their baselines") {
  REQUIRE_SHARED("data/speech/mfa/cold_corpus.TextGrid");
  auto r = test::run(cli("bench --only data --quick --json --shared " + q(test::shared(""))));
  REQUIRE_MESSAGE(r.code == 0, r.err);
  auto j = nlohmann::json::parse(r.out)["data"];
  CHECK(j["textgrid"]["ours_s"].get<double>() > 0);
  CHECK(j["textgrid"]["raw_read_s"].get<double>() > 0);
  CHECK(j["openface"]["ours_s"].get<double>() > 0);
  CHECK(j["curves_csv"]["synthetic"] == true);
  CHECK(j["curves_csv"]["frames"] == 14400);
}

TEST_CASE("upperface words lists tiers and converts TextGrid <-> CSV without changing the IPUs") {
  REQUIRE_SHARED("data/speech/mfa/cold_corpus.TextGrid");
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid");
  auto dir = test::scratch("cli_words");
  auto l = test::run(
      cli("words " + q(test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid"))));
  REQUIRE(l.code == 0);
  CHECK(l.out.find("\"syllable nuclei\"        point         6 items") != std::string::npos);
  const auto tg = test::shared("data/speech/mfa/cold_corpus.TextGrid");
  auto c = test::run(cli("words " + q(tg) + " -o " + q(dir / "w.csv")));
  REQUIRE_MESSAGE(c.code == 0, c.err);
  CHECK(c.out.find("wrote 64 words") != std::string::npos);
  CHECK(test::slurp((dir / "w.csv").string()).rfind("start_s,end_s,word\n1.24,1.67,uh\n", 0) == 0);
  auto t = test::run(cli("words " + q(dir / "w.csv") + " -o " + q(dir / "w.TextGrid")));
  REQUIRE(t.code == 0);
  // Same IPUs from the original, the CSV and the TextGrid made from the CSV (first line names the file).
  auto body = [&](const fs::path& p) {
    auto r = test::run(cli("ipus " + q(p)));
    REQUIRE(r.code == 0);
    return r.out.substr(r.out.find('\n'));
  };
  CHECK(body(dir / "w.csv") == body(tg));
  CHECK(body(dir / "w.TextGrid") == body(tg));
  CHECK(test::run(cli("words " + q(tg) + " -o " + q(dir / "w.txt"))).code == 2);
  auto p = test::run(cli("words " +
                         q(test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid")) +
                         " --tier 'syllable nuclei' -o " + q(dir / "p.csv")));
  CHECK(p.code == 1);
  CHECK(p.err.find("is a point tier") != std::string::npos);
}

TEST_CASE("ELAN .eaf: words lists and converts it, session new reads a tier of it and an OpenFace CSV") {
  REQUIRE_SHARED(kMfa);
  REQUIRE_SHARED(kGreta);
  auto dir = test::scratch("cli_eaf");
  const fs::path fixture = fs::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures/eaf/two_speakers.eaf";
  auto l = test::run(cli("words " + q(fixture)));
  REQUIRE_MESSAGE(l.code == 0, l.err);
  CHECK(l.out.find("\"words\"") != std::string::npos);
  CHECK(l.out.find("\"brows\"") != std::string::npos);
  CHECK(l.out.find("\"gloss\"") == std::string::npos);  // symbolic: no times of its own

  // TextGrid -> .eaf -> TextGrid keeps the words and therefore the IPUs.
  auto w = test::run(cli("words " + q(test::shared(kMfa)) + " -o " + q(dir / "mfa.eaf")));
  REQUIRE_MESSAGE(w.code == 0, w.err);
  CHECK(w.out.find("(ELAN EAF 3.0)") != std::string::npos);
  auto i2 = test::run(cli("ipus " + q(dir / "mfa.eaf")));
  REQUIRE_MESSAGE(i2.code == 0, i2.err);
  CHECK(i2.out.find("10 IPUs, 58 words") != std::string::npos);

  auto n = test::run(cli("session new --audio " + q(test::shared(kWav)) + " --words " + q(dir / "mfa.eaf") +
                         " --tier words --openface " + q(test::shared(kGreta)) + " -o " + q(dir / "s.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  CHECK(n.out.find("71 frames at 24 fps") != std::string::npos);
  CHECK(fs::exists(dir / "s.gt.csv"));
  auto s = test::run(cli("session show " + q(dir / "s.json")));
  REQUIRE_MESSAGE(s.code == 0, s.err);
  CHECK(s.out.find("58 words, 10 IPUs") != std::string::npos);
  CHECK(s.out.find("s.gt.csv: 71 frames") != std::string::npos);

  // A missing tier lists the .eaf's tiers; --gt with --openface is a usage error.
  auto t = test::run(cli("session new --audio " + q(test::shared(kWav)) + " --words " + q(fixture) +
                         " --tier phones -o " + q(dir / "t.json")));
  CHECK(t.code == 1);
  CHECK(t.err.find("two_speakers.eaf") != std::string::npos);
  CHECK(t.err.find("\"brows\" (interval tier)") != std::string::npos);
  CHECK(test::run(cli("session new --audio " + q(test::shared(kWav)) + " --words " + q(fixture) + " --gt x.csv" +
                      " --openface " + q(test::shared(kGreta)) + " -o " + q(dir / "u.json")))
            .code == 2);
  // Broken .eaf files: one error each, naming the file.
  for (const char* bad : {"unknown_slot.eaf", "overlap.eaf"}) {
    auto b = test::run(cli("words " + q(fs::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures/eaf" / bad)));
    CHECK(b.code == 1);
    CHECK(b.err.find(bad) != std::string::npos);
    CHECK(std::count(b.err.begin(), b.err.end(), '\n') == 1);
  }
}
