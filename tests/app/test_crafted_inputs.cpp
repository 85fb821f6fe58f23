// Crafted hostile files through the release CLI, one per failure class a fuzzer found in the
// parsers: each ends with exit 1 (or 2), one message naming the file, within a time and an
// address-space cap (so an allocation sized from an unchecked count fails the test, too).
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/base/types.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/speech/audio.hpp"

namespace fs = std::filesystem;

namespace {

std::string cli() { return std::string(UPPERFACE_CLI); }

void write(const fs::path& p, const std::string& bytes) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f << bytes;
}

// Runs the CLI with at most 1.5 GiB of address space and 60 s; checks exit 1 or 2 and one error
// line that names `file`. Returns stderr.
std::string refused(const std::string& args, const fs::path& file) {
  const auto r = test::run("prlimit --as=" + std::to_string(3L << 29) + " timeout 60 " + cli() + " " + args);
  INFO("upperface " << args << "\nexit " << r.code << "\nstderr: " << r.err);
  CHECK((r.code == 1 || r.code == 2));
  CHECK(r.err.find(file.string()) != std::string::npos);
  if (r.code == 1) CHECK(std::count(r.err.begin(), r.err.end(), '\n') == 1);
  return r.err;
}

std::string nested(int levels, const std::string& inner = "1") {
  return std::string(size_t(levels), '[') + inner + std::string(size_t(levels), ']');
}

// A one-triangle glTF whose POSITION accessor has `count` elements over a 2-float buffer.
std::string gltf_with_count(const std::string& count, const std::string& extras = "{}") {
  return R"({"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"name":"n","mesh":0}],)"
         R"("meshes":[{"name":"m","extras":)" +
         extras +
         R"(,"primitives":[{"attributes":{"POSITION":0}}]}],)"
         R"("accessors":[{"bufferView":0,"componentType":5126,"count":)" +
         count +
         R"(,"type":"VEC3"}],"bufferViews":[{"buffer":0,"byteLength":8}],)"
         R"("buffers":[{"byteLength":8,"uri":"data:application/octet-stream;base64,AAAAAAAAAAA="}]})";
}

// A safetensors file of the given header JSON and data bytes.
std::string safetensors(const std::string& header, const std::string& data = "") {
  std::string h = header;
  while ((h.size() + 8) % 8) h += ' ';
  std::string out(8, '\0');
  const uint64_t n = h.size();
  for (int i = 0; i < 8; ++i) out[size_t(i)] = char((n >> (8 * i)) & 0xff);
  return out + h + data;
}

std::string npy(const std::string& shape_tuple) {
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': " + shape_tuple + ", }";
  while ((10 + header.size() + 1) % 64) header += ' ';
  header += '\n';
  std::string out = "\x93NUMPY";
  out += char(header.size() < 65536 ? 1 : 2);
  out += char(0);
  if (header.size() < 65536) {
    out += char(header.size() & 0xff);
    out += char((header.size() >> 8) & 0xff);
  } else {
    for (int i = 0; i < 4; ++i) out += char((header.size() >> (8 * i)) & 0xff);
  }
  return out + header + std::string(16, '\0');
}

}  // namespace

TEST_CASE("crafted glTF heads: wrapping and huge accessor counts, deep extras") {
  const auto dir = test::scratch("crafted_gltf");
  const auto png = (dir / "out.png").string();
  for (const std::string count : {"4611686018427387904", "1000000000000", "100000000", "3"}) {
    const auto f = dir / ("count_" + count + ".gltf");
    write(f, gltf_with_count(count));
    const auto err = refused("pose -o " + png + " --head " + f.string(), f);
    CHECK(err.find("accessor 0") != std::string::npos);
  }
  const auto deep = dir / "deep_extras.gltf";
  write(deep, gltf_with_count("1", nested(60000)));
  CHECK(refused("pose -o " + png + " --head " + deep.string(), deep).find("nested deeper") !=
        std::string::npos);
}

TEST_CASE("crafted checkpoints: a large config with no tensors, a deep header, a 1e400 number") {
  const auto dir = test::scratch("crafted_checkpoint");
  // The bundled autoregressive model's config, scaled up: every key is valid, no tensor is there.
  const auto base = nlohmann::json::parse(
      upperface::SafeTensors::read(std::string(UPPERFACE_SOURCE_DIR) + "/assets/transformer-ar.safetensors")
          .metadata()
          .at("config"));
  const auto cfg = [&](int d_model, int layers) {
    nlohmann::json c = base;
    c.update({{"d_model", d_model},
              {"n_heads", 8},
              {"d_ff", 4 * d_model},
              {"enc_layers", layers},
              {"cmam_layers", layers},
              {"dec_layers", layers}});
    return nlohmann::json{{"__metadata__", {{"config", c.dump()}}}}.dump();
  };
  for (const auto& [name, header] :
       {std::pair{"big_config", cfg(1024, 8)}, std::pair{"huge_config", cfg(4096, 64)}}) {
    const auto f = dir / (std::string(name) + ".safetensors");
    write(f, safetensors(header));
    const auto err = refused("checkpoint info " + f.string(), f);
    CHECK(err.find("missing tensor") != std::string::npos);
  }
  const auto deep = dir / "deep_shape.safetensors";
  write(deep, safetensors(R"({"a":{"dtype":"F32","shape":)" + nested(60000) + R"(,"data_offsets":[0,0]}})"));
  CHECK(refused("checkpoint info " + deep.string(), deep).find("nested deeper") != std::string::npos);
  const auto big = dir / "big_number.safetensors";
  write(big,
        safetensors(R"({"a":{"dtype":"F32","shape":[1e400],"data_offsets":[0,4]}})", std::string(4, '\0')));
  refused("checkpoint info " + big.string(), big);
}

TEST_CASE("crafted session and study plan JSON: 1e400, deep nesting") {
  const auto dir = test::scratch("crafted_json");
  const auto s = dir / "big.session.json";
  write(s, R"({"format":"upperface-session","version":1e400,"audio":"a.wav","words":{"path":"w.csv"}})");
  refused("session show " + s.string(), s);
  const auto s2 = dir / "big2.session.json";
  write(
      s2,
      R"({"format":"upperface-session","version":1,"name":1e400,"audio":"a.wav","words":{"path":"w.csv"}})");
  refused("session show " + s2.string(), s2);
  const auto deep = dir / "deep.session.json";
  write(deep, R"({"format":"upperface-session","version":1,"audio":"a.wav","words":{"path":"w.csv","x":)" +
                  nested(60000) + "}}");
  CHECK(refused("session show --json " + deep.string(), deep).find("nested deeper") != std::string::npos);
  const auto plan = dir / "plan.json";
  write(plan, R"({"format":"upperface-study-plan","version":1,"seed":1e400,"conditions":[],"ipus":[]})");
  refused("study prepare " + plan.string() + " -o " + (dir / "out").string(), plan);
  const auto plan2 = dir / "deep_plan.json";
  write(plan2, R"({"format":"upperface-study-plan","version":1,"name":)" + nested(60000) + "}");
  refused("study prepare " + plan2.string() + " -o " + (dir / "out").string(), plan2);
}

TEST_CASE("crafted .npy vectors: a 20-digit dimension, 40 KB of spaces, a wrapping product") {
  const auto dir = test::scratch("crafted_npy");
  upperface::Audio a;
  a.sample_rate = 16000;
  a.samples.assign(16000, 0.0f);
  for (size_t i = 0; i < a.samples.size(); ++i) a.samples[i] = 0.1f * float(std::sin(double(i) * 0.05));
  upperface::write_wav(dir / "a.wav", a);
  write(dir / "w.csv", "start_s,end_s,word\n0.1,0.4,hello\n0.5,0.9,world\n");
  const std::string model = std::string(UPPERFACE_SOURCE_DIR) + "/assets/model.safetensors";
  const std::pair<const char*, std::string> cases[] = {{"digits.npy", "(99999999999999999999, 4)"},
                                                       {"spaces.npy", "(2," + std::string(40000, ' ') + "4)"},
                                                       {"wraps.npy", "(4, 4611686018427387904)"},
                                                       {"empty.npy", "(0, 4)"}};
  for (const auto& [name, shape] : cases) {
    const auto f = dir / name;
    write(f, npy(shape));
    refused("predict --audio " + (dir / "a.wav").string() + " --words " + (dir / "w.csv").string() +
                " --model " + model + " --vectors " + f.string() + " -o " + (dir / "p.csv").string(),
            f);
  }
}

TEST_CASE("crafted OpenFace CSVs: a far last timestamp, 1e300, a gap named by its line") {
  const auto dir = test::scratch("crafted_openface");
  const std::string hdr =
      "frame, timestamp, confidence, success, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, "
      "pose_Rx, pose_Ry, pose_Rz\n";
  const std::string row = ", 0.98, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0\n";
  const std::pair<const char*, std::string> cases[] = {
      {"far.csv", "1, 0" + row + "2, 400000" + row},
      {"huge.csv", "1, 0" + row + "2, 1e300" + row},
      {"late_start.csv", "1, 5000" + row + "2, 5000.04" + row},
      {"gap.csv", "1, 0" + row + "2, 0.04" + row + "3, 60" + row}};
  for (const auto& [name, body] : cases) {
    const auto f = dir / name;
    write(f, hdr + body);
    const auto err = refused("openface " + f.string() + " -o " + (dir / "out.csv").string(), f);
    CHECK(err.find("line ") != std::string::npos);
  }
  CHECK(!fs::exists(dir / "out.csv"));
}
