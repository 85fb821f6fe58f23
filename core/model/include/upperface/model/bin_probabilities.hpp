// The model's probability over value bins per channel and frame (its uncertainty), and its side file.
//
//   upperface::BinProbabilities p;
//   upperface::Curves c = upperface::predict_curves(predictor, audio, words, emb, {}, {}, &p);
//   upperface::write_bin_probabilities(p, upperface::bin_probabilities_path("a.greedy.csv"));
#pragma once
#include <array>
#include <filesystem>
#include <vector>

#include "upperface/base/channels.hpp"

namespace upperface {

// p is [channels][frames][bins]; bin b of channel c stands for the value
// lo[c] + (b + 0.5) / bins * (hi[c] - lo[c]) in the channel's raw unit (AU intensity, radians).
// Frames no IPU covers (pauses between IPUs, where the face eases to rest) hold zeros.
struct BinProbabilities {
  double fps = 24;
  long frames = 0;
  int bins = 0;
  std::array<float, kNumChannels> lo{}, hi{};
  std::vector<float> p;
  float at(Channel c, long frame, int bin) const { return p[offset(c, frame) + size_t(bin)]; }
  float* row(Channel c, long frame) { return p.data() + offset(c, frame); }
  size_t offset(Channel c, long frame) const {
    return (size_t(index(c)) * size_t(frames) + size_t(frame)) * size_t(bins);
  }
};

// The side file of a prediction's curves CSV: "X.csv" -> "X.probs.safetensors" (same folder).
std::filesystem::path bin_probabilities_path(const std::filesystem::path& curves_csv);

// Safetensors: tensor "probabilities" F16 [channels, frames, bins], tensors "lo" and "hi" F32
// [channels]; metadata format "upperface-bin-probabilities", version "1", fps, channels (names).
// Written to a temporary file, then renamed. Throws Error on an inconsistent value.
void write_bin_probabilities(const BinProbabilities& p, const std::filesystem::path& path);
// Reads and checks the layout (format, channel names, shapes, lo < hi, probabilities in [0, 1]).
// Throws FileError naming the file and what is wrong.
BinProbabilities read_bin_probabilities(const std::filesystem::path& path);

}  // namespace upperface
