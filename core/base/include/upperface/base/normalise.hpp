// Normalisation to [0,1] and quantisation to tokens, exactly as ../shared/spec/MODEL.md defines them.
//
//   NormParams p;                                        // MODEL.md defaults (config keys)
//   float x = normalise(Channel::RX, r, centre_rx, p);   // clip(r - centre, -0.5, 0.5) + 0.5
//   int k = quantise(x, 64);                             // min(V-1, floor(x * V))
//   double r2 = denormalise(Channel::RX, dequantise(k, 64), centre_rx, p);
//
// NaN is refused (throws upperface::Error naming the quantity), never turned into a token;
// +-infinity clips like any out-of-range value.
#pragma once
#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/types.hpp"

namespace upperface {

// The checkpoint config keys f0_min_hz, f0_max_hz, au_max, rot_range_rad.
struct NormParams {
  double f0_min_hz = 50.0;
  double f0_max_hz = 550.0;
  double au_max = 5.0;         // OpenFace intensity scale
  double rot_range_rad = 0.5;  // rotations clip to centre +- rot_range_rad
};

namespace detail {
inline double clip01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }
[[noreturn]] inline void nan_error(const std::string& what) { throw Error(what + " is NaN"); }
}  // namespace detail

// F0 in Hz (already interpolated across unvoiced frames) -> (clip(f0, min, max) - min) / (max - min).
inline double normalise_f0(double hz, const NormParams& p = {}) {
  if (std::isnan(hz)) detail::nan_error("F0");
  return detail::clip01((hz - p.f0_min_hz) / (p.f0_max_hz - p.f0_min_hz));
}

// Raw channel value -> [0,1]. AU: clip(au / au_max, 0, 1). R: (clip(r - centre, -R, R) + R) / 2R
// with R = rot_range_rad (= clip(r - centre, -0.5, 0.5) + 0.5 at the default). `centre` is
// ignored for AUs.
inline double normalise(Channel c, double raw, double centre = 0.0, const NormParams& p = {}) {
  if (std::isnan(raw)) detail::nan_error(std::string(name(c)) + " value");
  if (is_au(c)) return detail::clip01(raw / p.au_max);
  if (std::isnan(centre)) detail::nan_error(std::string(name(c)) + " centre");
  const double R = p.rot_range_rad;
  return detail::clip01((raw - centre + R) / (2.0 * R));
}

// [0,1] -> raw units (the inverse of normalise inside the clipping range).
inline double denormalise(Channel c, double x, double centre = 0.0, const NormParams& p = {}) {
  if (std::isnan(x)) detail::nan_error(std::string(name(c)) + " normalised value");
  if (is_au(c)) return x * p.au_max;
  return x * 2.0 * p.rot_range_rad - p.rot_range_rad + centre;
}

// [0,1] -> token k = min(V-1, floor(x * V)); x below 0 gives 0, above 1 gives V-1.
inline int quantise(double x, int bins) {
  if (bins < 1) throw Error("quantise: bins must be >= 1, got " + std::to_string(bins));
  if (std::isnan(x)) detail::nan_error("quantise: value");
  if (!(x > 0.0)) return 0;
  const double f = std::floor(x * bins);
  return f >= double(bins - 1) ? bins - 1 : int(f);
}

// Token -> value (k + 0.5) / V. BOS (k == V) and anything outside 0..V-1 is refused.
inline double dequantise(int k, int bins) {
  if (bins < 1) throw Error("dequantise: bins must be >= 1, got " + std::to_string(bins));
  if (k < 0 || k >= bins)
    throw Error("dequantise: token " + std::to_string(k) + " is not a value token (0.." +
                std::to_string(bins - 1) + ")");
  return (double(k) + 0.5) / double(bins);
}

// The `centre` of RX RY RZ over a recording: each channel's median over all frames (the mean of
// the two middle values for an even count, as numpy). Throws Error on empty curves or NaN.
inline std::array<double, 3> rotation_centres(const Curves& c) {
  if (c.frames() == 0) throw Error("rotation centres: no frames");
  std::array<double, 3> out{};
  for (int i = 0; i < 3; ++i) {
    const int ch = index(Channel::RX) + i;
    std::vector<double> v(static_cast<size_t>(c.frames()));
    for (long k = 0; k < c.frames(); ++k) {
      v[size_t(k)] = c.values(k, ch);
      if (std::isnan(v[size_t(k)]))
        detail::nan_error(std::string(name(channel_at(ch))) + " at frame " + std::to_string(k));
    }
    const size_t m = v.size() / 2;
    std::nth_element(v.begin(), v.begin() + long(m), v.end());
    double med = v[m];
    if (v.size() % 2 == 0) med = 0.5 * (med + *std::max_element(v.begin(), v.begin() + long(m)));
    out[size_t(i)] = med;
  }
  return out;
}

}  // namespace upperface
