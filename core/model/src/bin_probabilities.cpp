// The bin-probability side file of a prediction: safetensors with the [channels, frames, bins] array.
#include "upperface/model/bin_probabilities.hpp"

#include <cmath>
#include <string>

#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"

namespace upperface {

namespace {
constexpr const char* kFormat = "upperface-bin-probabilities";
constexpr long kMaxFrames = 24L * 3600 * 24;  // a day at 24 fps: larger is a corrupt header
constexpr int kMaxBins = 4096;

std::string channel_names() {
  std::string s;
  for (int c = 0; c < kNumChannels; ++c) {
    if (c) s += ',';
    s += name(channel_at(c));
  }
  return s;
}
}  // namespace

std::filesystem::path bin_probabilities_path(const std::filesystem::path& curves_csv) {
  std::filesystem::path p = curves_csv;
  p.replace_extension(".probs.safetensors");
  return p;
}

void write_bin_probabilities(const BinProbabilities& p, const std::filesystem::path& path) {
  if (p.frames < 0 || p.bins <= 0 || p.p.size() != size_t(kNumChannels) * size_t(p.frames) * size_t(p.bins))
    throw Error("bin probabilities: " + std::to_string(p.p.size()) + " values for " +
                std::to_string(kNumChannels) + " channels x " + std::to_string(p.frames) + " frames x " +
                std::to_string(p.bins) + " bins");
  if (!(p.fps > 0)) throw Error("bin probabilities: fps must be > 0");
  SafeTensorsWriter w;
  w.set_metadata("format", kFormat);
  w.set_metadata("version", "1");
  w.set_metadata("fps", std::to_string(p.fps));
  w.set_metadata("channels", channel_names());
  // F16 halves the file (a 30 s prediction at 64 bins: 1.3 MB); a display needs no more precision.
  w.add("probabilities", {kNumChannels, p.frames, p.bins}, p.p.data(), DType::F16);
  w.add("lo", {kNumChannels}, p.lo.data());
  w.add("hi", {kNumChannels}, p.hi.data());
  w.write(path);
}

BinProbabilities read_bin_probabilities(const std::filesystem::path& path) {
  const SafeTensors st = SafeTensors::read(path);
  const auto& meta = st.metadata();
  auto get = [&](const std::string& k) -> std::string {
    auto it = meta.find(k);
    if (it == meta.end()) throw FileError(path, "no '" + k + "' in the metadata: not a bin-probability file");
    return it->second;
  };
  if (get("format") != kFormat)
    throw FileError(path, "metadata format is '" + get("format") + "', expected '" + kFormat + "'");
  if (get("version") != "1")
    throw FileError(path, "unsupported version '" + get("version") + "' (expected 1)");
  if (get("channels") != channel_names())
    throw FileError(path, "channels '" + get("channels") + "', expected '" + channel_names() + "'");
  BinProbabilities p;
  try {
    p.fps = std::stod(get("fps"));
  } catch (const std::invalid_argument&) {
    throw FileError(path, "fps '" + get("fps") + "' is not a number");
  }
  if (!(p.fps > 0 && p.fps <= 1000)) throw FileError(path, "fps " + get("fps") + " is outside (0, 1000]");
  const TensorInfo& t = st.at("probabilities");
  if (t.shape.size() != 3 || t.shape[0] != kNumChannels || t.shape[1] < 0 || t.shape[1] > kMaxFrames ||
      t.shape[2] < 1 || t.shape[2] > kMaxBins)
    throw FileError(path, "probabilities has shape " + shape_str(t.shape) + ", expected [" +
                              std::to_string(kNumChannels) + ", frames, bins] with bins in 1.." +
                              std::to_string(kMaxBins));
  p.frames = long(t.shape[1]);
  p.bins = int(t.shape[2]);
  p.p = st.floats("probabilities");
  for (const char* n : {"lo", "hi"}) {
    const TensorInfo& b = st.at(n);
    if (b.shape != Shape{kNumChannels})
      throw FileError(path, std::string(n) + " has shape " + shape_str(b.shape) + ", expected [" +
                                std::to_string(kNumChannels) + "]");
    const std::vector<float> v = st.floats(n);
    std::copy(v.begin(), v.end(), (n[0] == 'l' ? p.lo : p.hi).begin());
  }
  for (int c = 0; c < kNumChannels; ++c)
    if (!(p.lo[size_t(c)] < p.hi[size_t(c)]))
      throw FileError(path, "channel " + std::string(name(channel_at(c))) + ": lo " +
                                std::to_string(p.lo[size_t(c)]) + " is not below hi " +
                                std::to_string(p.hi[size_t(c)]));
  for (size_t i = 0; i < p.p.size(); ++i)
    if (!(p.p[i] >= 0.0f && p.p[i] <= 1.001f))  // F16 rounding may exceed 1 slightly
      throw FileError(path, "probability " + std::to_string(p.p[i]) + " at index " + std::to_string(i) +
                                " is outside [0, 1]");
  return p;
}

}  // namespace upperface
