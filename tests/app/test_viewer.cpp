// upperface-view on a private Xvfb (xvfb.hpp): a scripted session (open, play, scrub, drag, undo,
// edit, save, reopen) through the real UI loop with synthetic mouse and keys; screenshots of every panel.
#include <doctest/doctest.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>

#include "app/run.hpp"
#include "app/xvfb.hpp"
#include "shared_data.hpp"

namespace fs = std::filesystem;

namespace {

std::string viewer() { return UPPERFACE_VIEWER; }

// The display's environment for a viewer command ("DISPLAY=:N XAUTHORITY=FILE ").
std::string on_display() { return test::Xvfb::get()->env(); }

// Skips when the viewer was not built (no GL libraries); fails when it was but no display starts.
#define REQUIRE_VIEWER()                                                      \
  do {                                                                        \
    if (viewer().empty()) UPPERFACE_SKIP("upperface-view was not built");     \
    std::string why;                                                          \
    if (!test::Xvfb::get(&why)) FAIL("no X display for the viewer: " << why); \
  } while (0)

// Curves CSV in the project's layout, written here independently of the code under test:
// slow sines per channel (AUs in 0..5, rotations in radians), 24 fps.
void write_curves(const fs::path& p, double dur, double phase, bool synthetic, const std::string& source) {
  std::ofstream f(p);
  f << "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz,fps,synthetic,"
       "source\n";
  const int n = int(dur * 24);
  for (int k = 0; k < n; ++k) {
    const double t = k / 24.0;
    f << k + 1 << "," << t;
    for (int c = 0; c < 6; ++c) f << "," << 2.0 + 1.5 * std::sin(t * (0.9 + 0.15 * c) + c + phase);
    for (int c = 0; c < 3; ++c) f << "," << 0.1 * std::sin(t * (0.5 + 0.3 * c) + phase);
    f << ",24," << (synthetic ? 1 : 0) << "," << source << "\n";
  }
}

// A session over the real MFA recording (26.7 s) with a synthetic ground truth and a prediction.
fs::path make_session(const fs::path& dir) {
  fs::copy_file(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"), dir / "words.TextGrid");
  write_curves(dir / "gt.csv", 26.7, 0.0, true, "synthetic:test-sines");
  write_curves(dir / "pred.csv", 26.7, 0.8, false, "model:test-sines");
  std::ofstream(dir / "demo.session.json") << R"({"format": "upperface-session", "version": 1, "name": "demo",
  "audio": ")" << test::shared("data/speech/mfa/acoustic_corpus.wav").string()
                                           << R"(",
  "words": {"path": "words.TextGrid", "tier": "words"},
  "ground_truth": {"path": "gt.csv", "synthetic": true},
  "predictions": [{"name": "sines", "path": "pred.csv", "model": "none", "decoding": {"mode": "greedy"},
                   "created": "2026-12-12T10:00:00Z"}]})";
  return dir / "demo.session.json";
}

test::RunResult run_script(const fs::path& dir, const std::string& script, const std::string& extra = "") {
  std::ofstream(dir / "script.txt") << script;
  // HOME points into the scratch folder so the recent-sessions list is the test's own.
  return test::run("HOME=" + dir.string() + " " + on_display() + viewer() + " --script " +
                   (dir / "script.txt").string() + " --screenshots " + (dir / "shots").string() + " " +
                   extra);
}

// Width and height from a PNG's IHDR chunk.
std::pair<int, int> png_size(const fs::path& p) {
  const std::string b = test::slurp(p.string());
  if (b.size() < 24 || b.compare(1, 3, "PNG") != 0) return {0, 0};
  auto be32 = [&](size_t o) {
    return int((unsigned char)b[o]) << 24 | int((unsigned char)b[o + 1]) << 16 |
           int((unsigned char)b[o + 2]) << 8 | int((unsigned char)b[o + 3]);
  };
  return {be32(16), be32(20)};
}

}  // namespace

TEST_CASE("viewer: open, play, scrub, drag a boundary, undo, edit a curve and a word, save, reopen") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const fs::path dir = test::scratch("viewer_sequence");
  const fs::path session = make_session(dir);
  // Word 4 is "acoustic" [1.46, 1.89], word 5 "corpus" [1.89, 2.49] (the MFA TextGrid).
  const std::string script = "open " + session.string() + R"(
expect synthetic 1
expect modified 0
expect label words 4 acoustic
screenshot all-panels
screenshot head head
screenshot toolbar toolbar
screenshot waveform waveform
screenshot f0 f0
screenshot words words
screenshot ipus ipus
screenshot curves-AU01 AU01
screenshot curves-RY RY
zoom 0 4
play 0.5
expect playhead 0.5 0.04
expect playing 0
expect head-lod 0
key space
wait 2
expect playing 1
expect head-lod 1
screenshot head-playing head
key space
wait 2
expect playing 0
expect head-lod 0
scrub 1.0 2.0
expect playhead 2.0 0.02
key right
expect playhead 2.041667 0.001
drag-boundary words 4 end 2.0
expect boundary words 4 end 2.0 0.01
expect boundary words 5 start 2.0 0.01
expect modified 1
expect title-modified 1
screenshot dragged-boundary words
key ctrl+z
expect boundary words 4 end 1.89 0.000001
expect boundary words 5 start 1.89 0.000001
expect modified 0
key ctrl+y
expect boundary words 4 end 2.0 0.01
key ctrl+z
expect undo-depth 0
key d
draw-stroke AU01 1.0 4.5 2.0 4.5
expect curve truth AU01 1.5 4.5 0.2
expect curve truth AU01 0.5 2.70 0.1
key escape
select words 4
key f2
wait 1
type acoustical
key enter
wait 1
expect label words 4 acoustical
drag-tier annotations 3.0 3.5
wait 1
type nod
key enter
wait 1
expect count annotations 1
expect label annotations 0 nod
screenshot annotations annotations
screenshot edited
close
wait 1
expect session-open 1
screenshot close-prompt
key escape
key ctrl+s
expect no-error
expect modified 0
expect title-modified 0
reopen
expect label words 4 acoustical
expect label words 5 corpus
expect boundary words 4 end 1.89 0.000001
expect label annotations 0 nod
expect boundary annotations 0 start 3.0 0.02
expect curve truth AU01 1.5 4.5 0.2
expect modified 0
)";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  // What the save wrote, read back here without the viewer's code.
  const std::string words = test::slurp((dir / "words.TextGrid").string());
  CHECK(words.find("\"acoustical\"") != std::string::npos);
  CHECK(words.find("\"phones\"") != std::string::npos);  // the file's other tier is kept
  const std::string notes = test::slurp((dir / "demo.session.annotations.TextGrid").string());
  CHECK(notes.find("\"nod\"") != std::string::npos);
  CHECK(notes.find("\"ipus\"") != std::string::npos);
  CHECK(test::slurp(session.string()).find("demo.session.annotations.TextGrid") != std::string::npos);
  CHECK(test::slurp((dir / "pred.csv").string()).find("model:test-sines") != std::string::npos);  // untouched
  CHECK_FALSE(fs::exists(dir / "demo.session.json.autosave"));
  CHECK(test::slurp((dir / ".config/upperface/recent.json").string()).find(session.string()) !=
        std::string::npos);
  for (const char* shot : {"all-panels", "edited", "close-prompt"}) {
    const auto [w, h] = png_size(dir / "shots" / (std::string(shot) + ".png"));
    CHECK(w == 1280);
    CHECK(h == 800);
  }
  for (const char* shot : {"head", "toolbar", "waveform", "f0", "words", "ipus", "annotations", "curves-AU01",
                           "curves-RY", "dragged-boundary"}) {
    const auto [w, h] = png_size(dir / "shots" / (std::string(shot) + ".png"));
    CHECK_MESSAGE(w > 200, shot);
    CHECK_MESSAGE(h > 10, shot);
  }
}

TEST_CASE("viewer: speed, IPU loop, split and merge, autosave to a side file and recovery") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const fs::path dir = test::scratch("viewer_autosave");
  const fs::path session = make_session(dir);
  auto r = run_script(dir, "open " + session.string() + R"(
zoom 0 4
speed 2
scrub 1.5 1.5
play 0.5
expect playhead 2.5 0.04
speed 0.25
play 0.4
expect playhead 2.6 0.02
speed 1
key l
scrub 3.8 3.8
play 0.5
expect playhead 1.42 0.02
key l
select words 5
scrub 2.2 2.2
key enter
expect count words 72
expect label words 5 corpus
expect boundary words 6 start 2.2 0.02
select words 5
key m
expect count words 71
expect label words 5 corpus
select words 4
key m
expect label words 4 acoustic corpus
wait 2
expect file )" + dir.string() + R"(/demo.session.json.autosave
)",
                      "--autosave-every 0");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(test::slurp((dir / "words.TextGrid").string()).find("\"acoustic corpus\"") ==
        std::string::npos);  // unsaved
  // A new run finds the newer autosave and recovers it as an undoable, unsaved edit.
  r = run_script(dir, "open " + session.string() + R"(
expect status-contains autosave
expect label words 4 acoustic
recover-autosave
expect label words 4 acoustic corpus
expect modified 1
key ctrl+z
expect label words 4 acoustic
)");
  INFO(r.err);
  CHECK(r.code == 0);
}

TEST_CASE("faults: kill -9 during viewer autosave leaves the session and a readable autosave") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const fs::path dir = test::scratch("viewer_autosave_kill");
  const fs::path session = make_session(dir);
  const std::string session_before = test::slurp(session.string());
  const std::string words_before = test::slurp((dir / "words.TextGrid").string());
  // Edits that autosave after every change, then a long wait: killed once the autosave exists.
  std::string script = "open " + session.string() + "\nzoom 0 4\n";
  for (int i = 0; i < 20; ++i) script += "select words 4\nkey m\nwait 0.2\n";
  script += "wait 60\nquit\n";
  std::ofstream(dir / "script.txt") << script;
  const std::string cmd = "HOME=" + dir.string() + " " + on_display() + "exec " + viewer() + " --script " +
                          (dir / "script.txt").string() + " --autosave-every 0";
  REQUIRE(test::run("(" + cmd + " >" + (dir / "bg.log").string() + " 2>&1 & echo $! > " +
                    (dir / "pid").string() + ")")
              .code == 0);
  const std::string pid = test::slurp((dir / "pid").string());
  const fs::path autosave = dir / "demo.session.json.autosave";
  bool seen = false;
  for (int i = 0; i < 6000 && !seen; ++i) {
    seen = fs::exists(autosave);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // into the next autosaves
  test::run("kill -9 " + pid);
  CHECK(seen);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  CHECK(test::slurp(session.string()) == session_before);
  CHECK(test::slurp((dir / "words.TextGrid").string()) == words_before);
  if (fs::exists(autosave)) {
    CHECK(nlohmann::json::parse(test::slurp(autosave.string())).is_object());
    // The next run finds it and offers recovery; recovering it works.
    const auto r =
        run_script(dir, "open " + session.string() +
                            "\nexpect status-contains autosave\nrecover-autosave\nexpect no-error\nquit\n");
    INFO(r.err);
    CHECK(r.code == 0);
  }
}

TEST_CASE("viewer: bad input gets one clear error and the right exit code") {
  REQUIRE_VIEWER();
  const fs::path dir = test::scratch("viewer_errors");
  auto r = test::run(on_display() + viewer() + " " + (dir / "missing.session.json").string() +
                     " --bench-frames 1");
  CHECK(r.code == 1);
  CHECK(r.err.find("missing.session.json") != std::string::npos);
  r = test::run(viewer() + " --bench-frames 5");
  CHECK(r.code == 2);
  CHECK(r.err.find("--bench-frames needs a SESSION") != std::string::npos);
  r = test::run(viewer() + " --size 10x10");
  CHECK(r.code == 2);
  r = test::run(viewer() + " --head-lod 0");
  CHECK(r.code == 2);
  CHECK(r.err.find("--head-lod needs a share of triangles in 0.05..1, got '0'") != std::string::npos);
  r = test::run(viewer() + " " + (dir / "x.session.json").string() + " --bench-load 1");
  CHECK(r.code == 2);
  CHECK(r.err.find("--bench-load needs --bench-frames") != std::string::npos);
  r = test::run(viewer() + " --no-such-option");
  CHECK(r.code == 2);
  r = test::run(viewer() + " --help");
  CHECK(r.code == 0);
  CHECK(r.out.find("--script FILE") != std::string::npos);
  // A script with an unknown command is a usage error naming the line.
  r = run_script(dir, "wait 1\nfrobnicate 3\n");
  CHECK(r.code == 2);
  CHECK(r.err.find("script.txt:2: unknown command 'frobnicate'") != std::string::npos);
  // A failing assertion stops the run with exit code 1 and says what was found.
  r = run_script(dir, "expect session-open 1\n");
  CHECK(r.code == 1);
  CHECK(r.err.find("session-open is 0, expected 1") != std::string::npos);
  // A session whose words file is not a TextGrid: the open fails, naming the file.
  std::ofstream(dir / "bad.TextGrid") << "this is not a TextGrid";
  std::ofstream(dir / "bad.session.json")
      << R"({"format": "upperface-session", "version": 1, "audio": "a.wav", "words": {"path": "bad.TextGrid"}})";
  r = run_script(dir, "open " + (dir / "bad.session.json").string() + "\n");
  CHECK(r.code == 1);
  CHECK(r.err.find("bad.session.json") != std::string::npos);
}

namespace {

// The test curves' AU01 (write_curves, channel 0) at frame k of 24 fps.
double sine_au01(long k, double phase) { return 2.0 + 1.5 * std::sin(double(k) / 24.0 * 0.9 + phase); }

// RMSE, PCC and AHR of the "sines" prediction against the ground truth over frames k0..k1, computed
// here from the formulas (not through core/metrics.hpp).
struct Expected {
  double rmse = 0, pcc = 0, ahr = 0;
};
Expected expected_au01(long k0, long k1) {
  double n = 0, sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0, sse = 0, ax = 0, ay = 0;
  for (long k = k0; k <= k1; ++k) {
    const double x = sine_au01(k, 0.8), y = sine_au01(k, 0.0);
    n += 1, sx += x, sy += y, sxx += x * x, syy += y * y, sxy += x * y, sse += (x - y) * (x - y);
    if (x > 0.5) ax += x;
    if (y > 0.5) ay += y;
  }
  Expected e;
  e.rmse = std::sqrt(sse / n);
  e.pcc = (n * sxy - sx * sy) / std::sqrt((n * sxx - sx * sx) * (n * syy - sy * sy));
  e.ahr = 100.0 * ax / ay;
  return e;
}

std::string fmt(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.6f", v);
  return b;
}

}  // namespace

TEST_CASE("viewer: predict in the background, keep and compare, drop text, span metrics, heat strip") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const fs::path dir = test::scratch("viewer_predict");
  const fs::path session = make_session(dir);
  // A small random-weight checkpoint that reads the built-in word embeddings (no trained model is
  // needed to check the GUI's pipeline; the curves it makes mean nothing).
  std::ofstream(dir / "tiny.json") << R"({"d_model": 16, "n_heads": 2, "d_ff": 32, "enc_layers": 1,
    "cmam_layers": 1, "dec_layers": 1, "bins": 16, "text_dim": 100, "text_embedding": "wink-glove-100d-50k"})";
  const fs::path model = dir / "tiny.safetensors";
  auto r = test::run(std::string(UPPERFACE_CLI) + " init-model -o " + model.string() + " --config " +
                     (dir / "tiny.json").string());
  REQUIRE(r.code == 0);
  // The same size with the frame_decoder extension: a model that scores every frame at once.
  const fs::path frame_model = dir / "tiny-frames.safetensors";
  r = test::run(std::string(UPPERFACE_CLI) + " init-model -o " + frame_model.string() + " --config " +
                (dir / "tiny.json").string() + " --extension frame_decoder");
  REQUIRE(r.code == 0);
  // The span 2.02..3.98 s holds the 24 fps frames 49..95.
  const Expected e = expected_au01(49, 95);
  r = run_script(dir, "open " + session.string() + R"(
zoom 0 4
select-span 2.02 3.98
expect metric 0 AU01 rmse )" +
                          fmt(e.rmse) + R"( 0.0005
expect metric 0 AU01 pcc )" +
                          fmt(e.pcc) + R"( 0.0005
expect metric 0 AU01 ahr )" +
                          fmt(e.ahr) + R"( 0.05
screenshot metrics metrics
keep-comparison
expect comparison sines
predict )" + model.string() +
                          R"(
expect status-contains predicted "greedy"
expect prediction-name greedy
expect probabilities 1
expect comparison sines
expect metric 1 AU01 rmse )" +
                          fmt(e.rmse) + R"( 0.0005
screenshot predicted-and-compared
screenshot heat-strip-AU01 AU01
screenshot heat-strip-RY RY
screenshot three-heads head
predict )" + model.string() +
                          R"( no-text
expect prediction-name greedy-no-text
compare greedy
expect comparison greedy
heads pred-compared
screenshot no-text-vs-greedy head
predict )" + model.string() +
                          R"( default
expect prediction-name sampled-mean-8
predict )" + frame_model.string() +
                          R"( default
expect prediction-name expected
predict )" + model.string() +
                          R"( 0.8 3
expect prediction-name sampled-t0.80-s3
key ctrl+s
expect modified 0
reopen
expect prediction-name sampled-t0.80-s3
expect probabilities 1
screenshot reopened-with-heat-strip
)");
  INFO(r.err);
  REQUIRE(r.code == 0);
  // The files the GUI wrote, read here without the viewer's code.
  const std::string greedy = test::slurp((dir / "demo.session.greedy.csv").string());
  const std::string no_text = test::slurp((dir / "demo.session.greedy-no-text.csv").string());
  CHECK(greedy.find("model:tiny.safetensors") != std::string::npos);
  CHECK(!no_text.empty());
  CHECK(greedy != no_text);  // dropping the text changes what the model does
  for (const char* side :
       {"demo.session.greedy.probs.safetensors", "demo.session.sampled-t0.80-s3.probs.safetensors"}) {
    const std::string st = test::slurp((dir / side).string());
    CHECK_MESSAGE(st.find("upperface-bin-probabilities") != std::string::npos, side);
    CHECK_MESSAGE(st.find("\"probabilities\"") != std::string::npos, side);
  }
  const std::string sj = test::slurp(session.string());
  CHECK(sj.find("greedy-no-text") != std::string::npos);
  CHECK(sj.find("\"dropped\"") != std::string::npos);
  // The checkpoints' own decodings, recorded as such.
  CHECK(sj.find("\"sampled-mean\"") != std::string::npos);
  CHECK(sj.find("\"mode\": \"expected\"") != std::string::npos);
  for (const char* shot : {"metrics", "heat-strip-AU01", "three-heads", "no-text-vs-greedy"}) {
    const auto [w, h] = png_size(dir / "shots" / (std::string(shot) + ".png"));
    CHECK_MESSAGE(w > 100, shot);
    CHECK_MESSAGE(h > 10, shot);
  }
}

TEST_CASE("viewer: export a video with sound through upperface render, refused with unsaved edits") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED("data/pitch/fda_ue/rl001.wav");
  const fs::path dir = test::scratch("viewer_video");
  // A 1.5 s real recording with one word, written here in TextGrid's long format.
  std::ofstream(dir / "words.TextGrid") << R"(File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.5
tiers? <exists>
size = 1
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 1.5
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 1.3
            text = "hello"
        intervals [3]:
            xmin = 1.3
            xmax = 1.5
            text = ""
)";
  write_curves(dir / "gt.csv", 1.5, 0.0, false, "openface:test-sines");
  write_curves(dir / "pred.csv", 1.5, 0.8, false, "model:test-sines");
  std::ofstream(dir / "short.session.json") << R"({"format": "upperface-session", "version": 1,
  "audio": ")" << test::shared("data/pitch/fda_ue/rl001.wav").string()
                                            << R"(", "words": {"path": "words.TextGrid", "tier": "words"},
  "ground_truth": {"path": "gt.csv"},
  "predictions": [{"name": "sines", "path": "pred.csv", "model": "none", "decoding": {"mode": "greedy"}}]})";
  const fs::path session = dir / "short.session.json";
  const fs::path out = dir / "short.mp4";
  // Unsaved edits are not in the saved session the command reads: that export is refused and says
  // why; after the undo the document is the saved one and the export runs.
  auto r = run_script(
      dir, "open " + session.string() + "\nzoom 0 1.5\nkey d\ndraw-stroke AU01 0.3 4.5 0.8 4.5\n" +
               "expect modified 1\nexport-video " + (dir / "dirty.mp4").string() +
               "\nexpect status-contains save first\nkey ctrl+z\nexpect modified 0\n" + "export-video " +
               out.string() + " single 320x240\nexpect status-contains exported\nexpect file " +
               out.string() + "\nscreenshot after-export status\n");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK_FALSE(fs::exists(dir / "dirty.mp4"));
  // The video, checked with ffprobe: H.264 video and an audio track, as long as the recording.
  auto p = test::run("ffprobe -v error -show_entries stream=codec_type,codec_name,width,height -of csv=p=0 " +
                     out.string());
  INFO(p.out);
  CHECK(p.code == 0);
  CHECK(p.out.find("h264,video,320,240") != std::string::npos);
  CHECK(p.out.find("audio") != std::string::npos);
  p = test::run("ffprobe -v error -show_entries format=duration -of csv=p=0 " + out.string());
  CHECK(std::abs(std::atof(p.out.c_str()) - 1.5) < 0.1);
}
