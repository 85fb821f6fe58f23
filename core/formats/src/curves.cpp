// Curves CSV read/write (OpenFace column names plus constant fps/synthetic/source columns) and sampling.
#include "upperface/formats/curves.hpp"

#include <cmath>

#include "csv_util.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/csv.hpp"
#include "upperface/base/error.hpp"

namespace upperface {

namespace fs = std::filesystem;
using detail::format_number;

namespace {
constexpr double kMaxFps = 10000.0;
}

std::string curves_csv_text(const Curves& c) {
  if (!(c.fps > 0) || c.fps > kMaxFps)
    throw Error("curves: fps must be in (0, 10000], got " + format_number(c.fps));
  std::string out = "frame,timestamp";
  for (const auto& ci : kChannelTable) {
    out += ',';
    out += ci.openface_column;
  }
  out += ",fps,synthetic,source\n";
  std::string tail = ",";  // appended, not chained with +, to dodge a GCC 12 -Wrestrict false positive
  tail += format_number(c.fps);
  tail += c.synthetic ? ",1," : ",0,";
  tail += csv_field(c.source);
  tail += '\n';
  out.reserve(out.size() + size_t(c.frames()) * 120);
  for (long k = 0; k < c.frames(); ++k) {
    out += std::to_string(k + 1);
    out += ',';
    out += format_number(double(k) / c.fps);
    for (int ch = 0; ch < kNumChannels; ++ch) {
      out += ',';
      out += format_number(c.values(k, ch));
    }
    out += tail;
  }
  return out;
}

void write_curves_csv(const Curves& c, const fs::path& path) {
  // A file without frames could not be read back (the reader refuses it), so it is not written.
  if (c.frames() == 0) throw FileError(path, "cannot save curves without frames");
  for (long k = 0; k < c.frames(); ++k)
    for (int ch = 0; ch < kNumChannels; ++ch)
      if (!std::isfinite(c.values(k, ch)))
        throw FileError(path, "cannot save: frame " + std::to_string(k) + " " +
                                  std::string(name(channel_at(ch))) + " is not a finite number");
  write_file_atomic(path, curves_csv_text(c));
}

Curves read_curves_csv(const fs::path& path) {
  const std::string text = read_file_bytes(path);
  const detail::CsvTable t = detail::parse_csv(path, text);
  const int ts_col = t.column("timestamp");
  if (ts_col < 0) throw FileError(path, "line 1: missing column 'timestamp'");
  std::array<int, kNumChannels> cols{};
  for (int ch = 0; ch < kNumChannels; ++ch) {
    const auto col_name = info(channel_at(ch)).openface_column;
    cols[size_t(ch)] = t.column(col_name);
    if (cols[size_t(ch)] < 0) throw FileError(path, "line 1: missing column '" + std::string(col_name) + "'");
  }
  if (t.rows.empty()) throw FileError(path, "no frames (header only)");
  const int fps_col = t.column("fps"), syn_col = t.column("synthetic"), src_col = t.column("source");
  const long n = long(t.rows.size());

  Curves c;
  c.values.resize(n, kNumChannels);
  std::vector<double> ts(static_cast<size_t>(n));
  for (long r = 0; r < n; ++r) {
    const auto& row = t.rows[size_t(r)];
    const long line = t.lines[size_t(r)];
    ts[size_t(r)] = detail::parse_number(path, line, "timestamp", row[size_t(ts_col)]);
    if (!std::isfinite(ts[size_t(r)]))
      throw FileError(path, "line " + std::to_string(line) + ": timestamp is not finite");
    for (int ch = 0; ch < kNumChannels; ++ch) {
      const auto col_name = info(channel_at(ch)).openface_column;
      double v = detail::parse_number(path, line, col_name, row[size_t(cols[size_t(ch)])]);
      if (!std::isfinite(v))
        throw FileError(path, "line " + std::to_string(line) + ", column " + std::string(col_name) +
                                  ": value is not finite");
      c.values(r, ch) = float(v);
    }
  }

  if (fps_col >= 0) {
    c.fps = detail::parse_number(path, t.lines[0], "fps", t.rows[0][size_t(fps_col)]);
    for (long r = 1; r < n; ++r)
      if (t.rows[size_t(r)][size_t(fps_col)] != t.rows[0][size_t(fps_col)])
        throw FileError(path,
                        "line " + std::to_string(t.lines[size_t(r)]) + ": fps differs from the first row's");
  } else {
    if (n < 2) throw FileError(path, "one frame and no 'fps' column: the frame rate is unknown");
    c.fps = double(n - 1) / (ts[size_t(n - 1)] - ts[0]);
  }
  if (!(c.fps > 0) || c.fps > kMaxFps || !std::isfinite(c.fps))
    throw FileError(path, "frame rate " + format_number(c.fps) + " is not in (0, 10000]");
  // Frame k must sit at k / fps (within a quarter frame): curves have no gaps or jitter.
  for (long r = 0; r < n; ++r) {
    const double want = double(r) / c.fps;
    if (std::abs(ts[size_t(r)] - want) > 0.25 / c.fps)
      throw FileError(path, "line " + std::to_string(t.lines[size_t(r)]) + ": timestamp " +
                                format_number(ts[size_t(r)]) + " is not frame " + std::to_string(r) + " at " +
                                format_number(c.fps) + " fps (expected " + format_number(want) +
                                "); curves must be regular and start at 0");
  }
  if (syn_col >= 0) {
    const std::string& s = t.rows[0][size_t(syn_col)];
    if (s == "1" || s == "true")
      c.synthetic = true;
    else if (s == "0" || s == "false" || s.empty())
      c.synthetic = false;
    else
      throw FileError(path, "line " + std::to_string(t.lines[0]) + ", column synthetic: '" + s +
                                "' is not 0/1/true/false");
    for (long r = 1; r < n; ++r)
      if (t.rows[size_t(r)][size_t(syn_col)] != s)
        throw FileError(path, "line " + std::to_string(t.lines[size_t(r)]) +
                                  ": 'synthetic' differs from the first row's (it labels the whole file)");
  }
  if (src_col >= 0) c.source = t.rows[0][size_t(src_col)];
  return c;
}

std::array<float, kNumChannels> sample(const Curves& c, double t_s) {
  if (c.frames() == 0) throw Error("curves: cannot sample empty curves");
  if (!(c.fps > 0)) throw Error("curves: cannot sample with fps <= 0");
  std::array<float, kNumChannels> out{};
  double p = t_s * c.fps;
  long last = c.frames() - 1;
  if (!(p > 0)) p = 0;  // also maps NaN to the first frame
  if (p >= double(last)) {
    for (int ch = 0; ch < kNumChannels; ++ch) out[size_t(ch)] = c.values(last, ch);
    return out;
  }
  long k = long(std::floor(p));
  float w = float(p - double(k));
  for (int ch = 0; ch < kNumChannels; ++ch)
    out[size_t(ch)] = c.values(k, ch) + w * (c.values(k + 1, ch) - c.values(k, ch));
  return out;
}

float sample(const Curves& c, Channel ch, double t_s) { return sample(c, t_s)[size_t(index(ch))]; }

}  // namespace upperface
