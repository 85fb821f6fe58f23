// upperface-view on real recordings (private Xvfb, xvfb.hpp): a session whose words are an ELAN
// .eaf (edit, save, reopen, the file read back by the core), the spectrogram and intensity panels of
// the MFA recording, and a session with a source video made here from frames the project renders.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "app/run.hpp"
#include "app/xvfb.hpp"
#include "shared_data.hpp"
#include "upperface/formats/eaf.hpp"

namespace fs = std::filesystem;

namespace {

std::string viewer() { return UPPERFACE_VIEWER; }
std::string cli(const std::string& args) { return std::string(UPPERFACE_CLI) + " " + args; }
std::string on_display() { return test::Xvfb::get()->env(); }
std::string q(const fs::path& p) {
  std::string s = "'";
  s += p.string();
  s += '\'';
  return s;
}

#define REQUIRE_VIEWER()                                                      \
  do {                                                                        \
    if (viewer().empty()) UPPERFACE_SKIP("upperface-view was not built");     \
    std::string why;                                                          \
    if (!test::Xvfb::get(&why)) FAIL("no X display for the viewer: " << why); \
  } while (0)

test::RunResult run_script(const fs::path& dir, const std::string& script, const std::string& extra = "") {
  std::ofstream(dir / "script.txt") << script;
  return test::run("HOME=" + dir.string() + " " + on_display() + viewer() + " --script " +
                   (dir / "script.txt").string() + " --screenshots " + (dir / "shots").string() + " " +
                   extra);
}

// Curves CSV written here (slow sines, 24 fps), independently of the code under test.
void write_curves(const fs::path& p, double dur, double phase) {
  std::ofstream f(p);
  f << "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz\n";
  for (int k = 0; k < int(dur * 24); ++k) {
    const double t = k / 24.0;
    f << k + 1 << "," << t;
    for (int c = 0; c < 6; ++c) f << "," << 2.0 + 1.5 * std::sin(t * (0.9 + 0.15 * c) + c + phase);
    for (int c = 0; c < 3; ++c) f << "," << 0.2 * std::sin(t * (0.7 + 0.3 * c) + phase);
    f << "\n";
  }
}

const char* kMfaWav = "data/speech/mfa/acoustic_corpus.wav";
const char* kMfaWords = "data/speech/mfa/acoustic_corpus.TextGrid";

}  // namespace

TEST_CASE("viewer: a session with ELAN .eaf words: edit a boundary, save into the .eaf, reopen") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("viewer_eaf");
  auto w = test::run(cli("words " + q(test::shared(kMfaWords)) + " -o " + q(dir / "words.eaf")));
  REQUIRE_MESSAGE(w.code == 0, w.err);
  auto n = test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                         q(dir / "words.eaf") + " --tier words -o " + q(dir / "eaf.session.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  // In the .eaf the silences are gaps, so "acoustic" [1.46, 1.89] is item 3 and "corpus" item 4.
  const std::string script = "open " + (dir / "eaf.session.json").string() + R"(
expect label words 3 acoustic
expect label words 4 corpus
zoom 0 4
drag-boundary words 3 end 2.0
expect boundary words 4 start 2.0 0.01
expect modified 1
screenshot eaf-dragged words
key ctrl+s
expect modified 0
reopen
expect label words 3 acoustic
expect boundary words 3 end 2.0 0.01
expect boundary words 4 start 2.0 0.01
screenshot eaf-reopened window
)";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  // The core reads the saved file back: the boundary moved, whole milliseconds, the rest kept.
  const upperface::TextGrid g = upperface::read_eaf(dir / "words.eaf");
  REQUIRE(g.tiers.size() == 2);  // words and phones
  const upperface::Tier& words = g.tiers[0];
  REQUIRE(words.items.size() > 4);
  CHECK(words.items[3].label == "acoustic");
  CHECK(std::abs(words.items[3].end_s - 2.0) < 0.011);
  CHECK(words.items[4].start_s == words.items[3].end_s);
  CHECK(std::abs(words.items[3].end_s * 1000 - std::round(words.items[3].end_s * 1000)) < 1e-9);
  CHECK(g.tiers[1].name == "phones");
  CHECK(g.tiers[1].items.size() == upperface::read_tiers(test::shared(kMfaWords)).tiers[1].items.size() - [] {
    long silences = 0;
    for (const auto& iv : upperface::read_tiers(test::shared(kMfaWords)).tiers[1].items)
      silences += iv.label.empty();
    return size_t(silences);
  }());
  // The annotation tiers went into the session's TextGrid beside it, as for any session.
  CHECK(fs::exists(dir / "eaf.session.annotations.TextGrid"));
}

TEST_CASE("viewer: the spectrogram (wide- and narrow-band) and intensity of the MFA recording") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("viewer_spectrogram");
  fs::copy_file(test::shared(kMfaWords), dir / "words.TextGrid");
  auto n = test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                         q(dir / "words.TextGrid") + " -o " + q(dir / "mfa.session.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  // "acoustic corpus" at 1.46-2.49 s; the whole recording; then narrow-band zoomed in, 40 dB range.
  const std::string script = "open " + (dir / "mfa.session.json").string() + R"(
zoom 1.2 2.8
wait-spectrogram
screenshot spectrogram-wide spectrogram
screenshot spectrogram-window window
fit
wait-spectrogram
screenshot spectrogram-fit spectrogram
spectrogram narrow 40 4000
zoom 1.2 2.8
wait-spectrogram
screenshot spectrogram-narrow spectrogram
play 1.0
expect playhead 1.0 0.04
spectrogram off
wait 2
screenshot spectrogram-off window
)";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  for (const char* shot : {"spectrogram-wide", "spectrogram-fit", "spectrogram-narrow", "spectrogram-off"})
    CHECK(fs::exists(dir / "shots" / (std::string(shot) + ".png")));
}

namespace {
// The script lines that check the video panel shows frame k: the test video stamps k in binary
// as eight 40x24 blocks across its top (block b white when bit b of k is set).
std::string expect_frame(long k) {
  std::string s = "wait-video\nexpect video-frame " + std::to_string(k) + "\n";
  for (int b = 0; b < 8; ++b) {
    const int v = (k >> b) & 1 ? 255 : 0;
    s += "expect video-pixel " + std::to_string(40 * b + 20) + " 10 " + std::to_string(v) + " " +
         std::to_string(v) + " " + std::to_string(v) + " 70\n";
  }
  return s;
}
}  // namespace

TEST_CASE("viewer: a source video beside the heads, frame-accurate when scrubbing, stepping and playing") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("viewer_source_video");
  fs::copy_file(test::shared(kMfaWords), dir / "words.TextGrid");
  write_curves(dir / "gt.csv", 26.7, 0.0);
  write_curves(dir / "pred.csv", 26.7, 0.9);
  // The source video: 4 s of the project's own head rendered by `upperface render` from the
  // ground truth, then every frame's index stamped in binary by ffmpeg (frame N: block b white
  // when bit b of N is set), 25 fps, a key frame every 25 frames.
  std::ofstream(dir / "heads.session.json") << R"({"format": "upperface-session", "version": 1,
  "audio": ")" << test::shared(kMfaWav).string()
                                            << R"(", "words": {"path": "words.TextGrid"},
  "ground_truth": {"path": "gt.csv"}})";
  auto h = test::run(cli("render " + q(dir / "heads.session.json") + " -o " + q(dir / "heads.mp4") +
                         " --width 320 --height 240 --fps 25 --end 4 --show gt --no-labels"));
  REQUIRE_MESSAGE(h.code == 0, h.err);
  auto st = test::run(
      "ffmpeg -hide_banner -loglevel error -y -i " + q(dir / "heads.mp4") +
      " -vf "
      "\"geq=lum='if(lt(Y,24),255*mod(floor(N/pow(2,floor(X/40))),2),lum(X,Y))':cb='if(lt(Y,24),128,cb(X,Y))'"
      ":cr='if(lt(Y,24),128,cr(X,Y))'\" -c:v libx264 -preset ultrafast -g 25 -an " +
      q(dir / "source.mp4"));
  REQUIRE_MESSAGE(st.code == 0, st.err);
  auto n = test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                         q(dir / "words.TextGrid") + " --gt " + q(dir / "gt.csv") + " --video " +
                         q(dir / "source.mp4") + " --video-offset 0.5 -o " + q(dir / "video.session.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  CHECK(n.out.find("320x240, 100 frames at 25 fps") != std::string::npos);
  auto a = test::run(cli("session add-prediction " + q(dir / "video.session.json") + " --name sines --path " +
                         q(dir / "pred.csv")));
  REQUIRE_MESSAGE(a.code == 0, a.err);

  // With the offset 0.5 s, recording time t shows video frame floor((t - 0.5) * 25). The times are
  // mid-frame, so a scrub that lands a pixel off still names the same frame.
  std::string script = "open " + (dir / "video.session.json").string() + "\nzoom 0 4\n";
  script += "scrub 0.2 1.32\nexpect playhead 1.32 0.01\n" + expect_frame(20);  // 0.82 s * 25 = 20.5
  script += "screenshot video-frame-20 video\nscreenshot video-window window\n";
  script += "key right\nexpect playhead 1.375 0.005\n" + expect_frame(21);  // the next curve frame, 33 / 24 s
  script += "scrub 1.32 3.04\n" + expect_frame(63);                         // 2.54 * 25 = 63.5
  script += "scrub 3.04 1.92\n" + expect_frame(35);                         // backwards (a seek): 35.5
  script += "play 1.0\nexpect playhead 2.92 0.05\n" + expect_frame(60);     // played: 2.42 * 25 = 60.5
  script += "scrub 1.92 0.3\nwait-video\nexpect video-frame -1\nscreenshot video-before-start video\n";
  // The offset: set, saved with the session, reopened; one longer than the recording is refused.
  script += "video-offset 0.3\nexpect video-offset 0.3 0.0001\nexpect modified 1\nexpect title-modified 1\n";
  script += "scrub 0.3 1.32\n" + expect_frame(25);  // (1.32 - 0.3) * 25 = 25.5
  script += "key ctrl+s\nexpect modified 0\nreopen\nexpect video-offset 0.3 0.0001\n";
  script +=
      "video-offset 30\nexpect status-contains longer than the recording\nexpect video-offset 0.3 0.0001\n";
  script += "expect modified 0\n";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(test::slurp((dir / "video.session.json").string()).find("\"offset_s\": 0.3") != std::string::npos);
  for (const char* shot : {"video-frame-20", "video-window", "video-before-start"})
    CHECK(fs::exists(dir / "shots" / (std::string(shot) + ".png")));

  // The benchmark on the video session (a few frames: what it reports, not how fast): every phase, with
  // the video and the spectrogram in view.
  auto bn = test::run("HOME=" + dir.string() + " " + on_display() + viewer() + " " +
                     q(dir / "video.session.json") + " --bench-frames 3 --bench-profile --bench-load 1");
  REQUIRE_MESSAGE(bn.code == 0, bn.err);
  const auto bench = nlohmann::json::parse(bn.out);
  for (const char* phase : {"baseline_empty_window", "playing", "playing_10s_view", "zooming", "zooming_in"}) {
    CAPTURE(phase);
    REQUIRE(bench.contains(phase));
    CHECK(bench[phase]["fps"].get<double>() > 0);
    CHECK(bench[phase]["cpu_ms_per_frame"].get<double>() > 0);
    CHECK(bench[phase]["load_average"].size() == 2);
  }
  CHECK(bench["video"] == true);
  CHECK(bench["spectrogram"] == "wide");
  CHECK(bench["session_duration_s"].get<double>() == doctest::Approx(26.72).epsilon(0.001));
  CHECK(bench["zooming"]["timeline_redraws"].get<long>() == 3);  // every zooming frame redraws the panels
  CHECK(bench["zooming_in"]["timeline_redraws"].get<long>() == 3);
  CHECK(bench["playing"]["frames_video_behind"].is_number());
  // The busy-loop load it started, and the level-of-detail head drawn while playing.
  CHECK(bench["busy_load_processes"] == 1);
  // A phase of 3 frames lasts a few clock ticks, in which a loaded machine may not schedule the
  // busy loop at all; over the whole run it must have used CPU, and no phase more than its core.
  CHECK(bench["busy_load_cpu_s"].get<double>() > 0);
  for (const char* phase : {"baseline_empty_window", "playing", "playing_10s_view", "zooming", "zooming_in"}) {
    CAPTURE(phase);
    CHECK(bench[phase]["busy_load_core_share"].get<double>() >= 0);
    CHECK(bench[phase]["busy_load_core_share"].get<double>() <= 1.5);
  }
  CHECK(bench["head_lod_vertices"].get<long>() < bench["head_vertices"].get<long>() / 2);
  CHECK(bench["playing"]["head_redraws"].get<long>() > 0);
  CHECK(bench["playing"]["head_lod_redraws"] == bench["playing"]["head_redraws"]);

  // The exported video-pred-gt layout: three panels, sound, the length of the cut.
  auto e = test::run(cli("render " + q(dir / "video.session.json") + " -o " + q(dir / "vpg.mp4") +
                         " --layout video-pred-gt --width 480 --height 160 --end 3"));
  REQUIRE_MESSAGE(e.code == 0, e.err);
  auto p = test::run("ffprobe -v error -show_entries stream=codec_type,codec_name,width,height -of csv=p=0 " +
                     q(dir / "vpg.mp4"));
  CHECK(p.out.find("h264,video,480,160") != std::string::npos);
  CHECK(p.out.find("audio") != std::string::npos);
  // Frame 50 of the export (t = 2 s) shows video frame (2 - 0.3) * 25 = 42.5 -> 42 = 0b00101010 in
  // panel 0, letterboxed; ffmpeg decodes it and the test reads one row of grey levels through the
  // stamp's blocks.
  // (In parentheses: run() redirects stdin of the last command, which must read the pipe.)
  auto px = test::run("(ffmpeg -hide_banner -loglevel error -i " + q(dir / "vpg.mp4") +
                      " -frames:v 1 -vf \"select=eq(n\\,50),crop=160:160:0:0,scale=320:320:flags=neighbor\" "
                      "-f rawvideo -pix_fmt gray - | "
                      "od -An -tu1 -v -w320 | sed -n '53p')");
  INFO(px.err);
  REQUIRE(px.code == 0);
  std::istringstream row(px.out);
  std::vector<int> v;
  for (int x; row >> x;) v.push_back(x);
  REQUIRE(v.size() == 320);
  // Panel 0 is 160x160: the 320x240 frame scaled by 0.5 to 160x120 at y 20..140; the stamp's
  // blocks are 20 px wide there (40 after the x2 scale above) and 12 tall (rows 20..32, 40..64
  // here; row 52 is read).
  for (int b = 0; b < 8; ++b) {
    CAPTURE(b);
    const int val = v[size_t(40 * b + 20)];
    if ((42 >> b) & 1)
      CHECK(val > 180);
    else
      CHECK(val < 70);
  }
}

TEST_CASE("bad source videos and offsets: one clear error each, from session new, render and the viewer") {
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("bad_videos");
  fs::copy_file(test::shared(kMfaWords), dir / "words.TextGrid");
  std::ofstream(dir / "garbage.mp4") << "this is not a video, only text with an .mp4 name\n";
  auto s =
      test::run("ffmpeg -hide_banner -loglevel error -y -f lavfi -i sine=frequency=440:duration=1 -c:a aac " +
                q(dir / "audio-only.mp4"));
  REQUIRE_MESSAGE(s.code == 0, s.err);
  s = test::run(
      "ffmpeg -hide_banner -loglevel error -y -f lavfi -i color=c=gray:s=64x48:r=25:d=2 -c:v libx264 " +
      q(dir / "ok.mp4"));
  REQUIRE_MESSAGE(s.code == 0, s.err);
  const std::string base = "session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                           q(dir / "words.TextGrid") + " -o " + q(dir / "s.json") + " --video ";
  struct Case {
    std::string args, error;
  } cases[] = {
      {q(dir / "missing.mp4"), "missing.mp4: no such file"},
      {q(dir / "garbage.mp4"), "garbage.mp4: cannot be decoded as a video"},
      {q(dir / "audio-only.mp4"), "audio-only.mp4: has no video frames"},
      {q(dir / "ok.mp4") + " --video-offset 27",
       "the video offset 27.000 s is longer than the recording (26.723 s)"},
      {q(dir / "ok.mp4") + " --video-offset -2.5", "ends before the recording starts"},
  };
  for (const auto& c : cases) {
    CAPTURE(c.args);
    auto r = test::run(cli(base + c.args));
    CHECK(r.code == 1);
    CHECK(r.err.find(c.error) != std::string::npos);
    CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
    CHECK_FALSE(fs::exists(dir / "s.json"));
  }
  CHECK(test::run(cli(base + q(dir / "ok.mp4") + " --video-offset abc")).code == 2);
  CHECK(test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                      q(dir / "words.TextGrid") + " --video-offset 1 -o " + q(dir / "s.json")))
            .code == 2);  // an offset without a video

  // A session naming an undecodable video: render's video-pred-gt refuses it; the viewer opens the
  // session and says why the video is not shown.
  std::ofstream(dir / "gt.csv")
      << "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz\n"
         "1,0,1,1,1,1,1,1,0,0,0\n2,0.0416667,1,1,1,1,1,1,0,0,0\n";
  std::ofstream(dir / "bad.session.json") << R"({"format": "upperface-session", "version": 1, "audio": ")"
                                          << test::shared(kMfaWav).string() << R"(",
  "words": {"path": "words.TextGrid"}, "ground_truth": {"path": "gt.csv"},
  "predictions": [{"name": "p", "path": "gt.csv"}], "video": {"path": "garbage.mp4", "offset_s": 0}})";
  auto r = test::run(cli("render " + q(dir / "bad.session.json") + " -o " + q(dir / "out.mp4") +
                         " --layout video-pred-gt --width 384 --height 128 --end 0.5"));
  CHECK(r.code == 1);
  CHECK(r.err.find("garbage.mp4: cannot be decoded as a video") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "out.mp4"));
  r = test::run(cli("session show " + q(dir / "bad.session.json")));
  CHECK(r.code == 1);
  CHECK(r.err.find("garbage.mp4: cannot be decoded") != std::string::npos);
  if (viewer().empty()) return;
  std::string why;
  REQUIRE_MESSAGE(test::Xvfb::get(&why), why);
  r = run_script(dir, "open " + (dir / "bad.session.json").string() +
                          "\nexpect session-open 1\nexpect status-contains video not shown: " +
                          (dir / "garbage.mp4").string() +
                          ": cannot be decoded\nscreenshot bad-video video\n");
  INFO(r.err);
  CHECK(r.code == 0);
}
