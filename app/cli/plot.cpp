// Bar and line charts drawn with OpenCV primitives (see plot.hpp).
#include "plot.hpp"

#include <algorithm>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

namespace upperface::cli::plot {

namespace {

const cv::Scalar kBlack(30, 30, 30), kGrid(225, 225, 225), kAxis(90, 90, 90), kWhite(255, 255, 255);
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;

cv::Size text_size(const std::string& s, double scale, int thick) {
  int base = 0;
  return cv::getTextSize(s, kFont, scale, thick, &base);
}

// align: 0 left, 1 centre, 2 right; y is the text baseline.
void text(cv::Mat& img, const std::string& s, cv::Point at, double scale, int thick, int align = 0,
          cv::Scalar colour = kBlack) {
  const auto sz = text_size(s, scale, thick);
  const int x = align == 0 ? at.x : (align == 1 ? at.x - sz.width / 2 : at.x - sz.width);
  cv::putText(img, s, {x, at.y}, kFont, scale, colour, thick, cv::LINE_AA);
}

// Text rotated 90 degrees counter-clockwise, centred on `centre`.
void vertical_text(cv::Mat& img, const std::string& s, cv::Point centre, double scale, int thick) {
  const auto sz = text_size(s, scale, thick);
  cv::Mat tile(sz.height + 12, sz.width + 8, img.type(), kWhite);
  cv::putText(tile, s, {4, sz.height + 4}, kFont, scale, kBlack, thick, cv::LINE_AA);
  cv::Mat rot;
  cv::rotate(tile, rot, cv::ROTATE_90_COUNTERCLOCKWISE);
  const int x = std::clamp(centre.x - rot.cols / 2, 0, std::max(0, img.cols - rot.cols));
  const int y = std::clamp(centre.y - rot.rows / 2, 0, std::max(0, img.rows - rot.rows));
  if (rot.cols <= img.cols && rot.rows <= img.rows) rot.copyTo(img(cv::Rect(x, y, rot.cols, rot.rows)));
}

std::string tick_label(double v, double step) {
  char buf[32];
  const int decimals = step >= 1 ? 0 : (step >= 0.1 ? 1 : (step >= 0.01 ? 2 : 3));
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// A "nice" tick step (1, 2 or 5 times a power of ten) giving about `target` ticks.
double nice_step(double range, int target) {
  if (!(range > 0)) return 1;
  const double raw = range / target, mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / mag;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * mag;
}

struct Axis {
  double lo, hi, step;
};

Axis make_axis(double lo, double hi, double step, bool fixed_lo, bool fixed_hi) {
  if (!std::isfinite(lo) || !std::isfinite(hi)) lo = 0, hi = 1;
  if (hi <= lo) hi = lo + 1;
  if (!(step > 0)) step = nice_step(hi - lo, 6);
  if (!fixed_lo) lo = std::floor(lo / step) * step;
  if (!fixed_hi) hi = std::ceil(hi / step) * step;
  return {lo, hi, step};
}

// Legend as a row of swatches centred at `y`; returns the height used.
void legend(cv::Mat& img, const std::vector<std::string>& names, int y, bool lines) {
  const double scale = 0.6;
  int total = 0;
  for (const auto& n : names) total += 26 + text_size(n, scale, 1).width + 24;
  int x = std::max(10, (img.cols - total) / 2);
  for (size_t i = 0; i < names.size(); ++i) {
    const cv::Scalar c = series_colour(i);
    if (lines) {
      cv::line(img, {x, y - 6}, {x + 20, y - 6}, c, 3, cv::LINE_AA);
      cv::circle(img, {x + 10, y - 6}, 4, c, cv::FILLED, cv::LINE_AA);
    } else {
      cv::rectangle(img, cv::Rect(x, y - 14, 18, 16), c, cv::FILLED);
      cv::rectangle(img, cv::Rect(x, y - 14, 18, 16), kAxis, 1);
    }
    text(img, names[i], {x + 26, y}, scale, 1);
    x += 26 + text_size(names[i], scale, 1).width + 24;
  }
}

void frame(cv::Mat& img, const cv::Rect& area, const Axis& y, bool grid) {
  for (double v = y.lo; v <= y.hi + y.step * 1e-6; v += y.step) {
    const int py = area.y + area.height - int(std::lround((v - y.lo) / (y.hi - y.lo) * area.height));
    if (grid) cv::line(img, {area.x, py}, {area.x + area.width, py}, kGrid, 1);
    cv::line(img, {area.x - 5, py}, {area.x, py}, kAxis, 1);
    text(img, tick_label(v, y.step), {area.x - 9, py + 6}, 0.55, 1, 2);
  }
  cv::line(img, {area.x, area.y}, {area.x, area.y + area.height}, kAxis, 1);
  cv::line(img, {area.x, area.y + area.height}, {area.x + area.width, area.y + area.height}, kAxis, 1);
}

}  // namespace

cv::Scalar series_colour(size_t i) {
  static const cv::Scalar palette[] = {
      {178, 114, 0},    // blue #0072B2
      {0, 159, 230},    // orange #E69F00
      {115, 158, 0},    // bluish green #009E73
      {0, 94, 213},     // vermillion #D55E00
      {233, 180, 86},   // sky blue #56B4E9
      {167, 121, 204},  // reddish purple #CC79A7
      {66, 228, 240},   // yellow #F0E442
      {120, 120, 120},  // grey
  };
  return palette[i % (sizeof palette / sizeof palette[0])];
}

cv::Mat render(const BarChart& c) {
  if (c.groups.empty() || c.series.empty()) throw Error("bar chart: no groups or no series");
  if (c.width < 200 || c.height < 150 || c.width > 8000 || c.height > 8000)
    throw Error("bar chart: bad size");
  double lo = INFINITY, hi = -INFINITY;
  for (const auto& s : c.series) {
    if (s.value.size() != c.groups.size())
      throw Error("bar chart: series '" + s.name + "' has the wrong length");
    if ((!s.lo.empty() && s.lo.size() != s.value.size()) || (!s.hi.empty() && s.hi.size() != s.value.size()))
      throw Error("bar chart: series '" + s.name + "' has intervals of the wrong length");
    for (size_t g = 0; g < s.value.size(); ++g) {
      if (std::isfinite(s.value[g])) lo = std::min(lo, s.value[g]), hi = std::max(hi, s.value[g]);
      if (!s.hi.empty() && std::isfinite(s.hi[g])) hi = std::max(hi, s.hi[g]);
      if (!s.lo.empty() && std::isfinite(s.lo[g])) lo = std::min(lo, s.lo[g]);
    }
  }
  lo = std::min(lo, 0.0);
  const Axis y = make_axis(std::isnan(c.y_min) ? lo : c.y_min, std::isnan(c.y_max) ? hi : c.y_max, c.y_step,
                           !std::isnan(c.y_min), !std::isnan(c.y_max));
  cv::Mat img(c.height, c.width, CV_8UC3, kWhite);
  const int top = c.title.empty() ? 56 : 88, bottom = c.note.empty() ? 50 : 74;
  const cv::Rect area(86, top, c.width - 86 - 24, c.height - top - bottom);
  if (!c.title.empty()) text(img, c.title, {c.width / 2, 34}, 0.85, 2, 1);
  std::vector<std::string> names;
  for (const auto& s : c.series) names.push_back(s.name);
  legend(img, names, top - 20, false);
  frame(img, area, y, true);
  if (!c.y_label.empty()) vertical_text(img, c.y_label, {22, area.y + area.height / 2}, 0.6, 1);
  auto py = [&](double v) {
    v = std::clamp(v, y.lo, y.hi);
    return area.y + area.height - int(std::lround((v - y.lo) / (y.hi - y.lo) * area.height));
  };
  const double gw = double(area.width) / double(c.groups.size());
  const double bw = gw * 0.78 / double(c.series.size());
  for (size_t g = 0; g < c.groups.size(); ++g) {
    const double gx = area.x + g * gw + gw * 0.11;
    for (size_t s = 0; s < c.series.size(); ++s) {
      const double v = c.series[s].value[g];
      if (!std::isfinite(v)) continue;
      const int x0 = int(std::lround(gx + s * bw)), x1 = int(std::lround(gx + (s + 1) * bw)) - 2;
      const int base = py(y.lo), top_y = py(v);
      cv::rectangle(img, cv::Point(x0, std::min(base, top_y)), cv::Point(x1, std::max(base, top_y)),
                    series_colour(s), cv::FILLED);
      cv::rectangle(img, cv::Point(x0, std::min(base, top_y)), cv::Point(x1, std::max(base, top_y)), kAxis,
                    1);
      const auto& L = c.series[s].lo;
      const auto& H = c.series[s].hi;
      if (!L.empty() && !H.empty() && std::isfinite(L[g]) && std::isfinite(H[g])) {
        const int cx = (x0 + x1) / 2, cap = std::max(3, int((x1 - x0) * 0.22));
        const int ylo = py(L[g]), yhi = py(H[g]);
        cv::line(img, {cx, ylo}, {cx, yhi}, kBlack, 2, cv::LINE_AA);
        cv::line(img, {cx - cap, ylo}, {cx + cap, ylo}, kBlack, 2, cv::LINE_AA);
        cv::line(img, {cx - cap, yhi}, {cx + cap, yhi}, kBlack, 2, cv::LINE_AA);
      }
    }
    text(img, c.groups[g], {int(area.x + (g + 0.5) * gw), area.y + area.height + 28}, 0.62, 1, 1);
  }
  if (!c.note.empty()) text(img, c.note, {c.width / 2, c.height - 16}, 0.5, 1, 1, kAxis);
  return img;
}

cv::Mat render(const LineChart& c) {
  if (c.series.empty()) throw Error("line chart: no series");
  if (c.width < 200 || c.height < 150 || c.width > 8000 || c.height > 8000)
    throw Error("line chart: bad size");
  double xlo = INFINITY, xhi = -INFINITY, ylo = INFINITY, yhi = -INFINITY;
  for (const auto& s : c.series) {
    if (s.x.size() != s.y.size())
      throw Error("line chart: series '" + s.name + "' has x and y of different lengths");
    if ((!s.lo.empty() && s.lo.size() != s.y.size()) || (!s.hi.empty() && s.hi.size() != s.y.size()))
      throw Error("line chart: series '" + s.name + "' has a band of the wrong length");
    for (size_t i = 0; i < s.x.size(); ++i) {
      if (!std::isfinite(s.x[i]) || !std::isfinite(s.y[i])) continue;
      xlo = std::min(xlo, s.x[i]), xhi = std::max(xhi, s.x[i]);
      ylo = std::min(ylo, s.y[i]), yhi = std::max(yhi, s.y[i]);
      if (!s.lo.empty()) ylo = std::min(ylo, s.lo[i]);
      if (!s.hi.empty()) yhi = std::max(yhi, s.hi[i]);
    }
  }
  const Axis xa =
      make_axis(std::isnan(c.x_min) ? xlo : c.x_min, std::isnan(c.x_max) ? xhi : c.x_max, NAN, true, true);
  const Axis ya = make_axis(std::isnan(c.y_min) ? ylo : c.y_min, std::isnan(c.y_max) ? yhi : c.y_max, NAN,
                            !std::isnan(c.y_min), !std::isnan(c.y_max));
  cv::Mat img(c.height, c.width, CV_8UC3, kWhite);
  const int top = c.title.empty() ? 56 : 88,
            bottom = (c.x_label.empty() ? 44 : 70) + (c.note.empty() ? 0 : 22);
  const cv::Rect area(86, top, c.width - 86 - 30, c.height - top - bottom);
  if (!c.title.empty()) text(img, c.title, {c.width / 2, 34}, 0.85, 2, 1);
  std::vector<std::string> names;
  for (const auto& s : c.series) names.push_back(s.name);
  legend(img, names, top - 20, true);
  frame(img, area, ya, true);
  if (!c.y_label.empty()) vertical_text(img, c.y_label, {22, area.y + area.height / 2}, 0.6, 1);
  auto px = [&](double v) { return area.x + int(std::lround((v - xa.lo) / (xa.hi - xa.lo) * area.width)); };
  auto py = [&](double v) {
    v = std::clamp(v, ya.lo, ya.hi);
    return area.y + area.height - int(std::lround((v - ya.lo) / (ya.hi - ya.lo) * area.height));
  };
  const double xstep = nice_step(xa.hi - xa.lo, 8);
  for (double v = std::ceil(xa.lo / xstep) * xstep; v <= xa.hi + xstep * 1e-6; v += xstep) {
    cv::line(img, {px(v), area.y + area.height}, {px(v), area.y + area.height + 5}, kAxis, 1);
    text(img, tick_label(v, xstep), {px(v), area.y + area.height + 24}, 0.55, 1, 1);
  }
  if (!c.x_label.empty())
    text(img, c.x_label, {area.x + area.width / 2, area.y + area.height + 52}, 0.6, 1, 1);
  for (size_t si = 0; si < c.series.size(); ++si) {
    const auto& s = c.series[si];
    const cv::Scalar col = series_colour(si);
    if (!s.lo.empty() && !s.hi.empty() && s.x.size() >= 2) {
      std::vector<cv::Point> poly;
      for (size_t i = 0; i < s.x.size(); ++i) poly.emplace_back(px(s.x[i]), py(s.hi[i]));
      for (size_t i = s.x.size(); i-- > 0;) poly.emplace_back(px(s.x[i]), py(s.lo[i]));
      cv::Mat overlay = img.clone();
      cv::fillPoly(overlay, std::vector<std::vector<cv::Point>>{poly}, col, cv::LINE_AA);
      cv::addWeighted(overlay, 0.25, img, 0.75, 0, img);
    }
    std::vector<cv::Point> pts;
    for (size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) pts.emplace_back(px(s.x[i]), py(s.y[i]));
    if (pts.size() >= 2) cv::polylines(img, pts, false, col, 2, cv::LINE_AA);
    if (pts.size() <= 60)
      for (const auto& p : pts) cv::circle(img, p, 4, col, cv::FILLED, cv::LINE_AA);
  }
  if (!c.note.empty()) text(img, c.note, {c.width / 2, c.height - 14}, 0.5, 1, 1, kAxis);
  return img;
}

void write_png(const cv::Mat& image, const std::filesystem::path& path) {
  std::vector<uchar> buf;
  if (image.empty() || !cv::imencode(".png", image, buf)) throw FileError(path, "PNG encoding failed");
  write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(buf.data()), buf.size()));
}

}  // namespace upperface::cli::plot
