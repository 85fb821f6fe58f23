// The data types every layer shares: audio, F0 tracks, word tiers, IPUs and channel curves.
// Times are seconds as double; frames are integers with an explicit rate.
#pragma once
#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"

namespace upperface {

// Mono audio, samples in [-1, 1].
struct Audio {
  int sample_rate = 0;
  std::vector<float> samples;
  double duration_s() const { return sample_rate > 0 ? double(samples.size()) / sample_rate : 0.0; }
};

// F0 per frame; frame i is centred at t = i * hop_s. f0_hz is 0 where unvoiced (raw form).
struct F0Track {
  double hop_s = 0.005;
  std::vector<float> f0_hz;
  std::vector<uint8_t> voiced;  // 1 where voiced
  size_t size() const { return f0_hz.size(); }
  double time_s(size_t i) const { return double(i) * hop_s; }
};

// One labelled interval of a tier (a point has start_s == end_s).
struct Interval {
  double start_s = 0, end_s = 0;
  std::string label;
  double duration_s() const { return end_s - start_s; }
};

struct Tier {
  std::string name;
  bool is_point = false;  // PointTier (TextTier) rather than IntervalTier
  std::vector<Interval> items;
};

struct TextGrid {
  double xmin = 0, xmax = 0;
  std::vector<Tier> tiers;
};

// The silence-free word sequence used by the model: "," marks a short internal pause.
inline constexpr const char* kPauseWord = ",";

// An inter-pausal unit: words between silences longer than the IPU threshold.
struct Ipu {
  double start_s = 0, end_s = 0;
  std::vector<Interval> words;  // absolute times; includes "," pause words
  double duration_s() const { return end_s - start_s; }
};

// Nine channel curves in raw units (AU intensity 0..5, rotations in radians), one row per frame;
// frame k is at t = k / fps. `synthetic` marks rule-generated ground truth.
struct Curves {
  double fps = 24.0;
  Eigen::Matrix<float, Eigen::Dynamic, kNumChannels, Eigen::RowMajor> values;
  bool synthetic = false;
  std::string source;  // free text: "openface", "model:<name>", "synthetic:<generator>"
  long frames() const { return long(values.rows()); }
  double duration_s() const { return fps > 0 ? double(values.rows()) / fps : 0.0; }
  float at(long frame, Channel c) const { return values(frame, index(c)); }
};

}  // namespace upperface
