// Session JSON: load with resolved paths, save with relative paths, unknown keys kept, bad files.
#include <doctest/doctest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/session.hpp"

using namespace upperface;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {
void write(const fs::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }
std::string load_error(const fs::path& p, SessionLoadOptions opt = {}) {
  try {
    load_session(p, opt);
  } catch (const FileError& e) {
    CHECK(e.path() == p);
    return e.what();
  }
  FAIL("no FileError for " << p);
  return {};
}
// A folder with the files a session names: data/a.wav, data/a.TextGrid, gt.csv, pred/p.csv.
fs::path make_tree(const std::string& name) {
  auto dir = test::scratch(name);
  fs::create_directories(dir / "data");
  fs::create_directories(dir / "pred");
  for (auto f : {"data/a.wav", "data/a.TextGrid", "gt.csv", "pred/p.csv"}) write(dir / f, "x");
  return dir;
}
const char* kSession = R"({
  "format": "upperface-session", "version": 1, "name": "demo",
  "audio": "data/a.wav",
  "words": {"path": "data/a.TextGrid", "tier": "words", "aligner": "mfa"},
  "ground_truth": {"path": "gt.csv", "synthetic": true},
  "predictions": [{"name": "greedy", "path": "pred/p.csv", "model": "m.safetensors",
                   "decoding": {"mode": "greedy"}, "created": "2026-12-12T10:00:00Z", "score": 3}],
  "annotations": {"path": "notes.TextGrid"},
  "future_key": {"nested": [1, 2]}
})";
}  // namespace

TEST_CASE("a session loads with absolute paths and typed fields") {
  auto dir = make_tree("session_load");
  write(dir / "s.json", kSession);
  Session s = load_session(dir / "s.json");
  CHECK(s.name == "demo");
  CHECK(s.audio == (fs::absolute(dir) / "data/a.wav").lexically_normal());
  CHECK(s.words.path.is_absolute());
  CHECK(s.words.tier == "words");
  REQUIRE(s.ground_truth);
  CHECK(s.ground_truth->synthetic);
  REQUIRE(s.predictions.size() == 1);
  CHECK(s.predictions[0].name == "greedy");
  CHECK(s.predictions[0].decoding["mode"] == "greedy");
  CHECK(s.predictions[0].model == "m.safetensors");
  CHECK(s.prediction("greedy") == &s.predictions[0]);
  CHECK(s.prediction("nope") == nullptr);
  REQUIRE(s.annotations);  // its file need not exist yet
  CHECK(s.annotations->path.filename() == "notes.TextGrid");
}

TEST_CASE("saving writes relative paths and keeps unknown keys, loading it again gives the same") {
  auto dir = make_tree("session_save");
  write(dir / "s.json", kSession);
  Session s = load_session(dir / "s.json");
  s.predictions.push_back({"sampled", dir / "pred/p.csv", "", json{{"mode", "sample"}, {"seed", 7}},
                           now_utc_iso8601(), json::object()});
  fs::create_directories(dir / "sub");
  save_session(s, dir / "sub" / "t.json");  // a different folder: paths are rewritten
  std::ifstream f(dir / "sub" / "t.json");
  json doc = json::parse(f);
  CHECK(doc["format"] == "upperface-session");
  CHECK(doc["version"] == 1);
  CHECK(doc["audio"] == "../data/a.wav");
  CHECK(doc["words"]["path"] == "../data/a.TextGrid");
  CHECK(doc["words"]["aligner"] == "mfa");
  CHECK(doc["predictions"][0]["score"] == 3);
  CHECK(doc["predictions"][1]["path"] == "../pred/p.csv");
  CHECK(doc["future_key"]["nested"][1] == 2);
  CHECK(doc["annotations"]["path"] == "../notes.TextGrid");
  CHECK(std::string(doc["predictions"][1]["created"]).size() == 20);

  Session t = load_session(dir / "sub" / "t.json");
  CHECK(t.audio == s.audio);
  CHECK(t.words.path == s.words.path);
  CHECK(t.ground_truth->path == s.ground_truth->path);
  CHECK(t.predictions.size() == 2);
  CHECK(t.predictions[1].decoding["seed"] == 7);
  CHECK(t.extra["future_key"]["nested"][0] == 1);
}

TEST_CASE("a session made in memory with relative paths saves them relative to its file") {
  auto dir = make_tree("session_mem");
  Session s;
  s.audio = "data/a.wav";
  s.words.path = "data/a.TextGrid";
  save_session(s, dir / "new.json");
  Session t = load_session(dir / "new.json");
  CHECK(t.audio == (fs::absolute(dir) / "data/a.wav").lexically_normal());
  CHECK_FALSE(t.ground_truth);
  CHECK(t.predictions.empty());
  CHECK_FALSE(t.annotations);
}

TEST_CASE("a session naming a file the file system cannot resolve still saves, with that name") {
  // A name longer than NAME_MAX makes the file system refuse to look it up (ENAMETOOLONG); the
  // session is still the user's work and saves, its path made relative without the file system.
  auto dir = make_tree("session_long_name");
  const std::string longname = "words" + std::string(400, 'x') + ".TextGrid";
  write(dir / "s.json", R"({"format": "upperface-session", "version": 1, "audio": "data/a.wav",
                            "words": {"path": ")" + longname + R"("}})");
  SessionLoadOptions opt;
  opt.require_files = false;
  Session s = load_session(dir / "s.json", opt);
  CHECK(s.words.path.is_absolute());
  save_session(s, dir / "t.json");
  std::ifstream f(dir / "t.json");
  json doc = json::parse(f);
  CHECK(doc["words"]["path"] == longname);
  CHECK(doc["audio"] == "data/a.wav");
  // Loading it with its files required names the missing one.
  CHECK(load_error(dir / "t.json").find("is missing") != std::string::npos);
}

TEST_CASE("bad session files give one clear FileError") {
  auto dir = make_tree("session_bad");
  auto with = [&](const std::string& name, const std::string& text) {
    write(dir / name, text);
    return load_error(dir / name);
  };
  CHECK(with("empty.json", "").find("not valid JSON") != std::string::npos);
  CHECK(with("trunc.json", R"({"format": "upperface-session", "version": 1,)").find("not valid JSON") !=
        std::string::npos);
  CHECK(with("array.json", "[1]").find("must be a JSON object") != std::string::npos);
  CHECK(with("fmt.json", R"({"format": "other", "version": 1})").find("'format' is 'other'") !=
        std::string::npos);
  CHECK(with("nofmt.json", R"({"version": 1})").find("missing key 'format'") != std::string::npos);
  CHECK(with("ver.json", R"({"format": "upperface-session", "version": 2})")
            .find("unknown session version 2") != std::string::npos);
  CHECK(with("verstr.json", R"({"format": "upperface-session", "version": "1"})")
            .find("'version' must be an integer") != std::string::npos);
  const std::string head = R"({"format": "upperface-session", "version": 1, )";
  CHECK(with("noaudio.json", head + R"("words": {"path": "data/a.TextGrid"}})").find("missing key 'audio'") !=
        std::string::npos);
  CHECK(with("nowords.json", head + R"("audio": "data/a.wav"})").find("missing key 'words'") !=
        std::string::npos);
  CHECK(with("wordstype.json", head + R"("audio": "data/a.wav", "words": "a.TextGrid"})")
            .find("words: must be a JSON object, got string") != std::string::npos);
  CHECK(with("tiertype.json",
             head + R"("audio": "data/a.wav", "words": {"path": "data/a.TextGrid", "tier": 3}})")
            .find("'words.tier' must be a string, got number") != std::string::npos);
  const std::string ok = head + R"("audio": "data/a.wav", "words": {"path": "data/a.TextGrid"}, )";
  CHECK(with("syn.json", ok + R"("ground_truth": {"path": "gt.csv", "synthetic": "yes"}})")
            .find("'ground_truth.synthetic' must be true or false") != std::string::npos);
  CHECK(with("preds.json", ok + R"("predictions": {}})").find("'predictions' must be an array") !=
        std::string::npos);
  CHECK(with("predname.json", ok + R"("predictions": [{"path": "pred/p.csv"}]})")
            .find("missing key 'predictions[0].name'") != std::string::npos);
  CHECK(
      with(
          "dup.json",
          ok +
              R"("predictions": [{"name": "a", "path": "pred/p.csv"}, {"name": "a", "path": "pred/p.csv"}]})")
          .find("two predictions are named 'a'") != std::string::npos);
  CHECK(with("dec.json", ok + R"("predictions": [{"name": "a", "path": "pred/p.csv", "decoding": 1}]})")
            .find("'decoding' must be a JSON object") != std::string::npos);
  CHECK(with("missing_audio.json", head + R"("audio": "data/zz.wav", "words": {"path": "data/a.TextGrid"}})")
            .find("audio file " + (fs::absolute(dir) / "data/zz.wav").lexically_normal().string() +
                  " is missing") != std::string::npos);
  CHECK(with("missing_pred.json", ok + R"("predictions": [{"name": "b", "path": "pred/none.csv"}]})")
            .find("prediction 'b' file") != std::string::npos);
  // Without the file check the same session loads.
  SessionLoadOptions lax;
  lax.require_files = false;
  CHECK_NOTHROW(load_session(dir / "missing_pred.json", lax));
  CHECK(load_error(dir / "none.json").find("file not found") != std::string::npos);
}
