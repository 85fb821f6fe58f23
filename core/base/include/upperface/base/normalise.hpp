// Normalisation to [0,1] and quantisation to tokens, exactly as ../shared/spec/MODEL.md defines them.
//
//   NormParams p;                                        // MODEL.md defaults (config keys)
//   float f = normalise_f0(hz, p);                       // (clip(hz) - 50) / 500
//   p.f0_relative = true, p.f0_ref_hz = 120;             // the f0_relative extension
//   float g = normalise_f0(hz, p);                       // clip((12 log2(clip(hz) / 120) + 12) / 24)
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

// f0_ref of the f0_relative extension for a recording with no voiced frame (MODEL.md, "Extensions").
inline constexpr double kF0RefFallbackHz = 150.0;

// The checkpoint config keys f0_min_hz, f0_max_hz, au_max, rot_range_rad; and which F0 form the
// model reads: absolute (the paper's), or relative to f0_ref_hz (the f0_relative extension; the
// reference belongs to the recording or its speaker, not to the checkpoint).
struct NormParams {
  double f0_min_hz = 50.0;
  double f0_max_hz = 550.0;
  double au_max = 5.0;         // OpenFace intensity scale
  double rot_range_rad = 0.5;  // rotations clip to centre +- rot_range_rad
  bool f0_relative = false;
  double f0_ref_hz = kF0RefFallbackHz;
};

namespace detail {
inline double clip01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }
[[noreturn]] inline void nan_error(const std::string& what) { throw Error(what + " is NaN"); }
}  // namespace detail

// F0 in Hz (already interpolated across unvoiced frames) -> (clip(f0, min, max) - min) / (max - min).
inline double normalise_f0_absolute(double hz, const NormParams& p = {}) {
  if (std::isnan(hz)) detail::nan_error("F0");
  return detail::clip01((hz - p.f0_min_hz) / (p.f0_max_hz - p.f0_min_hz));
}

// F0 in Hz -> semitones from f0_ref_hz, st = 12 log2(clip(f0, min, max) / ref), normalised as
// clip((st + 12) / 24, 0, 1): one octave either side of the reference. Clipping in Hz comes first,
// as in the absolute form. Throws Error on NaN or a reference that is not a positive number.
inline double normalise_f0_relative(double hz, double f0_ref_hz, const NormParams& p = {}) {
  if (std::isnan(hz)) detail::nan_error("F0");
  if (!(f0_ref_hz > 0.0) || std::isinf(f0_ref_hz))
    throw Error("F0 reference " + std::to_string(f0_ref_hz) + " Hz is not a positive number");
  const double clipped = std::clamp(hz, p.f0_min_hz, p.f0_max_hz);
  const double st = 12.0 * std::log2(clipped / f0_ref_hz);
  return detail::clip01((st + 12.0) / 24.0);
}

// The F0 a model reads, in the form `p` names: every caller that builds model inputs goes through it.
inline double normalise_f0(double hz, const NormParams& p = {}) {
  return p.f0_relative ? normalise_f0_relative(hz, p.f0_ref_hz, p) : normalise_f0_absolute(hz, p);
}

// The absolute form back to Hz: exact inside [f0_min_hz, f0_max_hz], which is all the absolute form
// holds (clipping happened in Hz first), so the relative form can be computed from it later.
inline double denormalise_f0_absolute(double x, const NormParams& p = {}) {
  if (std::isnan(x)) detail::nan_error("normalised F0");
  return p.f0_min_hz + detail::clip01(x) * (p.f0_max_hz - p.f0_min_hz);
}

// The f0_relative reference of a set of raw voiced F0 values (Hz): their median (the mean of the
// two middle values for an even count, as numpy); kF0RefFallbackHz when there is none. Values
// that are not positive (unvoiced frames as 0) are ignored.
inline double f0_reference_hz(std::vector<float> voiced_hz) {
  voiced_hz.erase(std::remove_if(voiced_hz.begin(), voiced_hz.end(), [](float v) { return !(v > 0.f); }),
                  voiced_hz.end());
  if (voiced_hz.empty()) return kF0RefFallbackHz;
  const size_t m = voiced_hz.size() / 2;
  std::nth_element(voiced_hz.begin(), voiced_hz.begin() + long(m), voiced_hz.end());
  double med = voiced_hz[m];
  if (voiced_hz.size() % 2 == 0)
    med = 0.5 * (med + double(*std::max_element(voiced_hz.begin(), voiced_hz.begin() + long(m))));
  return med;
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
