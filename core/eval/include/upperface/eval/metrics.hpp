// Objective metrics of generated curves against ground truth (MODEL.md, "Evaluation"): RMSE,
// Pearson correlation, the authors' AHR / NAHR ratios and precision / recall / F1 of activation.
//
//   upperface::metrics::Accumulator a;                  // one channel, pooled over IPUs
//   for (auto& ipu : ipus) a.add(ipu.pred, ipu.gt, 0.5); // raw units (AU 0..5, radians)
//   auto m = upperface::metrics::finish(a, 5.0);        // 5.0: raw units per normalised unit
//   // m.rmse_norm, m.rmse_raw, m.pcc, m.ahr, m.nahr, m.precision, m.recall, m.f1
//
// The accumulator keeps sufficient statistics (sums), so per-IPU accumulators can be added up
// in any subset: that is how the bootstrap over IPUs recomputes pooled metrics.
// Undefined values are NaN, never 0: PCC of a constant series, AHR without an active ground-truth
// frame, NAHR without an inactive one, precision without a predicted activation, recall without
// a true one, F1 when neither prediction nor truth is ever active, everything on zero frames.
#pragma once
#include <span>
#include <vector>

namespace upperface::metrics {

struct Options {
  double au_threshold = 0.5;  // AU intensity (0..5 scale) above which an AU is active
  int median_kernel = 7;      // the authors' filter width, in frames (odd); 1 = off
};

// Running median of odd width `kernel` over one IPU, with the window zero-padded at both ends
// exactly as scipy.signal.medfilt does (the first/last kernel/2 outputs see zeros). kernel 1
// returns x. Throws Error for an even or non-positive kernel.
std::vector<double> median_filter(std::span<const double> x, int kernel);

// Sufficient statistics of one channel: x = prediction, y = ground truth, both in raw units.
struct Accumulator {
  long n = 0;
  double sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0, sse = 0;
  // Activation (meaningful for AUs): value > threshold is active.
  double sum_pred_active = 0, sum_gt_active = 0;  // sum of the values of active frames
  long pred_inactive = 0, gt_inactive = 0;        // frames with value <= threshold
  long tp = 0, fp = 0, fn = 0, tn = 0;            // predicted vs true activation

  // Adds frames pairwise (same length; Error otherwise). Values must be finite.
  void add(std::span<const double> pred, std::span<const double> gt, double threshold);
  Accumulator& operator+=(const Accumulator& o);
};

struct ChannelMetrics {
  long frames = 0;
  double rmse_raw = 0;   // raw units (AU intensity, radians)
  double rmse_norm = 0;  // rmse_raw / raw_per_norm: the normalised [0,1] scale of Table I
  double pcc = 0;        // Pearson correlation over all frames pooled
  // Activation; NaN for rotations (finish(..., activation = false)).
  double ahr = 0;   // 100 * sum(pred | pred > thr) / sum(gt | gt > thr)
  double nahr = 0;  // 100 * #(pred <= thr) / #(gt <= thr)
  double precision = 0, recall = 0, f1 = 0;
};

// raw_per_norm: raw units per normalised unit (au_max for AUs, 2 * rot_range_rad for rotations).
ChannelMetrics finish(const Accumulator& a, double raw_per_norm, bool activation);

// Convenience for one pair of series.
ChannelMetrics compute(std::span<const double> pred, std::span<const double> gt, double threshold,
                       double raw_per_norm, bool activation);

}  // namespace upperface::metrics
