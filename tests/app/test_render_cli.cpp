// `upperface render`, `export-anim`, `pose` and `make-head` as a user runs them: the exported video
// is checked with ffprobe (streams, frame count, duration) and its frames for time alignment.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/audio.hpp"
#include "upperface/curves.hpp"
#include "upperface/session.hpp"

namespace fs = std::filesystem;
using namespace upperface;

namespace {

const std::string kCli = UPPERFACE_CLI;

std::string q(const fs::path& p) {  // shell-quoted (+= dodges a GCC 12 -Wrestrict false alarm)
  std::string s = "'";
  s += p.string();
  s += "'";
  return s;
}

// A session of 1.3 s of tone, words, synthetic ground truth with an AU01 step at t = 0.6 s
// (frame 15 at 25 fps), and a synthetic "prediction" that turns the head.
fs::path make_session(const fs::path& dir, bool with_prediction = true) {
  Audio a;
  a.sample_rate = 16000;
  for (int i = 0; i < 16000 * 13 / 10; ++i)
    a.samples.push_back(0.2f * float(std::sin(2 * M_PI * 220.0 * i / 16000.0)));
  write_wav(dir / "a.wav", a);
  {
    std::ofstream w(dir / "a.words.csv");
    w << "start_s,end_s,word\n0.1,0.5,hello\n0.6,1.2,world\n";
  }
  Curves gt;
  gt.fps = 25;
  gt.synthetic = true;
  gt.source = "synthetic:test-step";
  gt.values.setZero(33, kNumChannels);
  for (long k = 15; k < 33; ++k) gt.values(k, index(Channel::AU01)) = 5.0f;
  write_curves_csv(gt, dir / "gt.csv");
  Session s;
  s.audio = dir / "a.wav";
  s.words.path = dir / "a.words.csv";
  s.ground_truth = SessionGroundTruth{dir / "gt.csv", true};
  if (with_prediction) {
    Curves p = gt;
    for (long k = 0; k < 33; ++k) p.values(k, index(Channel::RY)) = 0.3f;
    write_curves_csv(p, dir / "pred.csv");
    s.predictions.push_back(
        {"test-turn", dir / "pred.csv", "none", nlohmann::json::object(), "2026-12-12T00:00:00Z"});
  }
  save_session(s, dir / "s.session.json");
  return dir / "s.session.json";
}

std::string probe(const fs::path& f, const std::string& what) {
  auto r = test::run("ffprobe -v error " + what + " -of default=noprint_wrappers=1:nokey=1 " + q(f));
  REQUIRE(r.code == 0);
  return r.out;
}

}  // namespace

TEST_CASE("render writes H.264 + AAC with one frame per 1/fps for the audio's duration") {
  auto dir = test::scratch("cli_render");
  auto session = make_session(dir);
  auto r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "out.mp4") +
                     " --width 192 --height 96 --fps 25 --layout pred-vs-gt --frames " + q(dir / "frames"));
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(probe(dir / "out.mp4", "-select_streams v:0 -show_entries stream=codec_name") == "h264\n");
  CHECK(probe(dir / "out.mp4", "-select_streams a:0 -show_entries stream=codec_name") == "aac\n");
  CHECK(probe(dir / "out.mp4", "-select_streams v:0 -count_frames -show_entries stream=nb_read_frames") ==
        "33\n");
  CHECK(probe(dir / "out.mp4", "-select_streams v:0 -show_entries stream=width,height") == "192\n96\n");
  const double video_s =
      std::stod(probe(dir / "out.mp4", "-select_streams v:0 -show_entries stream=duration"));
  CHECK(std::abs(video_s - 1.3) <= 1.0 / 25.0);
  const double audio_s =
      std::stod(probe(dir / "out.mp4", "-select_streams a:0 -show_entries stream=duration"));
  CHECK(std::abs(audio_s - 1.3) <= 0.03);
  // Frame k shows t = k / 25: the AU01 step at 0.6 s appears exactly at frame 15.
  auto frame = [&](int k) {
    char n[32];
    std::snprintf(n, sizeof n, "frame_%06d.png", k);
    return test::slurp((dir / "frames" / n).string());
  };
  REQUIRE(!frame(32).empty());
  CHECK(frame(13) == frame(14));
  CHECK(frame(14) != frame(15));
  CHECK(frame(15) == frame(16));
  CHECK_FALSE(fs::exists(dir / "frame_000033.png"));
}

TEST_CASE("render and export-anim reject bad input with one clear message") {
  auto dir = test::scratch("cli_render_bad");
  auto session = make_session(dir, false);
  auto r = test::run(kCli + " render " + q(dir / "none.json") + " -o " + q(dir / "o.mp4"));
  CHECK(r.code == 1);
  CHECK(r.err.find("none.json") != std::string::npos);
  r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "o.mp4") + " --layout grid");
  CHECK(r.code == 2);
  r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "o.mp4") + " --layout pred-vs-gt");
  CHECK(r.code == 1);
  CHECK(r.err.find("has no prediction") != std::string::npos);
  { std::ofstream(dir / "fake.glb") << "not a head"; }
  r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "o.mp4") + " --show gt --head " +
                q(dir / "fake.glb"));
  CHECK(r.code == 1);
  CHECK(r.err.find("fake.glb") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "o.mp4"));
  r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "o.mp4") + " --width 101");
  CHECK(r.code == 2);
  r = test::run(kCli + " export-anim " + q(session));
  CHECK(r.code == 2);
}

TEST_CASE("export-anim writes an animated glTF and a Live Link Face CSV") {
  auto dir = test::scratch("cli_export_anim");
  auto session = make_session(dir);
  auto r = test::run(kCli + " export-anim " + q(session) + " --gltf " + q(dir / "a.glb") + " --livelink " +
                     q(dir / "a.csv") + " --show gt");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(fs::file_size(dir / "a.glb") > 1000);
  const std::string csv = test::slurp((dir / "a.csv").string());
  CHECK(csv.rfind("Timecode,BlendShapeCount,EyeBlinkLeft,", 0) == 0);
  CHECK(std::count(csv.begin(), csv.end(), '\n') == 34);  // header + 33 frames
}

TEST_CASE("pose renders a PNG still, make-head writes a loadable head") {
  auto dir = test::scratch("cli_pose");
  auto r = test::run(kCli + " make-head -o " + q(dir / "h.glb"));
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("13 blendshapes") != std::string::npos);
  r = test::run(kCli + " pose --head " + q(dir / "h.glb") + " -o " + q(dir / "p.png") +
                " --width 64 --height 48 --AU01 3 --RX 0.1");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(test::slurp((dir / "p.png").string()).substr(1, 3) == "PNG");
  r = test::run(kCli + " pose -o " + q(dir / "p.png") + " --AU01 9");
  CHECK(r.code == 2);
}

namespace {
// Peak level (dB) of a file's audio as ffmpeg's volumedetect measures it.
double max_volume_db(const fs::path& f) {
  auto r = test::run("ffmpeg -nostdin -hide_banner -i " + q(f) + " -af volumedetect -f null -");
  const std::string log = r.out + r.err;
  const auto at = log.find("max_volume: ");
  REQUIRE(at != std::string::npos);
  return std::stod(log.substr(at + 12));
}
}  // namespace

TEST_CASE("render --start/--end cuts the session: frame 0 shows the start, the audio is cut alike") {
  auto dir = test::scratch("cli_render_cut");
  auto session = make_session(dir);
  // 0.4 .. 1.0 s at 25 fps: 15 frames; the AU01 step at 0.6 s is frame (0.6 - 0.4) * 25 = 5.
  auto r = test::run(kCli + " render " + q(session) + " -o " + q(dir / "cut.mp4") +
                     " --width 96 --height 64 --fps 25 --show gt --start 0.4 --end 1.0 --frames " +
                     q(dir / "frames"));
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(probe(dir / "cut.mp4", "-select_streams v:0 -count_frames -show_entries stream=nb_read_frames") ==
        "15\n");
  const double audio_s =
      std::stod(probe(dir / "cut.mp4", "-select_streams a:0 -show_entries stream=duration"));
  CHECK(std::abs(audio_s - 0.6) <= 1.0 / 25.0);
  auto frame = [&](int k) {
    char n[32];
    std::snprintf(n, sizeof n, "frame_%06d.png", k);
    return test::slurp((dir / "frames" / n).string());
  };
  REQUIRE(!frame(14).empty());
  CHECK_FALSE(fs::exists(dir / "frames/frame_000015.png"));
  CHECK(frame(3) == frame(4));
  CHECK(frame(4) != frame(5));
  CHECK(frame(5) == frame(6));
}

TEST_CASE("render --audio plays another recording from --audio-offset (a mismatched stimulus)") {
  auto dir = test::scratch("cli_render_audio");
  auto session = make_session(dir);
  // Another recording: 1.5 s of silence, then 1.5 s of a loud tone.
  Audio b;
  b.sample_rate = 16000;
  for (int i = 0; i < 16000 * 3; ++i)
    b.samples.push_back(i < 24000 ? 0.0f : 0.5f * float(std::sin(2 * M_PI * 440.0 * i / 16000.0)));
  write_wav(dir / "b.wav", b);
  const std::string base = kCli + " render " + q(session) + " --width 64 --height 48 --fps 25 --show gt ";
  auto r = test::run(base + "-o " + q(dir / "loud.mp4") + " --start 0 --end 1.2 --audio " + q(dir / "b.wav") +
                     " --audio-offset 1.6");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(probe(dir / "loud.mp4", "-select_streams v:0 -count_frames -show_entries stream=nb_read_frames") ==
        "30\n");
  CHECK(std::abs(std::stod(probe(dir / "loud.mp4", "-select_streams a:0 -show_entries stream=duration")) -
                 1.2) <= 1.0 / 25.0);
  CHECK(max_volume_db(dir / "loud.mp4") > -12.0);
  r = test::run(base + "-o " + q(dir / "quiet.mp4") + " --end 1.2 --audio " + q(dir / "b.wav"));
  REQUIRE(r.code == 0);
  CHECK(max_volume_db(dir / "quiet.mp4") < -60.0);  // the silent first second and a bit
  // The cut must fit in the audio: one error naming the audio file; bad times are usage errors.
  r = test::run(base + "-o " + q(dir / "x.mp4") + " --end 1.2 --audio " + q(dir / "b.wav") +
                " --audio-offset 2.5");
  CHECK(r.code == 1);
  CHECK(r.err.find("b.wav") != std::string::npos);
  CHECK(r.err.find("holds only") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "x.mp4"));
  CHECK(test::run(base + "-o " + q(dir / "x.mp4") + " --start 1.0 --end 0.5").code == 2);
  CHECK(test::run(base + "-o " + q(dir / "x.mp4") + " --audio-offset 1").code == 2);
  CHECK(test::run(base + "-o " + q(dir / "x.mp4") + " --end soon").code == 2);
}

TEST_CASE("mouth blur changes the lips and leaves the nose's shadow just above them untouched") {
  auto dir = test::scratch("cli_mouth_blur");
  const int w = 320, h = 240;
  auto rgb = [&](const std::string& mouth) {
    const fs::path png = dir / (mouth + ".png"), raw = dir / (mouth + ".rgb");
    auto r = test::run(kCli + " pose -o " + q(png) + " --width 320 --height 240 --mouth " + mouth);
    REQUIRE(r.code == 0);
    REQUIRE(test::run("ffmpeg -v error -y -i " + q(png) + " -f rawvideo -pix_fmt rgb24 " + q(raw)).code == 0);
    const std::string b = test::slurp(raw.string());
    REQUIRE(b.size() == size_t(w * h * 3));
    return b;
  };
  const std::string still = rgb("still"), blur = rgb("blur");
  auto at = [&](const std::string& b, int x, int y, int c) {
    return int((unsigned char)b[size_t((y * w + x) * 3 + c)]);
  };
  auto lum = [&](const std::string& b, int x, int y) {
    return 0.299 * at(b, x, y, 0) + 0.587 * at(b, x, y, 1) + 0.114 * at(b, x, y, 2);
  };
  int min_y = h, max_y = -1;
  long changed = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int m = 0;
      for (int c = 0; c < 3; ++c) m = std::max(m, std::abs(at(still, x, y, c) - at(blur, x, y, c)));
      if (m > 2) ++changed, min_y = std::min(min_y, y), max_y = std::max(max_y, y);
    }
  REQUIRE(changed > 100);
  // The nose's shadow, found in the unblurred image: going down the centre column from the middle
  // of the face, the first rows darker than 0.6 of the skin there.
  const double skin = lum(still, w / 2, h / 2);
  int y = h / 2;
  while (y < h && lum(still, w / 2, y) >= 0.6 * skin) ++y;
  REQUIRE(y < h);
  int shadow_end = y;
  while (shadow_end + 1 < h && lum(still, w / 2, shadow_end + 1) < 0.6 * skin) ++shadow_end;
  MESSAGE("nose shadow rows " << y << ".." << shadow_end << ", blurred rows " << min_y << ".." << max_y);
  CHECK(min_y > shadow_end);     // nothing of the nose's shadow is blurred
  CHECK(max_y - min_y < h / 6);  // a band around the lips, not the lower face
}
