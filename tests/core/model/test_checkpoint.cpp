// Checkpoints: any allowed config round-trips; a wrong format, version, config key, tensor set or shape
// is refused with a message that says what was expected.
#include <doctest/doctest.h>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/text/embeddings.hpp"

using namespace upperface;

namespace {
ModelConfig small_config() {
  ModelConfig c = test::small_model_config(32, 40, 64, 12);
  c.cmam_layers = 2;
  c.f0_frames_per_word = 10;
  return c;
}
// A checkpoint of `m` with its config JSON edited and tensors renamed/reshaped/dropped/added.
std::filesystem::path write_variant(const std::filesystem::path& path, const Model& m,
                                    const std::function<void(nlohmann::json&)>& edit_config,
                                    const std::string& drop = "", const std::string& reshape = "",
                                    const Shape& new_shape = {}, bool add_extra = false) {
  SafeTensorsWriter w;
  nlohmann::json j = m.config().to_json();
  if (edit_config) edit_config(j);
  w.set_metadata("config", j.dump());
  std::vector<float> big(1 << 16, 0.5f);
  for (const auto& p : param_table(m.config())) {
    if (p.name == drop) continue;
    if (p.name == reshape)
      w.add(p.name, new_shape, big.data());
    else
      w.add(p.name, p.shape, m.params().data() + p.offset);
  }
  if (add_extra) w.add("decoders.9.embed.weight", {65, 32}, big.data());
  w.write(path);
  return path;
}
std::string load_error(const std::filesystem::path& p) {
  try {
    Model::load(p);
  } catch (const FileError& e) {
    return e.what();
  }
  return "";
}
struct FakeEmbeddings : WordEmbeddings {
  std::string n;
  int d;
  FakeEmbeddings(std::string name_, int dim_) : n(std::move(name_)), d(dim_) {}
  std::string name() const override { return n; }
  int dim() const override { return d; }
  Eigen::MatrixXf embed(const std::vector<WordRef>& words) const override {
    return Eigen::MatrixXf::Zero(long(words.size()), d);
  }
};
}  // namespace

TEST_CASE("the default config has the contract's parameter count") {
  CHECK(param_count(ModelConfig{}) == 3975936);  // MODEL.md: 3,975,936 with text_dim 768
}

TEST_CASE("checkpoints round-trip exactly in F32 and closely in F16 / BF16") {
  const auto dir = test::scratch("checkpoint_roundtrip");
  auto cfg = small_config();
  cfg.text_embedding = "builtin-test";
  cfg.extra["trainer_step"] = 1234;  // unknown keys are kept
  const Model m = Model::random(cfg, 3);
  m.save(dir / "m32.safetensors");
  m.save(dir / "m16.safetensors", DType::F16);
  m.save(dir / "mbf.safetensors", DType::BF16);
  const Model a = Model::load(dir / "m32.safetensors");
  CHECK(a.params() == m.params());
  CHECK(a.config().text_embedding == "builtin-test");
  CHECK(a.config().extra.at("trainer_step") == 1234);
  CHECK(a.config().cmam_layers == 2);
  for (const char* f : {"m16.safetensors", "mbf.safetensors"}) {
    const Model b = Model::load(dir / f);
    double worst = 0;
    for (size_t i = 0; i < m.params().size(); ++i)
      worst =
          std::max(worst, double(std::abs(b.params()[i] - m.params()[i]) / (std::abs(m.params()[i]) + 1e-3)));
    CHECK(worst < 1e-2);
  }
}

TEST_CASE("bad checkpoints are refused with what was expected") {
  const auto dir = test::scratch("checkpoint_bad");
  auto cfg = small_config();
  const Model m = Model::random(cfg, 5);
  auto err = [&](const std::string& name, const std::function<void(nlohmann::json&)>& edit,
                 const std::string& drop = "", const std::string& reshape = "", const Shape& shape = {},
                 bool extra = false) {
    return load_error(write_variant(dir / name, m, edit, drop, reshape, shape, extra));
  };

  CHECK(err("ok.safetensors", nullptr).empty());
  CHECK(err("format.safetensors", [](auto& j) { j["format"] = "gpt2"; }).find("unknown format \"gpt2\"") !=
        std::string::npos);
  CHECK(err("version.safetensors", [](auto& j) { j["version"] = 2; }).find("unknown version 2") !=
        std::string::npos);
  CHECK(err("nokey.safetensors", [](auto& j) { j.erase("d_ff"); }).find("missing key d_ff") !=
        std::string::npos);
  CHECK(err("heads.safetensors", [](auto& j) { j["n_heads"] = 3; }).find("not a multiple of n_heads") !=
        std::string::npos);
  CHECK(err("channels.safetensors", [](auto& j) {
          j["channels"] = {"AU01", "AU02"};
        }).find("expected [AU01") != std::string::npos);
  CHECK(err("type.safetensors", [](auto& j) {
          j["bins"] = "many";
        }).find("bins = \"many\" is not an integer") != std::string::npos);
  CHECK(err("missing.safetensors", nullptr, "aur.heads.4.bias")
            .find("missing tensor aur.heads.4.bias, expected [64] (bins)") != std::string::npos);
  CHECK(err("shape.safetensors", nullptr, "", "decoders.3.embed.weight", {17, 32})
            .find("decoders.3.embed.weight: got [17,32], expected [65,32] (bins+1, d_model)") !=
        std::string::npos);
  CHECK(
      err("extra.safetensors", nullptr, "", "", {}, true).find("unexpected tensor decoders.9.embed.weight") !=
      std::string::npos);
  // A config that asks for more layers than the file has: the first missing tensor is named.
  CHECK(err("layers.safetensors", [](auto& j) {
          j["dec_layers"] = 2;
        }).find("missing tensor decoders.0.layers.1.") != std::string::npos);
  {  // no config at all
    SafeTensorsWriter w;
    const float x = 1;
    w.add("a", {1}, &x);
    w.write(dir / "noconfig.safetensors");
    CHECK(load_error(dir / "noconfig.safetensors").find("no __metadata__.config") != std::string::npos);
  }
}

TEST_CASE("the checkpoint's text_embedding and text_dim must match the embedding source") {
  auto cfg = small_config();
  cfg.text_embedding = "precomputed";
  const Model m = Model::random(cfg, 1);
  CHECK_NOTHROW(m.check_embeddings(FakeEmbeddings("precomputed", 12)));
  CHECK_THROWS_WITH_AS(
      m.check_embeddings(FakeEmbeddings("builtin-glove", 12)),
      doctest::Contains("trained with word embeddings \"precomputed\", not \"builtin-glove\""), Error);
  CHECK_THROWS_WITH_AS(m.check_embeddings(FakeEmbeddings("precomputed", 768)),
                       doctest::Contains("expects text_dim 12"), Error);
  cfg.text_embedding.clear();  // no key: any source of the right dim
  CHECK_NOTHROW(Model::random(cfg, 1).check_embeddings(FakeEmbeddings("anything", 12)));
}
