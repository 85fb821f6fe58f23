// Min/max envelopes of long series for drawing them a pixel column at a time.
//
//   MinMaxEnvelope env(samples.data(), samples.size());   // keeps a view: samples must outlive it
//   MinMax r = env.range(i0, i1);                          // min and max of samples[i0, i1)
//   std::vector<MinMax> cols = env.columns(first, per_column, 1180);
//
// A multi-resolution summary (min and max over aligned blocks of 2^k samples, k >= 5, each level
// half the one below) answers any range in O(log n) block reads plus at most 62 samples at its two
// ends, so a 30-minute recording (28.8 million samples at 16 kHz) is never scanned per frame.
// The summary takes about n / 8 floats. NaN marks a missing sample (an unvoiced F0 frame): it is
// ignored, and a range of missing samples only is empty().
#pragma once
#include <cstddef>
#include <limits>
#include <vector>

namespace upperface {

struct MinMax {
  float min = std::numeric_limits<float>::infinity();
  float max = -std::numeric_limits<float>::infinity();
  bool empty() const { return min > max; }
  void add(float v) {
    if (v < min) min = v;  // NaN compares false: ignored
    if (v > max) max = v;
  }
  void add(const MinMax& o) {
    if (o.min < min) min = o.min;
    if (o.max > max) max = o.max;
  }
};

class MinMaxEnvelope {
 public:
  static constexpr int kBaseLevel = 5;  // the finest stored blocks: 32 samples

  MinMaxEnvelope() = default;
  // values[i * stride] for i in [0, n): a view, not a copy (values must outlive the envelope and
  // stay unchanged; build a new envelope after a change).
  MinMaxEnvelope(const float* values, size_t n, size_t stride = 1);

  size_t size() const { return n_; }
  // Min and max of the samples i0 <= i < i1 (clamped to [0, size())); empty when none is present.
  MinMax range(long i0, long i1) const;
  MinMax all() const { return range(0, long(n_)); }
  // One MinMax per pixel column c in [0, columns): the samples from floor(first + c * per_column)
  // through floor(first + (c + 1) * per_column), both included (neighbouring columns share the
  // sample at their boundary, so that what they draw joins up), clamped to the series.
  // per_column > 0.
  std::vector<MinMax> columns(double first, double per_column, int columns) const;

 private:
  float at(size_t i) const { return values_[i * stride_]; }
  const float* values_ = nullptr;
  size_t n_ = 0, stride_ = 1;
  std::vector<std::vector<MinMax>> levels_;  // levels_[l][j]: blocks of 2^(kBaseLevel + l) samples
};

}  // namespace upperface
