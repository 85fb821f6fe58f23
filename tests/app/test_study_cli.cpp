// `upperface study` and `upperface stimuli` as a user runs them: analysis end to end, bad input,
// a complete study folder, resuming, and a real-audio study over the MFA recordings.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

#include "app/run.hpp"
#include "shared_data.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string cli() { return std::string(UPPERFACE_CLI); }

void write(const fs::path& p, const std::string& text) {
  fs::create_directories(p.parent_path());
  std::ofstream(p) << text;
}

size_t count_lines(const fs::path& p) {
  std::ifstream f(p);
  size_t n = 0;
  for (std::string l; std::getline(f, l);) ++n;
  return n;
}

// Width and height from a PNG's IHDR chunk (big-endian at bytes 16..23).
std::pair<int, int> png_size(const fs::path& p) {
  const std::string b = test::slurp(p.string());
  REQUIRE(b.size() > 24);
  REQUIRE(b.substr(1, 3) == "PNG");
  auto be = [&](size_t o) {
    return int((unsigned char)b[o]) << 24 | int((unsigned char)b[o + 1]) << 16 |
           int((unsigned char)b[o + 2]) << 8 | int((unsigned char)b[o + 3]);
  };
  return {be(16), be(20)};
}

json plan_json(const fs::path& dir, const std::vector<std::string>& conditions) {
  write(dir / "models/m.safetensors", "checkpoint stand-in");
  write(dir / "models/lstm.safetensors", "checkpoint stand-in");
  json conds = json::array();
  for (const auto& c : conditions) {
    if (c == "GT") conds.push_back({{"id", "GT"}, {"kind", "ground_truth"}});
    if (c == "M") conds.push_back({{"id", "M"}, {"kind", "model"}, {"model", "models/m.safetensors"}});
    if (c == "BASE")
      conds.push_back({{"id", "BASE"}, {"kind", "baseline"}, {"model", "models/lstm.safetensors"}});
    if (c == "E") conds.push_back({{"id", "E"}, {"kind", "mismatched"}, {"model", "models/m.safetensors"}});
  }
  return {{"format", "upperface-study-plan"},
          {"version", 1},
          {"name", "cli-test"},
          {"seed", 3},
          {"participants", 4},
          {"design", "full"},
          {"conditions", conds}};
}

}  // namespace

TEST_CASE("study analyze: report, CSVs and the Fig. 2 plot from a ratings CSV") {
  const auto dir = test::scratch("cli_study_analyze");
  // Hand-computable naturalness: A = {1,2,3}, B = {4,5,6} -> F(1, 4) = 13.5. Coherence: A = {4,4,5},
  // B = {4,5,5}. P9 fails the attention check (expected 2, answered 6) and is excluded.
  write(dir / "ratings.csv",
        "participant,condition,stimulus,kind,expected_answer,naturalness,coherence\n"
        "P1,A,A__u1,trial,,1,4\nP2,A,A__u2,trial,,2,4\nP3,A,A__u3,trial,,3,5\n"
        "P1,B,B__u2,trial,,4,4\nP2,B,B__u3,trial,,5,5\nP3,B,B__u1,trial,,6,5\n"
        "P1,A,A__u4,attention,2,2,2\nP9,A,A__u1,trial,,7,7\nP9,B,B__u1,trial,,1,1\nP9,A,A__u4,attention,2,6,"
        "6\n");
  auto r = test::run(cli() + " study analyze " + (dir / "ratings.csv").string() + " -o " +
                     (dir / "out").string() + " --conditions B,A");
  REQUIRE(r.code == 0);
  CHECK(r.out.find("F(1, 4) = 13.500") != std::string::npos);
  for (const char* f : {"report.md", "report.json", "summary.csv", "tests.csv", "ratings.png"})
    CHECK(fs::file_size(dir / "out" / f) > 0);
  const json rep = json::parse(std::ifstream(dir / "out/report.json"));
  CHECK(rep["conditions"] == json::array({"B", "A"}));
  CHECK(rep["participants"] == 3);
  CHECK(rep["excluded_participants"] == json::array({"P9"}));
  REQUIRE(rep["factors"].size() == 2);
  CHECK(rep["factors"][0]["factor"] == "naturalness");
  CHECK(rep["factors"][0]["anova"]["f"].get<double>() == doctest::Approx(13.5));
  CHECK(rep["factors"][0]["anova"]["df_within"] == 4);
  CHECK(rep["factors"][0]["conditions"][0]["mean"].get<double>() == doctest::Approx(5.0));
  CHECK(rep["factors"][0]["pairs"][0]["mann_whitney"]["p"].get<double>() == doctest::Approx(0.1));
  CHECK(count_lines(dir / "out/summary.csv") == 1 + 2 * 2);
  const auto [w, h] = png_size(dir / "out/ratings.png");
  CHECK(w == 1200);
  CHECK(h == 620);
  // Default output folder: beside the ratings file.
  r = test::run(cli() + " study analyze " + (dir / "ratings.csv").string() + " --per-participant");
  CHECK(r.code == 0);
  CHECK(fs::exists(dir / "ratings-analysis/report.json"));
}

TEST_CASE("study analyze: bad ratings give one clear error with file and line") {
  const auto dir = test::scratch("cli_study_bad");
  write(dir / "ratings.csv", "participant,condition,naturalness\nP1,M,4\nP2,M,nine\n");
  auto r = test::run(cli() + " study analyze " + (dir / "ratings.csv").string());
  CHECK(r.code == 1);
  CHECK(r.err.find((dir / "ratings.csv").string() + ": line 3: naturalness must be a whole number") !=
        std::string::npos);
  CHECK(test::run(cli() + " study analyze " + (dir / "missing.csv").string()).err.find("cannot open") !=
        std::string::npos);
  CHECK(test::run(cli() + " study analyse x.csv").code == 2);  // unknown action
  CHECK(test::run(cli() + " study analyze").code == 2);
  CHECK(test::run(cli() + " study analyze r.csv --level 2").code == 2);
  CHECK(test::run(cli() + " study prepare p.json").code == 2);  // -o required
  CHECK(test::run(cli() + " study --help").code == 0);
}

TEST_CASE("stimuli: a complete, resumable study folder with an external render command") {
  const auto dir = test::scratch("cli_stimuli");
  json plan = plan_json(dir, {"M", "GT", "BASE", "E"});
  json ipus = json::array();
  const char* digits[] = {"0", "1", "2", "3"};
  for (int i = 0; i < 4; ++i) {
    const std::string session = std::string("sessions/s").append(digits[i]).append(".json");
    write(dir / "sessions/a.wav", "stand-in");
    write(dir / "sessions/a.TextGrid", "stand-in");
    write(dir / "sessions/a.gt.csv", "stand-in");
    write(dir / session, json{{"format", "upperface-session"},
                              {"version", 1},
                              {"audio", "a.wav"},
                              {"words", {{"path", "a.TextGrid"}}},
                              {"ground_truth", {{"path", "a.gt.csv"}}}}
                             .dump());
    ipus.push_back({{"id", std::string("u").append(digits[i])},
                    {"session", session},
                    {"start_s", 0.5},
                    {"end_s", 2.5 + 0.05 * i}});
  }
  plan["ipus"] = ipus;
  write(dir / "plan.json", plan.dump(2));
  const std::string log = (dir / "render.log").string();
  // Writes a small "video" naming what it shows and logs every call; fails on BASE__u2 when FAIL exists.
  const std::string cmd = "test ! -e " + (dir / "FAIL").string() + " -o {id} != BASE__u2 && echo {id} >> " +
                          log + " && printf '%s %s %s' {condition} {session} {audio_session} > {out}";
  const std::string base =
      cli() + " stimuli " + (dir / "plan.json").string() + " -o " + (dir / "study").string();
  write(dir / "FAIL", "");
  auto r = test::run(base + " -j 2 --render-cmd \"" + cmd + "\"");
  CHECK(r.code == 1);
  CHECK(r.err.find("stimulus BASE__u2 failed") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "study/manifest.json"));
  const size_t first = count_lines(log);
  CHECK(first >= 1);
  CHECK(first < 16);
  fs::remove(dir / "FAIL");
  r = test::run(base + " --render-cmd \"" + cmd + "\"");
  REQUIRE(r.code == 0);
  CHECK(count_lines(log) == 16);  // only the missing ones were rendered on resume
  CHECK(r.out.find(std::to_string(16 - (16 - first)) + " already done") != std::string::npos);
  for (const char* f :
       {"plan.json", "stimuli.json", "orders.csv", "questionnaire.csv", "manifest.csv", "manifest.json"})
    CHECK(fs::exists(dir / "study" / f));
  CHECK(count_lines(dir / "study/orders.csv") == 1 + 4 * (16 + 2));
  CHECK(count_lines(dir / "study/questionnaire.csv") == 7);
  // Checksums agree with coreutils' sha256sum; E plays another IPU's session audio.
  const json m = json::parse(std::ifstream(dir / "study/manifest.json"));
  REQUIRE(m["stimuli"].size() == 16);
  for (const auto& e : m["stimuli"]) {
    const auto path = dir / "study" / e["file"].get<std::string>();
    auto sum = test::run("sha256sum " + path.string());
    CHECK(sum.out.substr(0, 64) == e["sha256"].get<std::string>());
    const std::string content = test::slurp(path.string());
    if (e["condition"] == "E") {
      CHECK(e["audio_ipu"] != e["source_ipu"]);
      const std::string audio_session = std::string("s").append(e["audio_ipu"].get<std::string>().substr(1));
      CHECK(content.find(audio_session) != std::string::npos);
    } else {
      CHECK(e["audio_ipu"] == e["source_ipu"]);
    }
  }
  // A third run renders nothing.
  r = test::run(base + " --render-cmd \"" + cmd + "\"");
  CHECK(r.code == 0);
  CHECK(count_lines(log) == 16);
  // Usage errors.
  // Without --render-cmd the in-process renderer loads the checkpoints first: the stand-ins fail.
  r = test::run(base);
  CHECK(r.code == 1);
  CHECK(r.err.find("m.safetensors") != std::string::npos);
  CHECK(test::run(base + " --render-cmd 'touch {outt}'").code == 2);
  CHECK(test::run(base + " --plan-only -j 0").code == 2);
  write(dir / "bad.json", "{\"format\": \"upperface-study-plan\", \"participants\": -1}");
  r = test::run(cli() + " stimuli " + (dir / "bad.json").string() + " -o x --plan-only");
  CHECK(r.code == 1);
  CHECK(r.err.find("bad.json: participants: must be in 1..100000") != std::string::npos);
}

TEST_CASE("stimuli over real recordings: audio cut with ffmpeg, E plays the paired IPU's audio") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  if (test::run("ffmpeg -version").code != 0) {
    UPPERFACE_SKIP("ffmpeg is not installed");
  }
  const auto dir = test::scratch("cli_stimuli_mfa");
  json plan = plan_json(dir, {"GT", "E"});
  const std::string a = test::shared("data/speech/mfa/acoustic_corpus.wav").string();
  const std::string c = test::shared("data/speech/mfa/cold_corpus.wav").string();
  // IPUs of the MFA recordings (word-tier silences >= 0.3 s), two per recording.
  plan["ipus"] = {
      {{"id", "acoustic_2"}, {"audio", a}, {"utterance", "acoustic"}, {"start_s", 8.02}, {"end_s", 11.80}},
      {{"id", "acoustic_5"}, {"audio", a}, {"utterance", "acoustic"}, {"start_s", 18.35}, {"end_s", 22.33}},
      {{"id", "cold_1"}, {"audio", c}, {"utterance", "cold"}, {"start_s", 1.24}, {"end_s", 5.55}},
      {{"id", "cold_6"}, {"audio", c}, {"utterance", "cold"}, {"start_s", 19.65}, {"end_s", 23.44}}};
  plan["render"] = {{"fps", 12}, {"width", 64}, {"height", 48}};
  write(dir / "plan.json", plan.dump(2));
  const std::string cmd =
      "ffmpeg -nostdin -loglevel error -y -f lavfi -i color=c=gray:s={width}x{height}:r={fps} -ss "
      "{audio_start} "
      "-t {duration} -i {audio_wav} -t {duration} -c:v libx264 -preset ultrafast -pix_fmt yuv420p -c:a aac "
      "{out}";
  auto r = test::run(cli() + " stimuli " + (dir / "plan.json").string() + " -o " + (dir / "study").string() +
                     " --render-cmd \"" + cmd + "\"");
  REQUIRE(r.code == 0);
  const json m = json::parse(std::ifstream(dir / "study/manifest.json"));
  REQUIRE(m["stimuli"].size() == 8);
  for (const auto& e : m["stimuli"]) {
    const auto path = dir / "study" / e["file"].get<std::string>();
    auto probe = test::run("ffprobe -v error -show_entries format=duration -of csv=p=0 " + path.string());
    REQUIRE(probe.code == 0);
    CAPTURE(e.dump());
    CHECK(std::stod(probe.out) == doctest::Approx(e["duration_s"].get<double>()).epsilon(0.06));
    if (e["condition"] == "E") {
      // Pairs cross recordings and stay within 10 % of the source duration.
      CHECK(e["audio_ipu"].get<std::string>().substr(0, 4) !=
            e["source_ipu"].get<std::string>().substr(0, 4));
    }
  }
}

namespace {
// A session of `seconds` of a gliding tone with two IPUs of words and synthetic ground truth
// (AU01 ramps up over the session, so every cut shows a different brow height).
fs::path tone_session(const fs::path& dir, const std::string& name, double seconds,
                      const std::string& words) {
  const int rate = 16000, n = int(seconds * rate);
  {
    // 16-bit PCM WAV by hand (the app tests link only the core, which has write_wav, but keep
    // this fixture independent of the code under test).
    std::ofstream f(dir / (name + ".wav"), std::ios::binary);
    auto u32 = [&](uint32_t v) { f.write(reinterpret_cast<const char*>(&v), 4); };
    auto u16 = [&](uint16_t v) { f.write(reinterpret_cast<const char*>(&v), 2); };
    f.write("RIFF", 4);
    u32(uint32_t(36 + 2 * n));
    f.write("WAVEfmt ", 8);
    u32(16), u16(1), u16(1), u32(uint32_t(rate)), u32(uint32_t(2 * rate)), u16(2), u16(16);
    f.write("data", 4);
    u32(uint32_t(2 * n));
    double phase = 0;
    for (int i = 0; i < n; ++i) {
      phase += 2 * M_PI * (140.0 + 60.0 * i / n) / rate;
      u16(uint16_t(int16_t(6000 * std::sin(phase))));
    }
  }
  write(dir / (name + ".words.csv"), "start_s,end_s,word\n" + words);
  {
    std::ofstream f(dir / (name + ".gt.csv"));
    f << "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz,fps,synthetic,"
         "source\n";
    const int frames = int(seconds * 25);
    for (int k = 0; k < frames; ++k)
      f << k + 1 << "," << k / 25.0 << "," << 5.0 * k / frames << ",0,0,0,0,0,0," << 0.2 * k / frames
        << ",0,25,1,synthetic:test-ramp\n";
  }
  write(dir / (name + ".session.json"),
        json{{"format", "upperface-session"},
             {"version", 1},
             {"audio", name + ".wav"},
             {"words", {{"path", name + ".words.csv"}}},
             {"ground_truth", {{"path", name + ".gt.csv"}, {"synthetic", true}}}}
            .dump());
  return dir / (name + ".session.json");
}

// A small random transformer (init-model) that reads the built-in 100-d embeddings: fast to decode.
fs::path tiny_model(const fs::path& dir, const std::string& name, int seed) {
  write(dir / "tiny.json", R"({"d_model": 16, "n_heads": 2, "d_ff": 32, "enc_layers": 1, "cmam_layers": 1,
                                "dec_layers": 1, "bins": 16, "f0_frames_per_word": 20})");
  const fs::path p = dir / (name + ".safetensors");
  auto r = test::run(cli() + " init-model -o " + p.string() + " --config " + (dir / "tiny.json").string() +
                     " --text-dim 100 --text-embedding wink-glove-100d-50k --seed " + std::to_string(seed));
  REQUIRE(r.code == 0);
  return p;
}

std::string probe_one(const fs::path& f, const std::string& what) {
  auto r = test::run("ffprobe -v error " + what + " -of default=noprint_wrappers=1:nokey=1 " + f.string());
  REQUIRE(r.code == 0);
  return r.out;
}
}  // namespace

TEST_CASE("stimuli in process: M, BASE, E and a sampling variant rendered with their sound") {
  const auto dir = test::scratch("cli_stimuli_inproc");
  fs::create_directories(dir);
  const std::string words = "0.10,0.45,hello\n0.50,0.90,world\n1.20,1.55,good\n1.60,1.90,morning\n";
  tone_session(dir, "s0", 2.0, words);
  tone_session(dir, "s1", 2.1, "0.10,0.45,the\n0.50,0.85,house\n1.20,1.55,is\n1.60,1.95,red\n");
  tiny_model(dir, "m", 3);
  tiny_model(dir, "base", 4);
  json plan = {{"format", "upperface-study-plan"},
               {"version", 1},
               {"name", "inproc"},
               {"seed", 5},
               {"participants", 5},
               {"design", "full"},
               {"render", {{"fps", 12}, {"width", 64}, {"height", 48}, {"mouth", "blur"}}},
               {"conditions",
                {{{"id", "M"}, {"kind", "model"}, {"model", "m.safetensors"}},
                 {{"id", "BASE"}, {"kind", "baseline"}, {"model", "base.safetensors"}},
                 {{"id", "E"}, {"kind", "mismatched"}, {"model", "m.safetensors"}},
                 {{"id", "M_T07"},
                  {"kind", "model"},
                  {"model", "m.safetensors"},
                  {"options", {{"temperature", 0.7}, {"seed", 9}}}}}},
               {"sessions", {"s0.session.json", "s1.session.json"}},
               {"select", {{"min_s", 0.5}, {"max_s", 2.0}}}};
  write(dir / "plan.json", plan.dump(2));
  const std::string cmd =
      cli() + " stimuli " + (dir / "plan.json").string() + " -o " + (dir / "study").string();
  auto r = test::run(cmd + " -j 2");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const json m = json::parse(std::ifstream(dir / "study/manifest.json"));
  REQUIRE(m["stimuli"].size() == 16);  // 4 conditions x 4 IPUs
  std::map<std::string, std::string> sums;
  for (const auto& e : m["stimuli"]) {
    const auto path = dir / "study" / e["file"].get<std::string>();
    CAPTURE(e.dump());
    // One ffprobe per file: video codec, size, decoded frames and duration, then audio codec and duration.
    const std::string info =
        probe_one(path, "-count_frames -show_entries stream=codec_name,width,height,nb_read_frames,duration");
    std::vector<std::string> f;
    std::istringstream ls(info);
    for (std::string l; std::getline(ls, l);) f.push_back(l);
    REQUIRE(f.size() == 8);  // h264, 64, 48, duration, frames; aac, duration, audio frames
    const double d = e["duration_s"].get<double>();
    CHECK(f[0] == "h264");
    CHECK(f[1] == "64");
    CHECK(f[2] == "48");
    CHECK(std::abs(std::stod(f[3]) - d) <= 1.0 / 12);
    CHECK(std::stol(f[4]) == std::lround(d * 12));
    CHECK(f[5] == "aac");
    CHECK(std::abs(std::stod(f[6]) - d) <= 1.0 / 12);
    sums[e["condition"].get<std::string>() + "|" + e["source_ipu"].get<std::string>()] = e["sha256"];
    if (e["condition"] == "E")
      CHECK(e["audio_ipu"].get<std::string>().substr(0, 2) !=
            e["source_ipu"].get<std::string>().substr(0, 2));
  }
  // Different motion gives different videos: M vs BASE (another checkpoint), M vs the sampled
  // variant; E shows M's motion with other audio, so it differs from M too.
  for (const char* ipu : {"s0_1", "s1_2"}) {
    const std::string u(ipu);
    CHECK(sums["M|" + u] != sums["BASE|" + u]);
    CHECK(sums["M|" + u] != sums["M_T07|" + u]);
    CHECK(sums["M|" + u] != sums["E|" + u]);
  }
  // Resumable: a rerun renders nothing.
  r = test::run(cmd);
  CHECK(r.code == 0);
  CHECK(r.out.find("0 rendered, 16 already done") != std::string::npos);
  // A bad condition option is one error naming the plan and the key, before anything renders.
  plan["conditions"][3]["options"] = {{"temprature", 0.7}};
  write(dir / "bad.json", plan.dump(2));
  r = test::run(cli() + " stimuli " + (dir / "bad.json").string() + " -o " + (dir / "bad").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("bad.json: conditions[3].options: unknown option 'temprature'") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "bad"));
  // expected is the distribution's own mean: with sampling it is refused the same way.
  plan["conditions"][3]["options"] = {{"expected", true}, {"draws", 4}};
  write(dir / "bad.json", plan.dump(2));
  r = test::run(cli() + " stimuli " + (dir / "bad.json").string() + " -o " + (dir / "bad").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("bad.json: conditions[3].options: expected is the distribution's own mean") !=
        std::string::npos);
}

TEST_CASE("study plan: a plan over sessions in one command, then stimuli renders it") {
  const auto dir = test::scratch("cli_study_plan");
  fs::create_directories(dir / "corpus");
  const std::string words = "0.10,0.45,hello\n0.50,0.90,world\n1.20,1.55,good\n1.60,1.90,morning\n";
  tone_session(dir / "corpus", "s0", 2.0, words);
  tone_session(dir / "corpus", "s1", 2.1, "0.10,0.45,the\n0.50,0.85,house\n1.20,1.55,is\n1.60,1.95,red\n");
  tiny_model(dir, "m", 3);
  auto r = test::run(cli() + " study plan " + (dir / "corpus").string() + " --model " +
                     (dir / "m.safetensors").string() +
                     " --n 4 --min-s 0.5 --max-s 2 --participants 4 --width 64 " +
                     "--height 48 --fps 10 -o " + (dir / "plan.json").string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  const json plan = json::parse(std::ifstream(dir / "plan.json"));
  CHECK(plan["ipus"].size() == 4);
  CHECK(plan["conditions"].size() == 3);  // M, GT, E
  CHECK(plan["design"] == "full");        // 4 IPUs is not a multiple of 3 conditions
  r = test::run(cli() + " stimuli " + (dir / "plan.json").string() + " -o " + (dir / "study").string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(json::parse(std::ifstream(dir / "study/manifest.json"))["stimuli"].size() == 12);
  // Usage errors and too few IPUs.
  CHECK(test::run(cli() + " study plan " + (dir / "corpus").string() + " -o p.json").code ==
        2);  // no --model
  r = test::run(cli() + " study plan " + (dir / "corpus").string() + " --model " +
                (dir / "m.safetensors").string() + " --n 40 --min-s 0.5 -o " + (dir / "p.json").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("fewer than the 40 asked for") != std::string::npos);
  CHECK(test::run(cli() + " study plan " + (dir / "nothing").string() + " --model x -o p.json").code == 1);
}
