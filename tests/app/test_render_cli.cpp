// `upperface render`, `export-anim`, `pose` and `make-head` as a user runs them: the exported video
// is checked with ffprobe (streams, frame count, duration) and its frames for time alignment.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/speech/audio.hpp"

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

// `pose` rendered to a w x h PNG and decoded by ffmpeg: [h][w][3] RGB bytes.
std::string pose_rgb(const fs::path& dir, const std::string& name, const std::string& args, int w, int h) {
  const fs::path png = dir / (name + ".png"), raw = dir / (name + ".rgb");
  auto r = test::run(kCli + " pose -o " + q(png) + " --width " + std::to_string(w) + " --height " +
                     std::to_string(h) + " " + args);
  REQUIRE(r.code == 0);
  REQUIRE(test::run("ffmpeg -v error -y -i " + q(png) + " -f rawvideo -pix_fmt rgb24 " + q(raw)).code == 0);
  std::string b = test::slurp(raw.string());
  REQUIRE(b.size() == size_t(w * h * 3));
  return b;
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

TEST_CASE("head-lod writes a lighter head that loads and poses, and refuses bad input with one clear error") {
  auto dir = test::scratch("cli_head_lod");
  const std::string head = q(fs::path(UPPERFACE_SOURCE_DIR) / "assets/head.glb");
  auto r = test::run(kCli + " head-lod " + head + " -o " + q(dir / "lod.glb") + " --ratio 0.3");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("17676 -> ") != std::string::npos);
  CHECK(r.out.find("13 blendshapes") != std::string::npos);
  CHECK(fs::file_size(dir / "lod.glb") <
        fs::file_size(fs::path(UPPERFACE_SOURCE_DIR) / "assets/head.glb") / 2);
  r = test::run(kCli + " pose --head " + q(dir / "lod.glb") + " -o " + q(dir / "p.png") +
                " --width 64 --height 48 --AU01 3 --RY 0.2");
  INFO(r.err);
  CHECK(r.code == 0);
  { std::ofstream(dir / "words.glb") << "not a head"; }
  r = test::run(kCli + " head-lod " + q(dir / "words.glb") + " -o " + q(dir / "x.glb"));
  CHECK(r.code == 1);
  CHECK(r.err.find("words.glb: not a readable glTF 2.0 file") != std::string::npos);
  CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  r = test::run(kCli + " head-lod " + head + " -o " + q(dir / "x.glb") + " --ratio 0");
  CHECK(r.code == 2);
  CHECK(r.err.find("the LOD ratio must be in (0, 1]") != std::string::npos);
  r = test::run(kCli + " head-lod " + head);
  CHECK(r.code == 2);
  CHECK(!fs::exists(dir / "x.glb"));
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

TEST_CASE("render's labels: each panel's name at its top and the blink note at its foot, outlined") {
  auto dir = test::scratch("cli_render_labels");
  auto session = make_session(dir);
  const int w = 1280, h = 720;
  auto frame0 = [&](const std::string& name, const std::string& args) {
    auto r = test::run(kCli + " render " + q(session) + " -o " + q(dir / (name + ".mp4")) +
                       " --width 1280 --height 720 --fps 25 --end 0.08 --layout pred-vs-gt --frames " +
                       q(dir / name) + " " + args);
    INFO(r.err);
    REQUIRE(r.code == 0);
    const fs::path raw = dir / (name + ".rgb");
    REQUIRE(test::run("ffmpeg -v error -y -i " + q(dir / name / "frame_000000.png") + " -f rawvideo -pix_fmt rgb24 " +
                      q(raw)).code == 0);
    std::string b = test::slurp(raw.string());
    REQUIRE(b.size() == size_t(w * h * 3));
    return b;
  };
  // (--no-labels drops the panels' names; the blink note comes with --blinks, whose first blink is
  // later than frame 0.)
  const std::string with = frame0("with", "--blinks"), without = frame0("without", "--no-labels");
  // Changed pixels, per panel and band (top: the panel's name; foot: the blink note), and how many of
  // them are the outline's dark and the text's light.
  long outside = 0, dark[2][2] = {}, light[2][2] = {};
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t((y * w + x) * 3);
      int m = 0, v = 0;
      for (int c = 0; c < 3; ++c) m = std::max(m, std::abs(int((unsigned char)with[i + c]) - int((unsigned char)without[i + c]))),
                                  v += (unsigned char)with[i + c];
      if (m <= 2) continue;
      const int band = y < 60 ? 0 : y >= h - 40 ? 1 : -1;
      if (band < 0) {
        ++outside;
        continue;
      }
      const int panel = x < w / 2 ? 0 : 1;
      if (v / 3 < 40) ++dark[panel][band];
      if (v / 3 > 200) ++light[panel][band];
    }
  CHECK(outside == 0);
  for (int p = 0; p < 2; ++p)
    for (int b = 0; b < 2; ++b) {
      INFO("panel " << p << " band " << b);
      CHECK(dark[p][b] > 100);
      CHECK(light[p][b] > 100);
    }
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
  int w = 320, h = 240;
  SUBCASE("320x240 (a narrow kernel, at full resolution)") {}
  SUBCASE("1280x720 (a wide kernel, at half resolution)") { w = 1280, h = 720; }
  const std::string still = pose_rgb(dir, "still", "--mouth still", w, h),
                    blur = pose_rgb(dir, "blur", "--mouth blur", w, h);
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

namespace {

// A hand-written glTF (independent of our head writer): a flat skin-coloured face, a red mouth at
// the neck pivot, and a yellowish skin "nose" (red over blue, as skin: the former colour test let
// it be blurred) 3 cm above and 5 cm in front of it, all under `neck_pivot`.
// Pitched down by atan(0.6) (RX), the nose projects over the mouth, as a real nose tip does. The
// face has the default mapping's shapes as empty morph targets.
fs::path nose_over_mouth_gltf(const fs::path& dir) {
  struct Quad {
    const char* name;
    float x0, x1, y0, y1, z;
    std::array<float, 3> colour;
  };
  const Quad quads[] = {{"face", -0.08f, 0.08f, -0.08f, 0.08f, -0.01f, {0.60f, 0.40f, 0.30f}},
                        {"mouth", -0.025f, 0.025f, -0.006f, 0.006f, 0.0f, {0.60f, 0.08f, 0.08f}},
                        {"nose", -0.012f, 0.012f, 0.02f, 0.04f, 0.05f, {0.70f, 0.62f, 0.16f}}};
  std::vector<float> pos;
  for (const Quad& q : quads)
    pos.insert(pos.end(), {q.x0, q.y0, q.z, q.x1, q.y0, q.z, q.x1, q.y1, q.z, q.x0, q.y1, q.z});
  const std::vector<uint32_t> idx = {0, 1, 2, 0, 2, 3};  // counter-clockwise seen from +z
  const size_t zeros_at = pos.size() * 4;
  pos.resize(pos.size() + 12, 0.0f);  // the morph targets' deltas: [4][3] zeros
  std::string bin(reinterpret_cast<const char*>(pos.data()), pos.size() * 4);
  bin.append(reinterpret_cast<const char*>(idx.data()), idx.size() * 4);
  { std::ofstream(dir / "nose.bin", std::ios::binary) << bin; }
  nlohmann::json j;
  j["asset"] = {{"version", "2.0"}};
  j["buffers"] = {{{"uri", "nose.bin"}, {"byteLength", bin.size()}}};
  j["bufferViews"] = nlohmann::json::array();
  j["accessors"] = nlohmann::json::array();
  j["meshes"] = nlohmann::json::array();
  j["materials"] = nlohmann::json::array();
  nlohmann::json children = nlohmann::json::array();
  j["nodes"] = nlohmann::json::array();
  j["nodes"].push_back({{"name", "neck_pivot"}});
  j["bufferViews"].push_back({{"buffer", 0}, {"byteOffset", pos.size() * 4}, {"byteLength", 24}});
  j["accessors"].push_back({{"bufferView", 0}, {"componentType", 5125}, {"count", 6}, {"type", "SCALAR"}});
  j["bufferViews"].push_back({{"buffer", 0}, {"byteOffset", zeros_at}, {"byteLength", 48}});
  j["accessors"].push_back({{"bufferView", 1}, {"componentType", 5126}, {"count", 4}, {"type", "VEC3"}});
  const std::vector<std::string> shapes = {"browInnerUp",   "browOuterUp_L", "browOuterUp_R", "browDown_L",
                                           "browDown_R",    "eyeWide_L",     "eyeWide_R",     "cheekSquint_L",
                                           "cheekSquint_R", "eyeSquint_L",   "eyeSquint_R"};
  nlohmann::json targets = nlohmann::json::array();
  for (size_t t = 0; t < shapes.size(); ++t) targets.push_back({{"POSITION", 1}});
  for (size_t i = 0; i < 3; ++i) {
    const Quad& q = quads[i];
    j["bufferViews"].push_back({{"buffer", 0}, {"byteOffset", i * 48}, {"byteLength", 48}});
    j["accessors"].push_back({{"bufferView", i + 2},
                              {"componentType", 5126},
                              {"count", 4},
                              {"type", "VEC3"},
                              {"min", {q.x0, q.y0, q.z}},
                              {"max", {q.x1, q.y1, q.z}}});
    j["materials"].push_back(
        {{"pbrMetallicRoughness", {{"baseColorFactor", {q.colour[0], q.colour[1], q.colour[2], 1.0}}}},
         {"doubleSided", true}});
    nlohmann::json prim = {{"attributes", {{"POSITION", i + 2}}}, {"indices", 0}, {"material", i}};
    nlohmann::json mesh = {{"name", q.name}};
    if (i == 0) {
      prim["targets"] = targets;
      mesh["extras"] = {{"targetNames", shapes}};
    }
    mesh["primitives"] = nlohmann::json::array({prim});
    j["meshes"].push_back(mesh);
    j["nodes"].push_back({{"name", q.name}, {"mesh", i}});
    children.push_back(i + 1);
  }
  j["nodes"][0]["children"] = children;
  j["scenes"] = {{{"nodes", {0}}}};
  j["scene"] = 0;
  std::ofstream(dir / "nose.gltf") << j.dump();
  return dir / "nose.gltf";
}

}  // namespace

TEST_CASE("mouth blur leaves a nose tip that a lowered head projects over the mouth untouched") {
  auto dir = test::scratch("cli_mouth_nose");
  const fs::path head = nose_over_mouth_gltf(dir);
  const int w = 320, h = 240;
  const std::string args = "--head " + q(head) + " --RX 0.5404 --mouth ";
  const std::string still = pose_rgb(dir, "still", args + "still", w, h),
                    blur = pose_rgb(dir, "blur", args + "blur", w, h);
  auto at = [&](const std::string& b, int x, int y, int c) {
    return int((unsigned char)b[size_t((y * w + x) * 3 + c)]);
  };
  auto nose = [&](int x, int y) {  // yellowish: green and red well above blue (face: ~20 above)
    return at(still, x, y, 1) > at(still, x, y, 2) + 60 && at(still, x, y, 0) > at(still, x, y, 2) + 60;
  };
  // The blurred region (pixels that differ), and the nose inside its bounds.
  int x0 = w, x1 = -1, y0 = h, y1 = -1;
  long changed = 0, changed_red = 0, nose_changed = 0;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      int m = 0;
      for (int c = 0; c < 3; ++c) m = std::max(m, std::abs(at(still, x, y, c) - at(blur, x, y, c)));
      if (m <= 2) continue;
      ++changed;
      x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
      if (at(still, x, y, 0) > at(still, x, y, 1) + 60) ++changed_red;
      if (nose(x, y)) ++nose_changed;
    }
  long nose_in_region = 0;
  for (int y = std::max(0, y0); y <= y1; ++y)
    for (int x = std::max(0, x0); x <= x1; ++x) nose_in_region += nose(x, y);
  MESSAGE("blurred " << changed << " px (" << changed_red << " of the mouth) in x " << x0 << ".." << x1
                     << ", y " << y0 << ".." << y1 << "; nose pixels there " << nose_in_region << ", changed "
                     << nose_changed);
  REQUIRE(changed_red > 20);      // the visible mouth is blurred
  REQUIRE(nose_in_region > 100);  // the nose is in front of the mouth on screen
  CHECK(nose_changed == 0);       // and not one of its pixels is blurred
}
