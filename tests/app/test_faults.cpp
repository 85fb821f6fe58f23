// Fault injection through the release CLI: a full disk during every kind of save (a file-size
// limit in the child, as a quota or a full file system gives), a read-only target folder, and
// kill -9 during long work. Each leaves the previous file intact and a re-run able to finish.
// docs/robustness.md has the table of faults and outcomes; every row names a test here.
#include <doctest/doctest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <thread>

#include "app/run.hpp"
#include "shared_data.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string cli() { return std::string(UPPERFACE_CLI); }

void write(const fs::path& p, const std::string& text) {
  fs::create_directories(p.parent_path());
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f << text;
}

// Every file under `dir` (hidden temporaries included) with its bytes.
std::map<std::string, std::string> snapshot(const fs::path& dir) {
  std::map<std::string, std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (e.is_regular_file()) out[fs::relative(e.path(), dir).string()] = test::slurp(e.path().string());
  return out;
}

// An OpenFace CSV of `rows` frames at 30 fps (about 100 bytes a row).
std::string openface_csv(int rows) {
  std::string s =
      "frame, timestamp, confidence, success, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, "
      "pose_Rx, pose_Ry, pose_Rz\n";
  for (int i = 0; i < rows; ++i) {
    const double v = 1 + std::sin(i * 0.1);
    s += std::to_string(i + 1) + ", " + std::to_string(i / 30.0) + ", 0.98, 1, " + std::to_string(v) + ", " +
         std::to_string(v / 2) + ", 0.1, 0.2, 0.3, 0.4, 0.01, -0.02, 0.03\n";
  }
  return s;
}

// The CLI's error lines ("upperface CMD: error: ..."): exactly one, naming `path`. (Progress lines
// and what a library prints on its own, such as libpng's "Write Error", may surround it.)
void one_error_naming(const std::string& err, const fs::path& path) {
  int errors = 0;
  std::istringstream in(err);
  for (std::string line; std::getline(in, line);)
    if (line.rfind("upperface ", 0) == 0 && line.find(": error: ") != std::string::npos) {
      ++errors;
      CHECK(line.find(path.string()) != std::string::npos);
    }
  CHECK(errors == 1);
}

// One save as a user runs it: `args` writes into `out` (a folder holding only its outputs).
struct Save {
  std::string what, args;
  fs::path out;
};

// The saves of every writer kind: CSV, safetensors, JSON, PNG, glTF, video and a `say` folder.
std::vector<Save> saves(const fs::path& dir) {
  write(dir / "in/openface.csv", openface_csv(300));
  const auto say =
      test::run(cli() + " say \"Keep it safe.\" -o " + (dir / "in/say").string() + " --model none");
  REQUIRE_MESSAGE(say.code == 0, say.err);
  const std::string session = (dir / "in/say/session.json").string();
  const auto o = [&](const std::string& name) { return dir / "out" / name; };
  return {
      {"curves CSV (openface)",
       "openface " + (dir / "in/openface.csv").string() + " -o " + (o("csv") / "c.csv").string(), o("csv")},
      {"checkpoint (init-model)", "init-model -o " + (o("ckpt") / "m.safetensors").string(), o("ckpt")},
      {"session JSON (session new)",
       "session new --audio " + (dir / "in/say/speech.wav").string() + " --words " +
           (dir / "in/say/words.TextGrid").string() + " --name " + std::string(2000, 'n') + " -o " +
           (o("session") / "s.json").string(),
       o("session")},
      {"PNG (pose)", "pose -o " + (o("png") / "p.png").string(), o("png")},
      {"glTF animation (export-anim)",
       "export-anim " + session + " --show gt --gltf " + (o("gltf") / "a.glb").string(), o("gltf")},
      {"video (render)",
       "render " + session + " --show gt -o " + (o("video") / "v.mp4").string() + " --width 320 --height 240",
       o("video")},
      {"say folder (WAV, TextGrid, curves, session)",
       "say \"Keep it safe.\" --model none -o " + (o("say") / "s").string(), o("say")},
  };
}

}  // namespace

TEST_CASE("faults: a full disk during every save leaves the previous file intact, a re-run finishes") {
  const auto dir = test::scratch("faults_disk");
  for (const auto& s : saves(dir)) {
    INFO(s.what << ": upperface " << s.args);
    fs::create_directories(s.out);
    const auto first = test::run(cli() + " " + s.args);
    INFO(first.err);
    REQUIRE(first.code == 0);
    const auto before = snapshot(s.out);
    // 512 bytes per file at most: every one of these outputs is larger.
    const auto full = test::run("sh -c 'ulimit -f 1; exec " + cli() + " " + s.args + "'");
    INFO("full disk: exit " << full.code << ": " << full.err);
    CHECK(full.code == 1);
    one_error_naming(full.err, s.out);
    CHECK(snapshot(s.out) == before);  // nothing half-written, no temporary left behind
    const auto again = test::run(cli() + " " + s.args);
    INFO(again.err);
    CHECK(again.code == 0);
  }
}

TEST_CASE("faults: a read-only target folder is refused naming the file, the previous file stays") {
  const auto dir = test::scratch("faults_readonly");
  // As root, permissions do not stop writes: run the save as nobody instead (the folder stays
  // root's, 0755). Otherwise the folder is made read-only.
  const bool root = ::geteuid() == 0;
  for (const auto& s : saves(dir)) {
    INFO(s.what << ": upperface " << s.args);
    fs::create_directories(s.out);
    const auto first = test::run(cli() + " " + s.args);
    INFO(first.err);
    REQUIRE(first.code == 0);
    const auto before = snapshot(s.out);
    for (const auto& e : fs::recursive_directory_iterator(s.out))
      if (e.is_directory())
        fs::permissions(e.path(), fs::perms::others_read | fs::perms::others_exec, fs::perm_options::add);
    if (!root)
      for (const auto& e : fs::recursive_directory_iterator(s.out))
        if (e.is_directory()) fs::permissions(e.path(), fs::perms::owner_write, fs::perm_options::remove);
    if (!root) fs::permissions(s.out, fs::perms::owner_write, fs::perm_options::remove);
    const std::string as = root ? "setpriv --reuid=65534 --regid=65534 --clear-groups " : "";
    const auto ro = test::run(as + cli() + " " + s.args);
    INFO("read-only: exit " << ro.code << ": " << ro.err);
    CHECK(ro.code == 1);
    one_error_naming(ro.err, s.out);
    if (!root) fs::permissions(s.out, fs::perms::owner_write, fs::perm_options::add);
    if (!root)
      for (const auto& e : fs::recursive_directory_iterator(s.out))
        if (e.is_directory()) fs::permissions(e.path(), fs::perms::owner_write, fs::perm_options::add);
    CHECK(snapshot(s.out) == before);
    CHECK(test::run(cli() + " " + s.args).code == 0);
  }
}

namespace {
// Starts `cmd` in the background; returns its pid.
std::string start(const std::string& cmd, const fs::path& dir) {
  REQUIRE(test::run("(" + cmd + " >" + (dir / "bg.log").string() + " 2>&1 & echo $! > " +
                    (dir / "pid").string() + ")")
              .code == 0);
  return test::slurp((dir / "pid").string());
}
bool alive(const std::string& pid) { return test::run("kill -0 " + pid).code == 0; }
// Waits up to `seconds` for `ready`.
template <class F>
bool wait_for(F ready, double seconds) {
  for (int i = 0; i < int(seconds * 100); ++i) {
    if (ready()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return ready();
}
}  // namespace

TEST_CASE("faults: kill -9 during a render export keeps the previous video, a re-run finishes and removes the temporary") {
  const auto dir = test::scratch("faults_kill_render");
  const auto say = test::run(cli() + " say \"A render that is killed half way through its frames.\" -o " +
                             (dir / "s").string() + " --model none");
  REQUIRE_MESSAGE(say.code == 0, say.err);
  const auto out = dir / "out" / "v.mp4";
  fs::create_directories(out.parent_path());
  const std::string cmd = cli() + " render " + (dir / "s/session.json").string() + " --show gt -o " +
                          out.string() + " --width 320 --height 240";
  REQUIRE(test::run(cmd).code == 0);
  const std::string before = test::slurp(out.string());
  const std::string pid = start("exec " + cmd + " --fps 60 --msaa 4", dir);
  // Killed once its temporary video exists, i.e. mid-export (not merely ffmpeg's log beside it,
  // which can appear first).
  const bool mid = wait_for(
      [&] {
        for (const auto& e : fs::directory_iterator(out.parent_path()))
          if (const auto n = e.path().filename().string(); n[0] == '.' && n.find(".partial-") != std::string::npos)
            return true;
        return false;
      },
      60);
  test::run("kill -9 " + pid);
  CHECK(mid);
  wait_for([&] { return !alive(pid); }, 10);
  CHECK(test::slurp(out.string()) == before);
  const auto temporaries = [&] {  // the saves' hidden temporaries (not ffmpeg's log beside them)
    std::vector<std::string> names;
    for (const auto& e : fs::directory_iterator(out.parent_path()))
      if (const auto n = e.path().filename().string(); n[0] == '.' && n.find(".partial-") != std::string::npos)
        names.push_back(n);
    return names;
  };
  // The killed save's temporary stays behind, named with the dead PID ...
  const auto left = temporaries();
  REQUIRE(left.size() == 1);
  const std::string pid_digits = pid.substr(0, pid.find_first_not_of("0123456789"));
  CHECK(left[0].rfind(".v.partial-" + pid_digits + "-", 0) == 0);
  const auto again = test::run(cmd + " --fps 30");
  INFO(again.err);
  CHECK(again.code == 0);
  CHECK(test::slurp(out.string()) != before);  // the new video replaced the old one whole
  CHECK(temporaries().empty());                // ... until the next save of the video removes it
}

TEST_CASE("faults: kill -9 during stimuli runs keeps every finished stimulus, a re-run finishes") {
  const auto dir = test::scratch("faults_kill_stimuli");
  write(dir / "models/m.safetensors", "checkpoint stand-in");
  json ipus = json::array();
  for (int i = 0; i < 4; ++i) {
    const std::string session = std::string("sessions/s").append(std::to_string(i)).append(".json");
    write(dir / "sessions/a.wav", "stand-in");
    write(dir / "sessions/a.TextGrid", "stand-in");
    write(dir / "sessions/a.gt.csv", "stand-in");
    write(dir / session, json{{"format", "upperface-session"},
                              {"version", 1},
                              {"audio", "a.wav"},
                              {"words", {{"path", "a.TextGrid"}}},
                              {"ground_truth", {{"path", "a.gt.csv"}}}}
                             .dump());
    ipus.push_back({{"id", std::string("u").append(std::to_string(i))},
                    {"session", session},
                    {"start_s", 0.5},
                    {"end_s", 2.5 + 0.05 * i}});
  }
  write(dir / "plan.json", json{{"format", "upperface-study-plan"},
                                {"version", 1},
                                {"name", "kill"},
                                {"seed", 3},
                                {"participants", 4},
                                {"design", "full"},
                                {"conditions",
                                 {{{"id", "GT"}, {"kind", "ground_truth"}},
                                  {{"id", "M"}, {"kind", "model"}, {"model", "models/m.safetensors"}}}},
                                {"ipus", ipus}}
                               .dump());
  const std::string log = (dir / "render.log").string();
  // Each stimulus takes 0.3 s; the run is killed after the third one finished.
  const std::string render = "sleep 0.3 && echo {id} >> " + log + " && printf '%s' {id} > {out}";
  const std::string cmd = cli() + " stimuli " + (dir / "plan.json").string() + " -o " +
                          (dir / "study").string() + " --render-cmd \"" + render + "\"";
  const std::string pid = start("exec " + cmd, dir);
  const bool mid = wait_for(
      [&] {
        const std::string done = test::slurp(log);
        return std::count(done.begin(), done.end(), '\n') >= 3;
      },
      60);
  test::run("kill -9 " + pid);
  CHECK(mid);
  wait_for([&] { return !alive(pid); }, 10);
  CHECK_FALSE(fs::exists(dir / "study/manifest.json"));
  const auto again = test::run(cmd);
  INFO(again.err);
  REQUIRE(again.code == 0);
  CHECK(again.out.find("already done") != std::string::npos);
  const json m = json::parse(std::ifstream(dir / "study/manifest.json"));
  CHECK(m["stimuli"].size() == 8);
  for (const auto& e : m["stimuli"]) {  // each one whole: its content is its own id (the file stem)
    const fs::path f = dir / "study" / e["file"].get<std::string>();
    CHECK(test::slurp(f.string()) == f.stem().string());
  }
}

TEST_CASE("faults: kill -9 during corpus demo resumes to the same corpus") {
  const auto dir = test::scratch("faults_kill_corpus");
  {
    std::ofstream f(dir / "prompts.data");
    f << "( arctic_a0001 \"Author of the danger trail, Philip Steels, etc.\" )\n"
      << "( arctic_a0002 \"Not at this particular case, Tom, apologized Whittemore.\" )\n"
      << "( arctic_a0003 \"For the twentieth time that evening the two men shook hands.\" )\n";
  }
  const std::string args = " --voices 2 --prompts-file " + (dir / "prompts.data").string() + " --jobs 1";
  const std::string cmd = cli() + " corpus demo -o " + (dir / "a").string() + args;
  const std::string pid = start("exec " + cmd, dir);
  // Killed once the first source item is on disk, mid-build.
  const bool mid = wait_for([&] { return fs::exists(dir / "a/source/s01-us-m3/arctic_a0001.gt.csv"); }, 120);
  test::run("kill -9 " + pid);
  CHECK(mid);
  wait_for([&] { return !alive(pid); }, 10);
  const auto resumed = test::run(cmd);
  INFO(resumed.err);
  REQUIRE(resumed.code == 0);
  const auto fresh = test::run(cli() + " corpus demo -o " + (dir / "b").string() + args);
  REQUIRE(fresh.code == 0);
  for (const char* f :
       {"s01-us-m3/arctic_a0001.gt.csv", "s02-gb-f2/arctic_a0003.gt.csv", "s01-us-m3/arctic_a0002.TextGrid"})
    CHECK(test::slurp((dir / "a/source" / f).string()) == test::slurp((dir / "b/source" / f).string()));
  const json ma = json::parse(test::slurp((dir / "a/manifest.json").string()));
  const json mb = json::parse(test::slurp((dir / "b/manifest.json").string()));
  CHECK(ma.at("splits") == mb.at("splits"));
  CHECK(ma.at("recordings").size() == mb.at("recordings").size());
}
