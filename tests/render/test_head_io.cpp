// glTF heads and mappings from files: spellings of blendshape names, bad inputs, and the exports
// (animated glTF read back, Live Link Face CSV layout).
#include <doctest/doctest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/render/blendshapes.hpp"
#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/interchange.hpp"
#include "upperface/render/mapping.hpp"

using namespace upperface;
using namespace upperface::render;

namespace {

const std::filesystem::path kDefaultHead = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets/head.glb";

void write(const std::filesystem::path& p, const std::string& text) {
  std::ofstream(p, std::ios::binary) << text;
}
std::string read(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// A hand-written glTF (independent of our writer): one triangle with morph targets named
// ARKit-style with Left/Right words, and the same numbers in a side .bin file.
std::filesystem::path tiny_gltf_with_names(const std::filesystem::path& dir, std::vector<std::string> names) {
  std::vector<float> f = {0, 0, 0, 1, 0, 0, 0, 1, 0};  // POSITION
  for (size_t t = 0; t < names.size(); ++t)
    f.insert(f.end(), {0, 0.1f, 0, 0, 0.1f, 0, 0, 0.1f, 0});  // targets
  std::string bin(reinterpret_cast<const char*>(f.data()), f.size() * 4);
  write(dir / "tri.bin", bin);
  nlohmann::json j;
  j["asset"] = {{"version", "2.0"}};
  j["buffers"] = {{{"uri", "tri.bin"}, {"byteLength", bin.size()}}};
  j["bufferViews"] = nlohmann::json::array();
  j["accessors"] = nlohmann::json::array();
  for (size_t a = 0; a <= names.size(); ++a) {
    j["bufferViews"].push_back({{"buffer", 0}, {"byteOffset", a * 36}, {"byteLength", 36}});
    j["accessors"].push_back({{"bufferView", a},
                              {"componentType", 5126},
                              {"count", 3},
                              {"type", "VEC3"},
                              {"min", {0, 0, 0}},
                              {"max", {1, 1, 0.0}}});
  }
  nlohmann::json targets = nlohmann::json::array();
  for (size_t t = 0; t < names.size(); ++t) targets.push_back({{"POSITION", t + 1}});
  j["meshes"] = {{{"name", "face"},
                  {"primitives", {{{"attributes", {{"POSITION", 0}}}, {"targets", targets}}}},
                  {"extras", {{"targetNames", names}}}}};
  j["nodes"] = {{{"name", "face"}, {"mesh", 0}}};
  j["scenes"] = {{{"nodes", {0}}}};
  j["scene"] = 0;
  write(dir / "tri.gltf", j.dump());
  return dir / "tri.gltf";
}

std::vector<unsigned char> base64_decode(const std::string& s) {
  auto val = [](char c) -> int {
    if (c >= 'A' && c <= 'Z') return c - 'A';
    if (c >= 'a' && c <= 'z') return c - 'a' + 26;
    if (c >= '0' && c <= '9') return c - '0' + 52;
    return c == '+' ? 62 : c == '/' ? 63 : -1;
  };
  std::vector<unsigned char> out;
  int buf = 0, bits = 0;
  for (char c : s) {
    int v = val(c);
    if (v < 0) continue;
    buf = (buf << 6) | v;
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back((unsigned char)((buf >> bits) & 0xff));
    }
  }
  return out;
}

Curves ramp(long frames, double fps) {
  Curves c;
  c.fps = fps;
  c.values.setZero(frames, kNumChannels);
  for (long k = 0; k < frames; ++k) {
    c.values(k, index(Channel::AU01)) = 5.0f * float(k) / float(frames - 1);
    c.values(k, index(Channel::RX)) = 0.3f;
  }
  c.synthetic = true;
  return c;
}

}  // namespace

TEST_CASE("blendshape names match across ARKit spellings") {
  CHECK(canonical_blendshape("browDown_L") == canonical_blendshape("browDownLeft"));
  CHECK(canonical_blendshape("BrowDownLeft") == canonical_blendshape("blendShape1.browDown_L"));
  CHECK(canonical_blendshape("eyeBlink_R") == canonical_blendshape("eyeBlinkRight"));
  CHECK(canonical_blendshape("browInnerUp") != canonical_blendshape("browOuterUp_L"));
  CHECK(arkit_index("EyeBlinkLeft") == 0);
  CHECK(arkit_index("tongueOut") == 51);
  CHECK_FALSE(arkit_index("smile").has_value());
}

TEST_CASE("a head with browDownLeft-style names takes the default _L/_R mapping") {
  auto dir = test::scratch("head_names");
  const std::vector<std::string> names = {"browInnerUp",     "browDownLeft",     "browDownRight",
                                          "browOuterUpLeft", "browOuterUpRight", "eyeWideLeft",
                                          "eyeWideRight",    "cheekSquintLeft",  "cheekSquintRight",
                                          "eyeSquintLeft",   "eyeSquintRight"};
  Head h = load_head(tiny_gltf_with_names(dir, names));
  REQUIRE(h.blendshapes.size() == names.size());
  ResolvedMapping r = resolve_mapping(h, default_mapping());
  REQUIRE(r.per_au[size_t(index(Channel::AU04))].size() == 2);
  CHECK(h.blendshapes[size_t(r.per_au[size_t(index(Channel::AU04))][0].first)] == "browDownLeft");
  // A head without the shape a mapping needs is one clear error naming the file and the shape.
  Head few = load_head(tiny_gltf_with_names(dir, {"browInnerUp"}));
  try {
    resolve_mapping(few, default_mapping());
    FAIL("expected an error");
  } catch (const FileError& e) {
    CHECK(std::string(e.what()).find("tri.gltf") != std::string::npos);
    CHECK(std::string(e.what()).find("browOuterUp_L") != std::string::npos);
  }
}

TEST_CASE("the default head has the ARKit shapes, separate feature nodes and a neck pivot") {
  Head h = load_head(kDefaultHead);
  for (const char* n :
       {"browInnerUp", "browDown_L", "browDown_R", "browOuterUp_L", "browOuterUp_R", "eyeWide_L", "eyeWide_R",
        "eyeSquint_L", "eyeSquint_R", "cheekSquint_L", "cheekSquint_R", "eyeBlink_L", "eyeBlink_R"})
    CHECK_MESSAGE(h.find_blendshape(n) >= 0, n);
  std::set<std::string> nodes;
  for (const auto& n : h.nodes) nodes.insert(n.name);
  for (const char* n : {"brow_L", "brow_R", "lid_L", "lid_R", "cheek_L", "cheek_R", "eye_L", "eye_R", "head"})
    CHECK_MESSAGE(nodes.count(n) == 1, n);
  CHECK(h.pivot_node == "neck_pivot");
  // The subject's left brow is at +x (glTF: the head faces +z), as in the Face Cap head.
  for (const auto& n : h.nodes)
    if (n.name == "brow_L") CHECK(glm::vec3(n.world * glm::vec4(n.primitives[0].position[0], 1)).x > 0);
}

TEST_CASE("bad head files give one error naming the file") {
  auto dir = test::scratch("head_bad");
  auto expect = [](const std::filesystem::path& p, const std::string& what) {
    try {
      load_head(p);
      FAIL("expected an error for " << p);
    } catch (const FileError& e) {
      const std::string m = e.what();
      CHECK_MESSAGE(m.find(p.filename().string()) != std::string::npos, m);
      CHECK_MESSAGE(m.find(what) != std::string::npos, m);
    }
  };
  expect(dir / "missing.glb", "no such file");
  write(dir / "empty.glb", "");
  expect(dir / "empty.glb", "empty");
  const std::string full = read(kDefaultHead);
  write(dir / "truncated.glb", full.substr(0, full.size() / 3));
  expect(dir / "truncated.glb", "glTF");
  write(dir / "text.gltf", "this is not json");
  expect(dir / "text.gltf", "glTF");
  write(dir / "nomesh.gltf",
        R"({"asset":{"version":"2.0"},"nodes":[{"name":"a"}],"scenes":[{"nodes":[0]}]})");
  expect(dir / "nomesh.gltf", "no triangle meshes");
}

TEST_CASE("mapping JSON: defaults, overrides, and bad files") {
  auto dir = test::scratch("mapping");
  AuMapping d = default_mapping();
  CHECK(d.aus[size_t(index(Channel::AU01))].blendshapes.at(0).name == "browInnerUp");
  CHECK(d.aus[size_t(index(Channel::AU07))].blendshapes.size() == 2);
  write(dir / "m.json", R"({"format":"upperface-au-mapping/1","au_full_scale":4,
    "aus":{"AU01":{"gain":2,"blendshapes":{"browInnerUp":0.5,"browOuterUp_L":0.25}}},"rotation_gain":{"RY":-1}})");
  AuMapping m = load_mapping(dir / "m.json");
  CHECK(m.au_full_scale == 4.0f);
  CHECK(m.aus[0].gain == 2.0f);
  CHECK(m.aus[0].blendshapes.size() == 2);
  CHECK(m.aus[size_t(index(Channel::AU02))].blendshapes.size() == 2);  // untouched default
  CHECK(m.rotation_gain[1] == -1.0f);
  // ARKit weights: AU01 = 2 -> browInnerUp = gain 2 * 0.5 * 2 / 4 = 0.5, browOuterUp_L = 0.25.
  float au[kNumAUs] = {2, 0, 0, 0, 0, 0};
  auto w = arkit_weights(m, au);
  CHECK(w[size_t(*arkit_index("browInnerUp"))] == doctest::Approx(0.5));
  CHECK(w[size_t(*arkit_index("browOuterUpLeft"))] == doctest::Approx(0.25));
  // Round trip through the writer.
  write(dir / "rt.json", mapping_to_json(m));
  CHECK(load_mapping(dir / "rt.json").aus[0].blendshapes[1].weight == 0.25f);
  auto bad = [&](const std::string& text, const std::string& what) {
    write(dir / "bad.json", text);
    try {
      load_mapping(dir / "bad.json");
      FAIL("expected an error for " << text);
    } catch (const FileError& e) {
      CHECK_MESSAGE(std::string(e.what()).find("bad.json") != std::string::npos, e.what());
      CHECK_MESSAGE(std::string(e.what()).find(what) != std::string::npos, e.what());
    }
  };
  bad("{", "not valid JSON");
  bad(R"({"aus":{"AU12":{"gain":1}}})", "AU12");
  bad(R"({"aus":{"AU01":{"gain":"big"}}})", "must be a number");
  bad(R"({"colour":1})", "unknown key 'colour'");
  bad(R"({"au_full_scale":0})", "outside");
  CHECK_THROWS_AS(load_mapping(dir / "none.json"), FileError);
}

TEST_CASE("Live Link Face CSV: header layout, timecodes and weights") {
  auto dir = test::scratch("livelink");
  Curves c = ramp(26, 25.0);
  export_livelink_csv(default_mapping(), c, dir / "anim.csv");
  std::ifstream f(dir / "anim.csv");
  std::string header, line;
  std::getline(f, header);
  std::vector<std::string> cols;
  for (std::stringstream s(header); std::getline(s, line, ',');) cols.push_back(line);
  REQUIRE(cols.size() == 2 + 61);
  CHECK(cols[0] == "Timecode");
  CHECK(cols[1] == "BlendShapeCount");
  CHECK(cols[2] == "EyeBlinkLeft");
  CHECK(cols[2 + 41] == "BrowDownLeft");
  CHECK(cols[2 + 43] == "BrowInnerUp");
  CHECK(cols[2 + 51] == "TongueOut");
  CHECK(cols[2 + 52] == "HeadYaw");
  CHECK(cols.back() == "RightEyeRoll");
  std::vector<std::vector<std::string>> rows;
  while (std::getline(f, line)) {
    rows.emplace_back();
    for (std::stringstream s(line); std::getline(s, header, ',');) rows.back().push_back(header);
  }
  REQUIRE(rows.size() == 26);
  CHECK(rows[0][0] == "00:00:00:00.000");
  CHECK(rows[25][0] == "00:00:01:00.000");
  CHECK(rows[1][1] == "61");
  // Frame 25: AU01 = 5 -> BrowInnerUp 1; RX = 0.3 -> HeadPitch 0.3.
  const size_t inner =
      2 + size_t(std::find(cols.begin() + 2, cols.end(), "BrowInnerUp") - (cols.begin() + 2));
  CHECK(std::stod(rows[25][inner]) == doctest::Approx(1.0));
  CHECK(std::stod(rows[0][inner]) == doctest::Approx(0.0));
  CHECK(std::stod(rows[25][2 + 53]) == doctest::Approx(0.3));
}

TEST_CASE("the animated glTF export loads back with its channels and values") {
  auto dir = test::scratch("gltf_export");
  Head h = load_head(kDefaultHead);
  Curves c = ramp(12, 24.0);
  export_gltf_animation(h, resolve_mapping(h, default_mapping()), c, dir / "anim.gltf");
  // Read back by our loader: the same shapes and nodes.
  Head back = load_head(dir / "anim.gltf");
  CHECK(back.blendshapes.size() == h.blendshapes.size());
  CHECK(back.nodes.size() == h.nodes.size());
  // Read back as plain JSON: one animation, a rotation channel and weights channels.
  nlohmann::json j = nlohmann::json::parse(read(dir / "anim.gltf"));
  REQUIRE(j["animations"].size() == 1);
  int rotations = 0, weights = 0, rot_sampler = -1;
  for (const auto& ch : j["animations"][0]["channels"]) {
    if (ch["target"]["path"] == "rotation") ++rotations, rot_sampler = ch["sampler"];
    if (ch["target"]["path"] == "weights") ++weights;
  }
  CHECK(rotations == 1);
  CHECK(weights >= 6);  // head, brows, lids, cheeks
  const auto& s = j["animations"][0]["samplers"][size_t(rot_sampler)];
  const auto& in = j["accessors"][s["input"].get<size_t>()];
  CHECK(in["count"] == 12);
  CHECK(in["max"][0].get<double>() == doctest::Approx(11.0 / 24.0));
  // The rotation keys: RX = 0.3 is a turn of 0.3 rad about +x in glTF axes (y up, z to the viewer),
  // i.e. the quaternion (sin 0.15, 0, 0, cos 0.15): the face tips down.
  const auto& out = j["accessors"][s["output"].get<size_t>()];
  const auto& bv = j["bufferViews"][out["bufferView"].get<size_t>()];
  std::string uri = j["buffers"][0]["uri"];
  auto bytes = base64_decode(uri.substr(uri.find(',') + 1));
  float q[4];
  std::memcpy(q, bytes.data() + bv.value("byteOffset", 0) + out.value("byteOffset", 0), 16);
  CHECK(q[0] == doctest::Approx(std::sin(0.15)).epsilon(1e-4));
  CHECK(q[1] == doctest::Approx(0).epsilon(1e-4));
  CHECK(q[2] == doctest::Approx(0).epsilon(1e-4));
  CHECK(q[3] == doctest::Approx(std::cos(0.15)).epsilon(1e-4));
}

TEST_CASE("the Face Cap head exports an animation that loads back") {
  REQUIRE_SHARED("data/heads/facecap_plain_notex.glb");
  auto dir = test::scratch("gltf_export_facecap");
  Head h = load_head(test::shared("data/heads/facecap_plain_notex.glb"));
  export_gltf_animation(h, resolve_mapping(h, default_mapping()), ramp(5, 30.0), dir / "anim.glb");
  Head back = load_head(dir / "anim.glb");
  CHECK(back.blendshapes.size() == 52);
}

TEST_CASE("frame states: exact sampling at k / fps and idle blinks that say they are not predicted") {
  Head h = load_head(kDefaultHead);
  Curves c = ramp(11, 10.0);  // AU01 0..5 over frames 0..10 at 10 fps
  // Curve frame k is at t = k / 10: t = 0.3 gives frame 3 exactly, t = 0.35 the midpoint of 3 and 4.
  CHECK(sample_curves(c, 0.3)[0] == doctest::Approx(1.5));
  CHECK(sample_curves(c, 0.35)[0] == doctest::Approx(1.75));
  CHECK(sample_curves(c, -1.0)[0] == doctest::Approx(0.0));  // held at the ends
  CHECK(sample_curves(c, 99.0)[0] == doctest::Approx(5.0));
  const int inner = h.find_blendshape("browInnerUp"), blink = h.find_blendshape("eyeBlink_L");
  FrameBuilder plain(h, resolve_mapping(h, default_mapping()));
  CHECK(plain.at(c, 0.5, Camera{}).weights[size_t(inner)] == doctest::Approx(0.5));
  FrameOptions fo;
  fo.idle_blinks = true;
  FrameBuilder blinking(h, resolve_mapping(h, default_mapping()), fo);
  int marked = 0, closed = 0;
  for (int k = 0; k < 25 * 12; ++k) {  // 12 s at 25 fps
    const FrameState a = plain.at(c, k / 25.0, Camera{}), b = blinking.at(c, k / 25.0, Camera{});
    CHECK(a.weights[size_t(blink)] == 0.0f);
    CHECK_FALSE(a.idle_blink);
    marked += b.idle_blink;
    closed += b.weights[size_t(blink)] > 0.5f;
    if (!b.idle_blink) CHECK(b.weights[size_t(blink)] == 0.0f);
  }
  CHECK(closed >= 3);          // one blink per 4 s slot, at least a frame each mostly closed
  CHECK(marked <= 3 * 6 + 3);  // each blink lasts 0.21 s (about 5 frames)
}
