// Objective metrics: median filter, sufficient statistics and their pooled metrics.
#include "upperface/eval/metrics.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::metrics {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
}

std::vector<double> median_filter(std::span<const double> x, int kernel) {
  if (kernel < 1 || kernel % 2 == 0)
    throw Error("median filter: kernel must be odd and positive, got " + std::to_string(kernel));
  const long n = long(x.size()), h = kernel / 2;
  std::vector<double> out(x.size()), win(static_cast<size_t>(kernel));
  for (long i = 0; i < n; ++i) {
    for (long k = -h; k <= h; ++k) {
      const long j = i + k;
      win[size_t(k + h)] = (j >= 0 && j < n) ? x[size_t(j)] : 0.0;  // zero padding, as scipy's medfilt
    }
    std::nth_element(win.begin(), win.begin() + h, win.end());
    out[size_t(i)] = win[size_t(h)];
  }
  return out;
}

void Accumulator::add(std::span<const double> pred, std::span<const double> gt, double threshold) {
  if (pred.size() != gt.size())
    throw Error("metrics: prediction has " + std::to_string(pred.size()) + " frames, ground truth " +
                std::to_string(gt.size()));
  for (size_t i = 0; i < pred.size(); ++i) {
    const double x = pred[i], y = gt[i];
    if (!std::isfinite(x) || !std::isfinite(y))
      throw Error("metrics: non-finite value at frame " + std::to_string(i));
    ++n;
    sx += x;
    sy += y;
    sxx += x * x;
    syy += y * y;
    sxy += x * y;
    sse += (x - y) * (x - y);
    const bool pa = x > threshold, ga = y > threshold;
    if (pa)
      sum_pred_active += x;
    else
      ++pred_inactive;
    if (ga)
      sum_gt_active += y;
    else
      ++gt_inactive;
    tp += pa && ga;
    fp += pa && !ga;
    fn += !pa && ga;
    tn += !pa && !ga;
  }
}

Accumulator& Accumulator::operator+=(const Accumulator& o) {
  n += o.n;
  sx += o.sx;
  sy += o.sy;
  sxx += o.sxx;
  syy += o.syy;
  sxy += o.sxy;
  sse += o.sse;
  sum_pred_active += o.sum_pred_active;
  sum_gt_active += o.sum_gt_active;
  pred_inactive += o.pred_inactive;
  gt_inactive += o.gt_inactive;
  tp += o.tp;
  fp += o.fp;
  fn += o.fn;
  tn += o.tn;
  return *this;
}

ChannelMetrics finish(const Accumulator& a, double raw_per_norm, bool activation) {
  ChannelMetrics m;
  m.frames = a.n;
  if (a.n == 0) {
    m.rmse_raw = m.rmse_norm = m.pcc = m.ahr = m.nahr = m.precision = m.recall = m.f1 = kNaN;
    return m;
  }
  const double n = double(a.n);
  m.rmse_raw = std::sqrt(a.sse / n);
  m.rmse_norm = m.rmse_raw / raw_per_norm;
  // Centred moments from the sums; a variance at rounding level means a constant series.
  const double mx = a.sx / n, my = a.sy / n;
  const double vx = a.sxx / n - mx * mx, vy = a.syy / n - my * my, cxy = a.sxy / n - mx * my;
  const double eps_x = 1e-12 * std::max(1.0, a.sxx / n), eps_y = 1e-12 * std::max(1.0, a.syy / n);
  m.pcc = (vx <= eps_x || vy <= eps_y) ? kNaN : std::clamp(cxy / std::sqrt(vx * vy), -1.0, 1.0);
  if (!activation) {
    m.ahr = m.nahr = m.precision = m.recall = m.f1 = kNaN;
    return m;
  }
  m.ahr = a.sum_gt_active > 0 ? 100.0 * a.sum_pred_active / a.sum_gt_active : kNaN;
  m.nahr = a.gt_inactive > 0 ? 100.0 * double(a.pred_inactive) / double(a.gt_inactive) : kNaN;
  m.precision = (a.tp + a.fp) > 0 ? double(a.tp) / double(a.tp + a.fp) : kNaN;
  m.recall = (a.tp + a.fn) > 0 ? double(a.tp) / double(a.tp + a.fn) : kNaN;
  const long f1_den = 2 * a.tp + a.fp + a.fn;
  m.f1 = f1_den > 0 ? 2.0 * double(a.tp) / double(f1_den) : kNaN;
  return m;
}

ChannelMetrics compute(std::span<const double> pred, std::span<const double> gt, double threshold,
                       double raw_per_norm, bool activation) {
  Accumulator a;
  a.add(pred, gt, threshold);
  return finish(a, raw_per_norm, activation);
}

}  // namespace upperface::metrics
