// The model's config, its one tensor table, the parameter buffer's views, and checkpoint I/O.
#include "upperface/model/model.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <set>

#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/text/embeddings.hpp"
#include "decode_pack.hpp"

namespace upperface {

// [SECTION] config

namespace {
int int_key(const nlohmann::json& j, const char* key, int lo, int hi) {
  if (!j.contains(key)) throw Error(std::string("config: missing key ") + key);
  return json_int(j[key], std::string("config: ") + key, lo, hi);
}
double num_key(const nlohmann::json& j, const char* key, double lo, double hi) {
  if (!j.contains(key)) throw Error(std::string("config: missing key ") + key);
  const auto& v = j[key];
  if (!v.is_number()) throw Error(std::string("config: ") + key + " = " + v.dump() + " is not a number");
  const double x = v.get<double>();
  if (!(x >= lo && x <= hi))
    throw Error(std::string("config: ") + key + " = " + v.dump() + " is outside [" + std::to_string(lo) +
                ", " + std::to_string(hi) + "]");
  return x;
}
const std::set<std::string>& known_keys() {
  static const std::set<std::string> k{"format",
                                       "version",
                                       "d_model",
                                       "n_heads",
                                       "d_ff",
                                       "enc_layers",
                                       "cmam_layers",
                                       "dec_layers",
                                       "channels",
                                       "bins",
                                       "f0_frames_per_word",
                                       "max_words",
                                       "max_frames",
                                       "text_dim",
                                       "fps",
                                       "f0_hop_s",
                                       "f0_min_hz",
                                       "f0_max_hz",
                                       "au_max",
                                       "rot_range_rad",
                                       "dropout",
                                       "text_embedding",
                                       "ablate",
                                       "extensions",
                                       "frame_channels",
                                       "frame_kernel",
                                       "frame_layers",
                                       "frame_words",
                                       "frame_text",
                                       "word_prior_vocab",
                                       "word_prior_only"};
  return k;
}
}  // namespace

ModelConfig ModelConfig::from_json(const nlohmann::json& j) {
  if (!j.is_object()) throw Error("config: not a JSON object");
  if (!j.contains("format") || !j["format"].is_string())
    throw Error(std::string("config: missing format (expected \"") + kModelFormat + "\")");
  if (j["format"].get<std::string>() != kModelFormat)
    throw Error("config: unknown format " + j["format"].dump() + " (this program reads \"" + kModelFormat +
                "\")");
  if (!j.contains("version") || !j["version"].is_number_integer())
    throw Error("config: missing or non-integer version");
  if (j["version"].get<long>() != kModelVersion)
    throw Error("config: unknown version " + j["version"].dump() + " (this program reads version " +
                std::to_string(kModelVersion) + ")");
  ModelConfig c;
  // Upper bounds only stop absurd files from allocating gigabytes; the contract sets no limit.
  c.d_model = int_key(j, "d_model", 2, 4096);
  c.n_heads = int_key(j, "n_heads", 1, 256);
  c.d_ff = int_key(j, "d_ff", 1, 65536);
  c.enc_layers = int_key(j, "enc_layers", 0, 64);
  c.cmam_layers = int_key(j, "cmam_layers", 0, 64);
  c.dec_layers = int_key(j, "dec_layers", 0, 64);
  c.bins = int_key(j, "bins", 2, 4096);
  c.f0_frames_per_word = int_key(j, "f0_frames_per_word", 1, 100000);
  c.max_words = int_key(j, "max_words", 1, 100000);
  c.max_frames = int_key(j, "max_frames", 1, 1000000);
  c.text_dim = int_key(j, "text_dim", 1, 65536);
  c.fps = num_key(j, "fps", 1e-3, 1e4);
  c.f0_hop_s = num_key(j, "f0_hop_s", 1e-5, 1.0);
  c.f0_min_hz = num_key(j, "f0_min_hz", 0.0, 1e5);
  c.f0_max_hz = num_key(j, "f0_max_hz", 0.0, 1e5);
  c.au_max = num_key(j, "au_max", 1e-6, 1e6);
  c.rot_range_rad = num_key(j, "rot_range_rad", 1e-6, 10.0);
  c.dropout = num_key(j, "dropout", 0.0, 1.0);
  if (c.d_model % c.n_heads != 0)
    throw Error("config: d_model " + std::to_string(c.d_model) + " is not a multiple of n_heads " +
                std::to_string(c.n_heads));
  if (c.d_model % 2 != 0)
    throw Error("config: d_model " + std::to_string(c.d_model) + " must be even (sin/cos PE)");
  if (!(c.f0_max_hz > c.f0_min_hz)) throw Error("config: f0_max_hz must exceed f0_min_hz");
  if (!j.contains("channels") || !j["channels"].is_array())
    throw Error("config: missing channels (expected the nine names AU01 ... RZ)");
  const auto& ch = j["channels"];
  bool ok = ch.size() == kNumChannels;
  for (size_t i = 0; ok && i < ch.size(); ++i)
    ok = ch[i].is_string() && ch[i].get<std::string>() == name(channel_at(int(i)));
  if (!ok)
    throw Error("config: channels " + ch.dump() + ", expected [AU01,AU02,AU04,AU05,AU06,AU07,RX,RY,RZ]");
  if (j.contains("text_embedding")) {
    if (!j["text_embedding"].is_string()) throw Error("config: text_embedding is not a string");
    c.text_embedding = j["text_embedding"].get<std::string>();
  }
  if (j.contains("ablate")) {
    if (!j["ablate"].is_array()) throw Error("config: ablate " + j["ablate"].dump() + " is not a list");
    for (const auto& a : j["ablate"]) {
      const std::string s = a.is_string() ? a.get<std::string>() : a.dump();
      if (s == "speech")
        c.ablate_speech = true;
      else if (s == "text")
        c.ablate_text = true;
      else if (s == "cmam")
        c.ablate_cmam = true;
      else if (s == "aur")
        c.ablate_aur = true;
      else
        throw Error("config: ablate " + a.dump() + " is not one of speech, text, cmam, aur");
    }
  }
  if (j.contains("extensions")) {
    if (!j["extensions"].is_array())
      throw Error("config: extensions " + j["extensions"].dump() + " is not a list of names");
    const auto known = known_extensions();
    for (const auto& e : j["extensions"]) {
      const std::string s = e.is_string() ? e.get<std::string>() : e.dump();
      if (std::find(known.begin(), known.end(), s) == known.end()) {
        std::string list;
        for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
        throw Error("config: extension " + e.dump() + " is not one this program knows (" + list +
                    "): a newer upperface wrote this checkpoint");
      }
      if (!c.has_extension(s)) c.extensions.push_back(s);
    }
  }
  if (c.frame_prosody() && !c.frame_decoder())
    throw Error("config: extension frame_prosody adds inputs to the frame decoder, so it needs frame_decoder too");
  if (c.word_prior() && !c.frame_decoder())
    throw Error("config: extension word_prior adds inputs to the frame decoder, so it needs frame_decoder too");
  if (j.contains("word_prior_vocab")) {
    if (!c.word_prior()) throw Error("config: word_prior_vocab is a key of the word_prior extension, which is not named");
    c.word_prior_vocab = int_key(j, "word_prior_vocab", 0, 10'000'000);
  }
  if (j.contains("word_prior_only")) {
    if (!c.word_prior()) throw Error("config: word_prior_only is a key of the word_prior extension, which is not named");
    c.word_prior_only = int_key(j, "word_prior_only", 0, 1);
    if (c.word_prior_only && c.word_prior_vocab)
      throw Error("config: word_prior_only reads every word as unknown, so word_prior_vocab must be absent or 0");
  }
  if (c.frame_decoder()) {
    c.frame_channels = int_key(j, "frame_channels", 1, 4096);
    c.frame_kernel = int_key(j, "frame_kernel", 1, 63);
    c.frame_layers = int_key(j, "frame_layers", 1, 16);
    if (j.contains("frame_words")) c.frame_words = int_key(j, "frame_words", 2, 3);
    if (j.contains("frame_text")) c.frame_text = int_key(j, "frame_text", 0, 1);
    if (c.frame_kernel % 2 == 0)
      throw Error("config: frame_kernel " + std::to_string(c.frame_kernel) + " must be odd (\"same\" convolutions)");
    if (c.dec_layers != 0)
      throw Error("config: frame_decoder replaces the channel decoders, so dec_layers must be 0, not " +
                  std::to_string(c.dec_layers));
    if (c.ablate_aur) throw Error("config: ablate aur has no meaning with frame_decoder (there is no AU/R decoder)");
  }
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!known_keys().count(it.key())) c.extra[it.key()] = it.value();
  return c;
}

std::vector<std::string> known_extensions() {
  return {kExtFrameDecoder, kExtF0Relative, kExtFrameProsody, kExtWordPrior};
}

bool ModelConfig::has_extension(const std::string& n) const {
  return std::find(extensions.begin(), extensions.end(), n) != extensions.end();
}

nlohmann::json ModelConfig::to_json() const {
  nlohmann::json j = extra;
  j["format"] = kModelFormat;
  j["version"] = kModelVersion;
  j["d_model"] = d_model;
  j["n_heads"] = n_heads;
  j["d_ff"] = d_ff;
  j["enc_layers"] = enc_layers;
  j["cmam_layers"] = cmam_layers;
  j["dec_layers"] = dec_layers;
  nlohmann::json ch = nlohmann::json::array();
  for (const auto& ci : kChannelTable) ch.push_back(std::string(ci.name));
  j["channels"] = ch;
  j["bins"] = bins;
  j["f0_frames_per_word"] = f0_frames_per_word;
  j["max_words"] = max_words;
  j["max_frames"] = max_frames;
  j["text_dim"] = text_dim;
  j["fps"] = fps;
  j["f0_hop_s"] = f0_hop_s;
  j["f0_min_hz"] = f0_min_hz;
  j["f0_max_hz"] = f0_max_hz;
  j["au_max"] = au_max;
  j["rot_range_rad"] = rot_range_rad;
  j["dropout"] = dropout;
  if (!text_embedding.empty()) j["text_embedding"] = text_embedding;
  if (const auto a = ablations(); !a.empty()) j["ablate"] = a;
  if (!extensions.empty()) j["extensions"] = extensions;
  if (frame_decoder()) {
    j["frame_channels"] = frame_channels;
    j["frame_kernel"] = frame_kernel;
    j["frame_layers"] = frame_layers;
    if (frame_words != 2) j["frame_words"] = frame_words;
    if (frame_text != 0) j["frame_text"] = frame_text;
    if (word_prior() && word_prior_vocab != 0) j["word_prior_vocab"] = word_prior_vocab;
    if (word_prior() && word_prior_only != 0) j["word_prior_only"] = word_prior_only;
  }
  return j;
}

std::vector<std::string> ModelConfig::ablations() const {
  std::vector<std::string> a;
  if (ablate_speech) a.push_back("speech");
  if (ablate_text) a.push_back("text");
  if (ablate_cmam) a.push_back("cmam");
  if (ablate_aur) a.push_back("aur");
  return a;
}

// [SECTION] the tensor table

namespace {
struct TableBuilder {
  std::vector<ParamSpec> rows;
  size_t offset = 0;
  void add(std::string name, Shape shape, std::string hint) {
    ParamSpec p{std::move(name), std::move(shape), std::move(hint), offset};
    offset += static_cast<size_t>(numel(p.shape));
    rows.push_back(std::move(p));
  }
  void attention(const std::string& pre, int64_t d) {
    add(pre + ".in_proj_weight", {3 * d, d}, "(3*d_model, d_model)");
    add(pre + ".in_proj_bias", {3 * d}, "(3*d_model)");
    add(pre + ".out_proj.weight", {d, d}, "(d_model, d_model)");
    add(pre + ".out_proj.bias", {d}, "(d_model)");
  }
  void ffn_norms(const std::string& pre, int64_t d, int64_t ff, int norms) {
    add(pre + ".linear1.weight", {ff, d}, "(d_ff, d_model)");
    add(pre + ".linear1.bias", {ff}, "(d_ff)");
    add(pre + ".linear2.weight", {d, ff}, "(d_model, d_ff)");
    add(pre + ".linear2.bias", {d}, "(d_model)");
    for (int n = 1; n <= norms; ++n) {
      add(pre + ".norm" + std::to_string(n) + ".weight", {d}, "(d_model)");
      add(pre + ".norm" + std::to_string(n) + ".bias", {d}, "(d_model)");
    }
  }
  void decoder_layer(const std::string& pre, int64_t d, int64_t ff) {
    attention(pre + ".self_attn", d);
    attention(pre + ".multihead_attn", d);
    ffn_norms(pre, d, ff, 3);
  }
};
}  // namespace

std::vector<ParamSpec> param_table(const ModelConfig& c) {
  TableBuilder t;
  const int64_t d = c.d_model, ff = c.d_ff, F = kF0Filters, A = kAurFilters, V = c.bins;
  for (int i = 0; i < 3; ++i) {
    const std::string p = "f0_encoder.conv." + std::to_string(i);
    t.add(p + ".weight", {F, i == 0 ? 1 : F, 3}, i == 0 ? "(64, 1, 3)" : "(64, 64, 3)");
    t.add(p + ".bias", {F}, "(64)");
  }
  t.add("f0_encoder.proj.weight", {d, F}, "(d_model, 64)");
  t.add("f0_encoder.proj.bias", {d}, "(d_model)");
  t.add("text_proj.weight", {d, c.text_dim}, "(d_model, text_dim)");
  t.add("text_proj.bias", {d}, "(d_model)");
  for (int i = 0; i < c.enc_layers; ++i) {
    const std::string p = "encoder.layers." + std::to_string(i);
    t.attention(p + ".self_attn", d);
    t.ffn_norms(p, d, ff, 2);
  }
  for (int i = 0; i < (c.ablate_cmam ? 0 : c.cmam_layers); ++i)
    t.decoder_layer("cmam.layers." + std::to_string(i), d, ff);
  if (c.frame_decoder()) {  // frame_decoder.hpp: no channel decoders, no AU/R decoder
    const int64_t H = c.frame_channels, K = c.frame_kernel;
    for (int i = 0; i < c.frame_layers; ++i) {
      const std::string p = "frame_decoder.conv." + std::to_string(i);
      t.add(p + ".weight", {H, i == 0 ? frame_dims(c).din() : H, K},
            i == 0 ? "(frame_channels, frame_words*d_model + frame_text*text_dim + 7 [+ 4 with frame_prosody] "
                     "[+ 9*frame_words with word_prior], frame_kernel)"
                   : "(frame_channels, frame_channels, frame_kernel)");
      t.add(p + ".bias", {H}, "(frame_channels)");
    }
    for (int ch = 0; ch < kNumChannels; ++ch) {
      t.add("frame_decoder.heads." + std::to_string(ch) + ".weight", {V, H}, "(bins, frame_channels)");
      t.add("frame_decoder.heads." + std::to_string(ch) + ".bias", {V}, "(bins)");
    }
    if (c.word_prior()) {
      t.add("word_prior.weight", {kNumChannels, c.text_dim}, "(9, text_dim)");
      t.add("word_prior.bias", {kNumChannels}, "(9)");
      if (c.word_prior_vocab > 0)
        t.add("word_prior.vocab", {c.word_prior_vocab, c.text_dim}, "(word_prior_vocab, text_dim)");
    }
    return t.rows;
  }
  for (int ch = 0; ch < kNumChannels; ++ch) {
    const std::string p = "decoders." + std::to_string(ch);
    t.add(p + ".embed.weight", {V + 1, d}, "(bins+1, d_model)");
    for (int i = 0; i < c.dec_layers; ++i) t.decoder_layer(p + ".layers." + std::to_string(i), d, ff);
  }
  for (int i = 0; i < (c.ablate_aur ? 0 : 3); ++i) {
    const std::string p = "aur.conv." + std::to_string(i);
    t.add(p + ".weight", {A, i == 0 ? kNumChannels * d : A, 3},
          i == 0 ? "(64, 9*d_model, 3)" : "(64, 64, 3)");
    t.add(p + ".bias", {A}, "(64)");
  }
  for (int ch = 0; ch < kNumChannels; ++ch) {
    if (c.ablate_aur)
      t.add("aur.heads." + std::to_string(ch) + ".weight", {V, d}, "(bins, d_model) (ablate aur)");
    else
      t.add("aur.heads." + std::to_string(ch) + ".weight", {V, A}, "(bins, 64)");
    t.add("aur.heads." + std::to_string(ch) + ".bias", {V}, "(bins)");
  }
  return t.rows;
}

size_t param_count(const ModelConfig& cfg) {
  const auto t = param_table(cfg);
  return t.back().offset + static_cast<size_t>(numel(t.back().shape));
}

ModelWeights bind_weights(const ModelConfig& c, float* base) {
  std::map<std::string, size_t> off;
  for (const auto& p : param_table(c)) off[p.name] = p.offset;
  auto at = [&](const std::string& n) { return base + off.at(n); };
  auto lin = [&](const std::string& p) { return nn::LinearW{at(p + ".weight"), at(p + ".bias")}; };
  auto norm = [&](const std::string& p) { return nn::LayerNormW{at(p + ".weight"), at(p + ".bias")}; };
  auto attn = [&](const std::string& p) {
    return nn::AttentionW{at(p + ".in_proj_weight"), at(p + ".in_proj_bias"), at(p + ".out_proj.weight"),
                          at(p + ".out_proj.bias")};
  };
  auto dec = [&](const std::string& p) {
    return nn::DecoderLayerW{attn(p + ".self_attn"), attn(p + ".multihead_attn"), lin(p + ".linear1"),
                             lin(p + ".linear2"),    norm(p + ".norm1"),          norm(p + ".norm2"),
                             norm(p + ".norm3")};
  };
  ModelWeights w;
  for (int i = 0; i < 3; ++i) w.f0_conv[size_t(i)] = lin("f0_encoder.conv." + std::to_string(i));
  w.f0_proj = lin("f0_encoder.proj");
  w.text_proj = lin("text_proj");
  for (int i = 0; i < c.enc_layers; ++i) {
    const std::string p = "encoder.layers." + std::to_string(i);
    w.encoder.push_back({attn(p + ".self_attn"), lin(p + ".linear1"), lin(p + ".linear2"), norm(p + ".norm1"),
                         norm(p + ".norm2")});
  }
  for (int i = 0; i < (c.ablate_cmam ? 0 : c.cmam_layers); ++i)
    w.cmam.push_back(dec("cmam.layers." + std::to_string(i)));
  if (c.frame_decoder()) {
    for (int i = 0; i < c.frame_layers; ++i) w.frame.conv.push_back(lin("frame_decoder.conv." + std::to_string(i)));
    for (int ch = 0; ch < kNumChannels; ++ch)
      w.frame.heads[size_t(ch)] = lin("frame_decoder.heads." + std::to_string(ch));
    if (c.word_prior()) w.frame.prior = lin("word_prior");
    if (c.word_prior_vocab > 0) w.frame.vocab = at("word_prior.vocab"), w.frame.vocab_rows = c.word_prior_vocab;
    return w;
  }
  for (int ch = 0; ch < kNumChannels; ++ch) {
    const std::string p = "decoders." + std::to_string(ch);
    auto& D = w.decoders[size_t(ch)];
    D.embed = at(p + ".embed.weight");
    for (int i = 0; i < c.dec_layers; ++i) D.layers.push_back(dec(p + ".layers." + std::to_string(i)));
  }
  if (!c.ablate_aur)
    for (int i = 0; i < 3; ++i) w.aur_conv[size_t(i)] = lin("aur.conv." + std::to_string(i));
  for (int ch = 0; ch < kNumChannels; ++ch) w.aur_heads[size_t(ch)] = lin("aur.heads." + std::to_string(ch));
  return w;
}

// [SECTION] the model

Model::Model(ModelConfig cfg) : cfg_(std::move(cfg)), params_(param_count(cfg_), 0.0f) {
  w_ = bind_weights(cfg_, params_.data());
}

Model Model::from_safetensors(const SafeTensors& st) {
  const auto& path = st.path();
  auto it = st.metadata().find("config");
  if (it == st.metadata().end())
    throw FileError(path, "not an upperface checkpoint: no __metadata__.config (MODEL.md's config JSON)");
  const nlohmann::json j = parse_json(it->second, path, "__metadata__.config is not valid JSON");
  ModelConfig cfg;
  try {
    cfg = with_json_errors(path, [&] { return ModelConfig::from_json(j); });
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(path, e.what());
  }
  const auto table = param_table(cfg);
  std::set<std::string> expected;
  for (const auto& p : table) expected.insert(p.name);
  for (const auto& t : st.tensors())
    if (!expected.count(t.name))
      throw FileError(path,
                      "unexpected tensor " + t.name + " " + shape_str(t.shape) +
                          " (not in the model for this config: check enc_layers/cmam_layers/dec_layers)");
  // Every tensor the config implies is checked against the file's tensor table before the
  // parameters are allocated, so a small file with a large config is refused without cost.
  for (const auto& p : table) {
    const TensorInfo* t = st.find(p.name);
    if (!t)
      throw FileError(path, "missing tensor " + p.name + ", expected " + shape_str(p.shape) + " " + p.hint);
    if (t->shape != p.shape)
      throw FileError(
          path, p.name + ": got " + shape_str(t->shape) + ", expected " + shape_str(p.shape) + " " + p.hint);
    if (t->dtype == DType::I64) throw FileError(path, p.name + ": dtype I64, expected F32, F16 or BF16");
  }
  Model m(std::move(cfg));
  for (const auto& p : table) st.read_floats(*st.find(p.name), m.params_.data() + p.offset);
  for (size_t i = 0; i < m.params_.size(); ++i)
    if (!std::isfinite(m.params_[i]))
      for (const auto& p : table)
        if (i >= p.offset && i < p.offset + size_t(numel(p.shape)))
          throw FileError(path, p.name + ": non-finite value at element " + std::to_string(i - p.offset));
  std::map<std::string, DType> stored;
  for (const auto& p : table) stored[p.name] = st.find(p.name)->dtype;
  m.pack_for_decoding(stored);
  return m;
}

void Model::pack_for_decoding(const std::map<std::string, DType>& stored) {
  pack_.reset();
  pack_dtype_ = "F32";
  if (cfg_.frame_decoder()) return;  // no step-by-step decoding
  std::set<std::string> types;
  auto type_of = [&](const std::string& name) {
    const auto it = stored.find(name);
    const DType t = it == stored.end() ? DType::F32 : it->second;
    const nn::WeightType wt = t == DType::F16    ? nn::WeightType::f16
                              : t == DType::BF16 ? nn::WeightType::bf16
                                                 : nn::WeightType::f32;
    types.insert(nn::weight_type_name(wt));
    return wt;
  };
  pack_ = std::make_shared<const DecodePack>(make_decode_pack(cfg_, w_, type_of));
  pack_dtype_ = types.size() == 1 ? *types.begin() : types.empty() ? "F32" : "mixed";
}

Model Model::load(const std::filesystem::path& path) { return from_safetensors(SafeTensors::read(path)); }

void Model::save(const std::filesystem::path& path, DType dtype) const {
  SafeTensorsWriter w;
  w.set_metadata("config", cfg_.to_json().dump());
  for (const auto& p : param_table(cfg_)) w.add(p.name, p.shape, params_.data() + p.offset, dtype);
  w.write(path);
}

Model Model::random(const ModelConfig& cfg, uint64_t seed) {
  Model m(cfg);
  std::mt19937_64 rng(seed);
  const auto table = param_table(cfg);
  for (const auto& p : table) {
    float* x = m.params_.data() + p.offset;
    const size_t n = size_t(numel(p.shape));
    const std::string& nm = p.name;
    auto ends = [&](const char* s) {
      const std::string suf(s);
      return nm.size() >= suf.size() && nm.compare(nm.size() - suf.size(), suf.size(), suf) == 0;
    };
    if (nm.find(".norm") != std::string::npos) {
      std::fill(x, x + n, ends(".weight") ? 1.0f : 0.0f);
    } else if (ends("embed.weight")) {
      std::normal_distribution<float> nd(0.0f, 1.0f);
      for (size_t i = 0; i < n; ++i) x[i] = nd(rng);
    } else if (ends("in_proj_bias") || ends("out_proj.bias")) {
      std::fill(x, x + n, 0.0f);
    } else {
      // fan_in = product of a weight's dimensions after the first (bias: its weight's).
      const ParamSpec* wspec = &p;
      int64_t fan_in = 1;
      if (p.shape.size() == 1) {
        for (const auto& q : table)
          if (q.name == nm.substr(0, nm.size() - 4) + "weight") wspec = &q;
      }
      for (size_t k = 1; k < wspec->shape.size(); ++k) fan_in *= wspec->shape[k];
      const float a = ends("in_proj_weight") ? std::sqrt(6.0f / float(wspec->shape[0] / 3 + wspec->shape[1]))
                                             : 1.0f / std::sqrt(float(std::max<int64_t>(fan_in, 1)));
      std::uniform_real_distribution<float> ud(-a, a);
      for (size_t i = 0; i < n; ++i) x[i] = ud(rng);
    }
  }
  m.pack_for_decoding({});
  return m;
}

void check_embeddings(const ModelConfig& cfg, const WordEmbeddings& emb, const std::string& model_name) {
  if (!cfg.text_embedding.empty() && emb.name() != cfg.text_embedding)
    throw Error(model_name + " was trained with word embeddings \"" + cfg.text_embedding + "\", not \"" +
                emb.name() + "\": pass the matching embedding source");
  if (emb.dim() != cfg.text_dim)
    throw Error(model_name + " expects text_dim " + std::to_string(cfg.text_dim) +
                " word embeddings, but \"" + emb.name() + "\" gives " + std::to_string(emb.dim()));
}

void Model::check_embeddings(const WordEmbeddings& emb, const std::string& model_name) const {
  upperface::check_embeddings(cfg_, emb, model_name);
}

void IpuInputs::check(const ModelConfig& cfg) const {
  const long W = word_pos.size();
  auto bad = [](const std::string& s) { throw Error("IPU inputs: " + s); };
  if (W < 1) bad("no words");
  if (word_mask.size() != W)
    bad("word_mask has " + std::to_string(word_mask.size()) + " rows, expected " + std::to_string(W));
  if (f0.rows() != W || f0.cols() != cfg.f0_frames_per_word)
    bad("f0 is [" + std::to_string(f0.rows()) + "," + std::to_string(f0.cols()) + "], expected [" +
        std::to_string(W) + "," + std::to_string(cfg.f0_frames_per_word) + "] (words, f0_frames_per_word)");
  if (f0_mask.rows() != W || f0_mask.cols() != cfg.f0_frames_per_word) bad("f0_mask shape differs from f0's");
  if (text.rows() != W || text.cols() != cfg.text_dim)
    bad("text is [" + std::to_string(text.rows()) + "," + std::to_string(text.cols()) + "], expected [" +
        std::to_string(W) + "," + std::to_string(cfg.text_dim) + "] (words, text_dim)");
  if (frames < 1) bad("no output frames");
  if (!(word_mask.array() > 0.5f).any()) bad("every word is padding");
  if (!f0.allFinite() || !text.allFinite() || !word_pos.allFinite()) bad("non-finite values");
}

}  // namespace upperface
