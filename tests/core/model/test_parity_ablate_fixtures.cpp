// The ablation parity fixtures (tests/fixtures/parity_ablate_*, written by tools/torch_reference.py)
// read with the core's safetensors reader and hold what their README promises: the shared fixture's
// config plus "ablate", its tensors minus the ablated module, a gradient for every parameter, and
// inputs the core's tensor-batch reader accepts.
#include <doctest/doctest.h>

#include <filesystem>
#include <map>
#include <set>
#include <string>

#include "shared_data.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/tensor_io.hpp"

using namespace upperface;

namespace {
std::filesystem::path fixture(const std::string& ablation) {
  return std::filesystem::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures" / ("parity_ablate_" + ablation);
}

std::map<std::string, Shape> shapes(const SafeTensors& st, const std::string& prefix = "") {
  std::map<std::string, Shape> m;
  for (const auto& t : st.tensors())
    if (t.name.rfind(prefix, 0) == 0) m[t.name.substr(prefix.size())] = t.shape;
  return m;
}

nlohmann::json config_of(const SafeTensors& st) { return nlohmann::json::parse(st.metadata().at("config")); }

// Checks the parts every ablation fixture shares; returns the model's tensor shapes.
std::map<std::string, Shape> check_common(const std::string& ablation) {
  const auto dir = fixture(ablation);
  const auto model = SafeTensors::read(dir / "model.safetensors");
  const auto expected = SafeTensors::read(dir / "expected.safetensors");
  const auto cfg = config_of(model);
  CHECK(cfg["ablate"] == nlohmann::json::array({ablation}));
  const ModelConfig mc = ModelConfig::from_json(cfg);  // unknown keys ("ablate") are ignored
  CHECK(mc.d_model == 32);
  CHECK(mc.bins == 16);
  CHECK(mc.text_dim == 24);
  const auto params = shapes(model);
  CHECK(shapes(expected, "grad.") == params);  // one gradient per parameter, same shape
  CHECK(expected.at("logits").shape == Shape{3, 9, 24, 16});
  CHECK(expected.at("memory").shape == Shape{3, 9, 32});
  CHECK(expected.at("greedy").dtype == DType::I64);
  const auto tb = read_tensor_batch(SafeTensors::read(dir / "inputs.safetensors"), mc);
  CHECK(tb.B == 3);
  CHECK(tb.T == 24);
  return params;
}
}  // namespace

TEST_CASE("the cmam ablation fixture has the full model's tensors except the CMAM layers") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  const auto full = shapes(SafeTensors::read(test::shared("fixtures/parity/small/model.safetensors")));
  const auto params = check_common("cmam");
  std::map<std::string, Shape> want;
  for (const auto& [name, shape] : full)
    if (name.rfind("cmam.", 0) != 0) want[name] = shape;
  CHECK(full.size() > want.size());
  CHECK(params == want);
}

TEST_CASE("the aur ablation fixture has per-channel heads on d_model and no coupling convolutions") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  const auto full = shapes(SafeTensors::read(test::shared("fixtures/parity/small/model.safetensors")));
  const auto params = check_common("aur");
  std::map<std::string, Shape> want;
  for (const auto& [name, shape] : full) {
    if (name.rfind("aur.conv.", 0) == 0) continue;
    want[name] = shape;
    if (name.rfind("aur.heads.", 0) == 0 && name.size() > 7 && name.substr(name.size() - 7) == ".weight")
      want[name] = Shape{16, 32};  // [V, d_model] instead of [V, 64]
  }
  CHECK(params == want);
}
