// OpenFace CSV -> ground-truth curves: flag and fill bad frames, resample by time, centre rotations.
#include "upperface/formats/openface.hpp"

#include <algorithm>
#include <cmath>
#include <set>
#include <vector>

#include "csv_util.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"

namespace upperface {

namespace fs = std::filesystem;
using detail::format_number;

namespace {

// A gap between two tracked frames longer than this is a corrupt timestamp, not a recording
// (OpenFace writes a row for every video frame, tracked or not).
constexpr double kMaxGapS = 10.0;
// The longest recording read: 4 hours (at 24 fps, 346k frames of 9 channels, 12 MB).
constexpr double kMaxDurationS = 4 * 3600.0;

// Linear interpolation of y(t) at `at` over increasing `t`; held at the ends.
double interp(const std::vector<double>& t, const std::vector<double>& y, double at) {
  if (at <= t.front()) return y.front();
  if (at >= t.back()) return y.back();
  size_t j = size_t(std::upper_bound(t.begin(), t.end(), at) - t.begin());  // t[j-1] <= at < t[j]
  double w = (at - t[j - 1]) / (t[j] - t[j - 1]);
  return y[j - 1] + w * (y[j] - y[j - 1]);
}

}  // namespace

OpenFaceData read_openface(const fs::path& path, const OpenFaceOptions& opt) {
  if (!(opt.fps > 0) || opt.fps > 1000)
    throw FileError(path, "output fps must be in (0, 1000], got " + format_number(opt.fps));
  if (!(opt.source_fps >= 0) || opt.source_fps > 100000)
    throw FileError(path, "source fps must be 0 (use timestamps) or in (0, 100000]");
  const std::string text = read_file_bytes(path);
  const detail::CsvTable t = detail::parse_csv(path, text);
  std::array<int, kNumChannels> cols{};
  for (int ch = 0; ch < kNumChannels; ++ch) {
    const auto name_ = info(channel_at(ch)).openface_column;
    cols[size_t(ch)] = t.column(name_);
    if (cols[size_t(ch)] < 0)
      throw FileError(path, "line 1: missing column '" + std::string(name_) +
                                "' (is this an OpenFace CSV with AU intensities?)");
  }
  const int c_ts = t.column("timestamp"), c_frame = t.column("frame"), c_success = t.column("success"),
            c_conf = t.column("confidence"), c_face = t.column("face_id");
  if (c_ts < 0 && opt.source_fps <= 0)
    throw FileError(path, "line 1: missing column 'timestamp' (or give the source frame rate)");
  if (t.rows.empty()) throw FileError(path, "no frames (header only)");
  const size_t n = t.rows.size();
  if (n > 10'000'000) throw FileError(path, "more than 10 million frames");

  auto num = [&](size_t r, int c, std::string_view col) {
    return detail::parse_number(path, t.lines[r], col, t.rows[r][size_t(c)]);
  };
  if (c_face >= 0) {
    std::set<std::string> faces;
    for (size_t r = 0; r < n; ++r) faces.insert(t.rows[r][size_t(c_face)]);
    if (faces.size() > 1)
      throw FileError(path, "several faces (" + std::to_string(faces.size()) +
                                " face_id values): keep the rows of one face first");
  }

  OpenFaceData out;
  out.source_frames = long(n);
  std::vector<double> ts(n);
  std::vector<std::vector<double>> val(kNumChannels, std::vector<double>(n));
  std::vector<uint8_t> good(n, 1);
  for (size_t r = 0; r < n; ++r) {
    if (opt.source_fps > 0) {
      const double f = c_frame >= 0 ? num(r, c_frame, "frame") : double(r + 1);
      ts[r] = (f - 1.0) / opt.source_fps;
    } else {
      ts[r] = num(r, c_ts, "timestamp");
    }
    if (!std::isfinite(ts[r]))
      throw FileError(path, "line " + std::to_string(t.lines[r]) + ": the time of the frame is not finite");
    if (r == 0 && !(ts[r] >= -kMaxGapS && ts[r] <= kMaxGapS))
      throw FileError(path, "line " + std::to_string(t.lines[r]) + ": the first frame is at " +
                                format_number(ts[r]) + " s, more than " + format_number(kMaxGapS) +
                                " s from the start (a corrupt timestamp?)");
    if (r > 0 && ts[r] - ts[r - 1] > kMaxGapS)
      throw FileError(path, "line " + std::to_string(t.lines[r]) + ": time " + format_number(ts[r]) +
                                " s is " + format_number(ts[r] - ts[r - 1]) +
                                " s after the previous frame, more than " + format_number(kMaxGapS) +
                                " s (a corrupt timestamp?)");
    if (ts[r] > kMaxDurationS)
      throw FileError(path, "line " + std::to_string(t.lines[r]) + ": time " + format_number(ts[r]) +
                                " s is beyond the longest recording read (" + format_number(kMaxDurationS) +
                                " s)");
    if (r > 0 && !(ts[r] > ts[r - 1]))
      throw FileError(path, "line " + std::to_string(t.lines[r]) + ": time " + format_number(ts[r]) +
                                " s does not increase (previous " + format_number(ts[r - 1]) +
                                " s); if the timestamps are unusable, give the source frame rate");
    for (int ch = 0; ch < kNumChannels; ++ch) {
      double v = num(r, cols[size_t(ch)], info(channel_at(ch)).openface_column);
      val[size_t(ch)][r] = v;
      if (!std::isfinite(v)) good[r] = 0;
    }
    if (c_success >= 0 && num(r, c_success, "success") == 0) good[r] = 0;
    if (c_conf >= 0 && !(num(r, c_conf, "confidence") >= opt.min_confidence)) good[r] = 0;
  }

  // Fill the flagged frames per channel by linear interpolation in time over the good ones.
  std::vector<double> gt_;
  for (size_t r = 0; r < n; ++r)
    if (good[r]) gt_.push_back(ts[r]);
  out.flagged_frames = long(n - gt_.size());
  if (gt_.empty())
    throw FileError(path, "no frame was tracked successfully (success 1 and confidence >= " +
                              format_number(opt.min_confidence) + ")");
  for (int ch = 0; ch < kNumChannels; ++ch) {
    auto& y = val[size_t(ch)];
    std::vector<double> gy;
    for (size_t r = 0; r < n; ++r)
      if (good[r]) gy.push_back(y[r]);
    for (size_t r = 0; r < n; ++r)
      if (!good[r]) y[r] = interp(gt_, gy, ts[r]);
  }

  // Source rate: the median frame interval.
  if (n >= 2) {
    std::vector<double> d(n - 1);
    for (size_t r = 1; r < n; ++r) d[r - 1] = ts[r] - ts[r - 1];
    std::nth_element(d.begin(), d.begin() + long(d.size() / 2), d.end());
    out.source_fps = 1.0 / d[d.size() / 2];
  } else {
    out.source_fps = opt.source_fps;
  }

  // Resample to frames k / fps covering [0, last time]. When the source is much faster than the
  // output (>= 2x), average the source frames within each output frame's window instead of
  // interpolating, so that fast jitter does not alias.
  // ts.back() <= kMaxDurationS and every gap <= kMaxGapS (checked per row above), so the frame
  // count is bounded by both the duration and the rows.
  const long frames = long(std::floor(std::max(ts.back(), 0.0) * opt.fps + 1e-9)) + 1;
  Curves& c = out.curves;
  c.fps = opt.fps;
  c.synthetic = false;
  c.source = "openface:" + path.filename().string();
  c.values.resize(frames, kNumChannels);
  const bool average = n >= 2 && out.source_fps >= 2.0 * opt.fps;
  const double half = 0.5 / opt.fps;
  for (long k = 0; k < frames; ++k) {
    const double at = double(k) / opt.fps;
    size_t lo = size_t(std::lower_bound(ts.begin(), ts.end(), at - half) - ts.begin());
    size_t hi = size_t(std::lower_bound(ts.begin(), ts.end(), at + half) - ts.begin());
    for (int ch = 0; ch < kNumChannels; ++ch) {
      double v;
      if (average && hi > lo) {
        double s = 0;
        for (size_t r = lo; r < hi; ++r) s += val[size_t(ch)][r];
        v = s / double(hi - lo);
      } else {
        v = interp(ts, val[size_t(ch)], at);
      }
      c.values(k, ch) = float(v);
    }
  }

  if (opt.centre_rotations) {
    out.rotation_centre = rotation_centres(c);
    for (int i = 0; i < 3; ++i)
      c.values.col(index(Channel::RX) + i).array() -= float(out.rotation_centre[size_t(i)]);
  }
  return out;
}

}  // namespace upperface
