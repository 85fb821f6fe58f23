// `upperface init-model`: writes a checkpoint with random weights for a config (until one is trained).
#include <algorithm>
#include <cstdio>
#include <fstream>

#include "command.hpp"
#include "upperface/base/json.hpp"
#include "upperface/model/model.hpp"

namespace upperface::cli {

namespace {
int run_init_model(Args& args) {
  const std::string out_path = args.required({"-o", "--output"});
  const auto config_path = args.value({"--config"});
  const long seed = args.integer({"--seed"}, 1);
  const auto text_dim = args.value({"--text-dim"});
  const auto text_embedding = args.value({"--text-embedding"});
  const std::string dtype_s = args.value_or({"--dtype"}, "F32");
  const std::vector<std::string> extensions = args.values({"--extension"});
  args.positionals(0, 0);
  DType dtype;
  if (dtype_s == "F32")
    dtype = DType::F32;
  else if (dtype_s == "F16")
    dtype = DType::F16;
  else if (dtype_s == "BF16")
    dtype = DType::BF16;
  else
    throw UsageError("--dtype must be F32, F16 or BF16, got '" + dtype_s + "'");

  nlohmann::json j = ModelConfig{}.to_json();
  if (config_path) {
    if (!std::ifstream(*config_path)) throw FileError(*config_path, "cannot open");
    const nlohmann::json user = read_json_file(*config_path);
    if (!user.is_object()) throw FileError(*config_path, "expected a JSON object of config keys");
    for (auto it = user.begin(); it != user.end(); ++it) j[it.key()] = it.value();
  }
  if (text_dim) {
    try {
      j["text_dim"] = std::stoi(*text_dim);
    } catch (const std::exception&) {
      throw UsageError("--text-dim needs a whole number");
    }
  }
  if (text_embedding) j["text_embedding"] = *text_embedding;
  if (!extensions.empty()) {
    j["extensions"] = extensions;
    if (std::find(extensions.begin(), extensions.end(), kExtFrameDecoder) != extensions.end()) {
      j["dec_layers"] = 0;  // the frame decoder replaces the channel decoders
      const ModelConfig def;
      if (!j.contains("frame_channels")) j["frame_channels"] = def.frame_channels;
      if (!j.contains("frame_kernel")) j["frame_kernel"] = def.frame_kernel;
      if (!j.contains("frame_layers")) j["frame_layers"] = def.frame_layers;
    }
  }
  ModelConfig cfg;
  try {
    cfg = ModelConfig::from_json(j);
  } catch (const Error& e) {
    if (config_path) throw FileError(*config_path, e.what());
    throw;
  }
  const Model m = Model::random(cfg, uint64_t(seed));
  m.save(out_path, dtype);
  std::fprintf(stderr, "%s: random weights (seed %ld), %zu parameters, %s\n", out_path.c_str(), seed,
               m.params().size(), dtype_name(dtype));
  return 0;
}

const Registration reg{
    {"init-model", "write a checkpoint with random weights (default or given config)",
     "usage: upperface init-model -o M.safetensors [--config CONFIG.json] [--text-dim N]\n"
     "                            [--text-embedding NAME] [--seed N] [--dtype F32|F16|BF16]\n"
     "                            [--extension NAME ...]\n"
     "  Writes a checkpoint of the model in ../shared/spec/MODEL.md with random weights (fan-in uniform,\n"
     "  reproducible from --seed). CONFIG.json holds config keys overriding the default model\n"
     "  (d_model 64, 4 heads, d_ff 400, 4/4/4 layers, 64 bins, text_dim 768).\n"
     "  --text-embedding NAME  the word-embedding source the model expects (checked by predict)\n"
     "  --extension NAME       a named extension beyond the paper's model (repeatable): f0_relative,\n"
     "                         frame_decoder, frame_prosody (with frame_decoder) (docs/model.md,\n"
     "                         \"Extensions\"); without it, the paper's model\n",
     &run_init_model}};
}  // namespace

}  // namespace upperface::cli
