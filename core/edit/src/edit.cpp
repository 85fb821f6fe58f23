// The viewer's editing model: tier and curve commands recorded as patches for undo and redo.
#include "upperface/edit/edit.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"

namespace upperface::edit {

namespace {

constexpr std::array<std::string_view, kNumTiers> kTierNames{"words", "ipus", "annotations"};
constexpr std::array<std::string_view, kNumCurveSets> kCurveSetNames{"truth", "prediction"};

std::string fmt_t(double t) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3f s", t);
  return b;
}

}  // namespace

std::string_view tier_name(TierId t) { return kTierNames[size_t(t)]; }
std::optional<TierId> tier_from_name(std::string_view s) {
  for (int i = 0; i < kNumTiers; ++i)
    if (kTierNames[size_t(i)] == s) return TierId(i);
  return std::nullopt;
}
std::string_view curve_set_name(CurveSet s) { return kCurveSetNames[size_t(s)]; }
std::optional<CurveSet> curve_set_from_name(std::string_view s) {
  for (int i = 0; i < kNumCurveSets; ++i)
    if (kCurveSetNames[size_t(i)] == s) return CurveSet(i);
  return std::nullopt;
}

void validate(const Document& doc) {
  if (!(doc.duration_s >= 0) || !std::isfinite(doc.duration_s))
    throw Error("document duration " + std::to_string(doc.duration_s) + " is not a length");
  for (int t = 0; t < kNumTiers; ++t) {
    const Tier& tier = doc.tiers[size_t(t)];
    const std::string where = std::string(kTierNames[size_t(t)]) + " tier";
    for (size_t i = 0; i < tier.items.size(); ++i) {
      const Interval& it = tier.items[i];
      if (!std::isfinite(it.start_s) || !std::isfinite(it.end_s) || it.end_s < it.start_s)
        throw Error(where + ": item " + std::to_string(i) + " ends before it starts");
      if (it.start_s < -1e-6 || it.end_s > doc.duration_s + 1e-6)
        throw Error(where + ": item " + std::to_string(i) + " [" + fmt_t(it.start_s) + ", " +
                    fmt_t(it.end_s) + "] leaves the recording [0, " + fmt_t(doc.duration_s) + "]");
      if (i > 0 && it.start_s < tier.items[i - 1].end_s - 1e-6)
        throw Error(where + ": item " + std::to_string(i) + " overlaps item " + std::to_string(i - 1));
    }
  }
  for (int s = 0; s < kNumCurveSets; ++s)
    if (doc.curves[size_t(s)].frames() > 0 && !(doc.curves[size_t(s)].fps > 0))
      throw Error(std::string(kCurveSetNames[size_t(s)]) + " curves have no frame rate");
}

Editor::Editor(Document doc, EditorOptions options) : doc_(std::move(doc)), options_(options) {
  validate(doc_);
}

// [SECTION] tiers

void Editor::check_item(TierId tier, long item) const {
  const auto n = long(doc_.tier(tier).items.size());
  if (item < 0 || item >= n)
    throw Error(std::string(tier_name(tier)) + " tier has no item " + std::to_string(item) + " (it has " +
                std::to_string(n) + ")");
}

namespace {

// Where one edge of an item may go, and the neighbour that shares it (-1: none).
struct BoundaryRange {
  double lo, hi;
  long neighbour;
};

BoundaryRange boundary_range(const Tier& tier, long i, Side side, double duration, double min_d, double eps) {
  const auto& items = tier.items;
  const long n = long(items.size());
  BoundaryRange r{0, duration, -1};
  if (side == Side::kEnd) {
    r.lo = items[size_t(i)].start_s + min_d;
    if (i + 1 < n) {
      const Interval& nb = items[size_t(i + 1)];
      if (std::abs(nb.start_s - items[size_t(i)].end_s) <= eps) {
        r.neighbour = i + 1;
        r.hi = nb.end_s - min_d;
      } else {
        r.hi = nb.start_s;
      }
    }
  } else {
    r.hi = items[size_t(i)].end_s - min_d;
    if (i > 0) {
      const Interval& nb = items[size_t(i - 1)];
      if (std::abs(nb.end_s - items[size_t(i)].start_s) <= eps) {
        r.neighbour = i - 1;
        r.lo = nb.start_s + min_d;
      } else {
        r.lo = nb.end_s;
      }
    }
  }
  return r;
}

void set_boundary(Tier& tier, long i, Side side, const BoundaryRange& r, double t) {
  auto& items = tier.items;
  if (side == Side::kEnd) {
    items[size_t(i)].end_s = t;
    if (r.neighbour >= 0) items[size_t(r.neighbour)].start_s = t;
  } else {
    items[size_t(i)].start_s = t;
    if (r.neighbour >= 0) items[size_t(r.neighbour)].end_s = t;
  }
}

}  // namespace

double Editor::move_boundary(TierId tier, long item, Side side, double t_s) {
  check_item(tier, item);
  if (!std::isfinite(t_s)) throw Error("boundary time is not a number");
  const Tier& tr = doc_.tier(tier);
  const double old = side == Side::kEnd ? tr.items[size_t(item)].end_s : tr.items[size_t(item)].start_s;
  const BoundaryRange r =
      boundary_range(tr, item, side, doc_.duration_s, options_.min_duration_s, options_.link_eps_s);
  double lo = r.lo, hi = r.hi;

  // An IPU edge at the same time follows a word edge (an IPU starts with its first word).
  std::optional<std::pair<long, Side>> linked;
  std::optional<BoundaryRange> linked_range;
  if (tier == TierId::kWords && options_.ipus_follow_words) {
    const Tier& ipus = doc_.tier(TierId::kIpus);
    for (long k = 0; k < long(ipus.items.size()) && !linked; ++k) {
      if (std::abs(ipus.items[size_t(k)].end_s - old) <= options_.link_eps_s)
        linked = {k, Side::kEnd};
      else if (std::abs(ipus.items[size_t(k)].start_s - old) <= options_.link_eps_s)
        linked = {k, Side::kStart};
    }
    if (linked) {
      linked_range = boundary_range(ipus, linked->first, linked->second, doc_.duration_s,
                                    options_.min_duration_s, options_.link_eps_s);
      lo = std::max(lo, linked_range->lo);
      hi = std::min(hi, linked_range->hi);
    }
  }
  const double t = lo > hi ? old : std::clamp(t_s, lo, hi);
  if (t == old) return old;

  std::vector<TierId> ids{tier};
  std::vector<Tier> after{tr};
  set_boundary(after[0], item, side, r, t);
  if (linked) {
    ids.push_back(TierId::kIpus);
    after.push_back(doc_.tier(TierId::kIpus));
    set_boundary(after[1], linked->first, linked->second, *linked_range, t);
  }
  commit_tiers("move " + std::string(tier_name(tier)) + " boundary " + fmt_t(old) + " -> " + fmt_t(t),
               std::move(ids), std::move(after));
  return t;
}

void Editor::rename(TierId tier, long item, const std::string& label) {
  check_item(tier, item);
  Tier after = doc_.tier(tier);
  if (after.items[size_t(item)].label == label) return;
  const std::string old = after.items[size_t(item)].label;
  after.items[size_t(item)].label = label;
  commit_tiers("rename \"" + old + "\" -> \"" + label + "\"", {tier}, {std::move(after)});
}

long Editor::split(TierId tier, long item, double t_s, const std::string& left, const std::string& right) {
  check_item(tier, item);
  Tier after = doc_.tier(tier);
  const Interval it = after.items[size_t(item)];
  const double m = options_.min_duration_s;
  if (!(t_s >= it.start_s + m && t_s <= it.end_s - m))
    throw Error("cannot split \"" + it.label + "\" [" + fmt_t(it.start_s) + ", " + fmt_t(it.end_s) + "] at " +
                fmt_t(t_s) + ": both parts must last at least " + fmt_t(m));
  after.items[size_t(item)] = {it.start_s, t_s, left};
  after.items.insert(after.items.begin() + item + 1, Interval{t_s, it.end_s, right});
  commit_tiers("split \"" + it.label + "\" at " + fmt_t(t_s), {tier}, {std::move(after)});
  return item + 1;
}

void Editor::merge(TierId tier, long item) {
  check_item(tier, item);
  check_item(tier, item + 1);
  Tier after = doc_.tier(tier);
  const Interval a = after.items[size_t(item)], b = after.items[size_t(item + 1)];
  std::string label = a.label;
  if (!b.label.empty()) label = label.empty() ? b.label : label + " " + b.label;
  after.items[size_t(item)] = {a.start_s, b.end_s, label};
  after.items.erase(after.items.begin() + item + 1);
  commit_tiers("merge \"" + a.label + "\" + \"" + b.label + "\"", {tier}, {std::move(after)});
}

long Editor::add_interval(TierId tier, double start_s, double end_s, const std::string& label) {
  if (!std::isfinite(start_s) || !std::isfinite(end_s) || end_s - start_s < options_.min_duration_s)
    throw Error("interval [" + fmt_t(start_s) + ", " + fmt_t(end_s) + "] is shorter than " +
                fmt_t(options_.min_duration_s));
  if (start_s < 0 || end_s > doc_.duration_s + 1e-9)
    throw Error("interval [" + fmt_t(start_s) + ", " + fmt_t(end_s) + "] leaves the recording [0, " +
                fmt_t(doc_.duration_s) + "]");
  Tier after = doc_.tier(tier);
  const double eps = options_.link_eps_s;
  for (const Interval& it : after.items)
    if (start_s < it.end_s - eps && it.start_s < end_s - eps)
      throw Error("interval [" + fmt_t(start_s) + ", " + fmt_t(end_s) + "] overlaps \"" + it.label + "\" [" +
                  fmt_t(it.start_s) + ", " + fmt_t(it.end_s) + "]");
  auto pos = std::lower_bound(after.items.begin(), after.items.end(), start_s,
                              [](const Interval& it, double t) { return it.start_s < t; });
  const long idx = long(pos - after.items.begin());
  after.items.insert(pos, Interval{start_s, end_s, label});
  commit_tiers("add " + std::string(tier_name(tier)) + " interval \"" + label + "\"", {tier},
               {std::move(after)});
  return idx;
}

void Editor::remove_interval(TierId tier, long item) {
  check_item(tier, item);
  Tier after = doc_.tier(tier);
  const std::string label = after.items[size_t(item)].label;
  after.items.erase(after.items.begin() + item);
  commit_tiers("remove \"" + label + "\"", {tier}, {std::move(after)});
}

std::optional<long> Editor::item_at(TierId tier, double t_s) const {
  const auto& items = doc_.tier(tier).items;
  auto it = std::upper_bound(items.begin(), items.end(), t_s,
                             [](double t, const Interval& x) { return t < x.start_s; });
  if (it == items.begin()) return std::nullopt;
  --it;
  if (t_s < it->end_s) return long(it - items.begin());
  return std::nullopt;
}

// [SECTION] curves

std::pair<long, long> Editor::frame_span(CurveSet set, double t0_s, double t1_s) const {
  const Curves& c = doc_.curve_set(set);
  if (c.frames() == 0) throw Error("there are no " + std::string(curve_set_name(set)) + " curves to edit");
  if (!std::isfinite(t0_s) || !std::isfinite(t1_s)) throw Error("curve span is not a number");
  if (t1_s < t0_s) std::swap(t0_s, t1_s);
  const long k0 = std::max(0L, long(std::ceil(t0_s * c.fps - 1e-6)));
  const long k1 = std::min(c.frames() - 1, long(std::floor(t1_s * c.fps + 1e-6)));
  if (k0 > k1)
    throw Error("span [" + fmt_t(t0_s) + ", " + fmt_t(t1_s) + "] holds no frame of the " +
                std::string(curve_set_name(set)) + " curves");
  return {k0, k1};
}

float Editor::clamp_value(Channel ch, float v) const { return is_au(ch) ? std::clamp(v, 0.0f, 5.0f) : v; }

float interpolate(const std::vector<CurvePoint>& keys, double t, Interpolation interp) {
  if (keys.empty()) return 0;
  if (t <= keys.front().t_s) return keys.front().value;
  if (t >= keys.back().t_s) return keys.back().value;
  const size_t n = keys.size();
  size_t i = size_t(std::upper_bound(keys.begin(), keys.end(), t,
                                     [](double x, const CurvePoint& k) { return x < k.t_s; }) -
                    keys.begin()) -
             1;
  const double t0 = keys[i].t_s, t1 = keys[i + 1].t_s, h = t1 - t0;
  const double y0 = keys[i].value, y1 = keys[i + 1].value;
  if (h <= 0) return float(y1);
  const double u = (t - t0) / h;
  if (interp == Interpolation::kLinear) return float(y0 + u * (y1 - y0));
  auto secant = [&](size_t j) {
    return (keys[j + 1].value - keys[j].value) / (keys[j + 1].t_s - keys[j].t_s);
  };
  // Harmonic-mean tangents (Fritsch-Butland), zero at extrema: |m| <= 2 min(|a|, |b|) keeps
  // every segment monotone, so a key never overshoots.
  auto tangent = [&](size_t j) -> double {
    if (j == 0) return secant(0);
    if (j == n - 1) return secant(n - 2);
    const double a = secant(j - 1), b = secant(j);
    if (a * b <= 0) return 0.0;
    return 2 * a * b / (a + b);
  };
  const double m0 = tangent(i) * h, m1 = tangent(i + 1) * h;
  const double u2 = u * u, u3 = u2 * u;
  return float((2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * y1 +
               (u3 - u2) * m1);
}

void Editor::draw_stroke(CurveSet set, Channel ch, const std::vector<CurvePoint>& stroke_in) {
  if (stroke_in.empty()) throw Error("a stroke needs at least one point");
  std::vector<CurvePoint> stroke = stroke_in;
  std::stable_sort(stroke.begin(), stroke.end(),
                   [](const CurvePoint& a, const CurvePoint& b) { return a.t_s < b.t_s; });
  const Curves& c = doc_.curve_set(set);
  auto [k0, k1] = stroke.size() == 1 ? frame_span(set, std::round(stroke[0].t_s * c.fps) / c.fps,
                                                  std::round(stroke[0].t_s * c.fps) / c.fps)
                                     : frame_span(set, stroke.front().t_s, stroke.back().t_s);
  std::vector<float> after(size_t(k1 - k0 + 1));
  for (long k = k0; k <= k1; ++k)
    after[size_t(k - k0)] = clamp_value(ch, interpolate(stroke, double(k) / c.fps, Interpolation::kLinear));
  commit_curve("draw " + std::string(name(ch)), set, ch, k0, std::move(after));
}

void Editor::smooth(CurveSet set, Channel ch, double t0_s, double t1_s, int radius_frames, int passes) {
  if (radius_frames < 1 || radius_frames > 1000) throw Error("smoothing radius must be 1..1000 frames");
  if (passes < 1 || passes > 100) throw Error("smoothing passes must be 1..100");
  auto [k0, k1] = frame_span(set, t0_s, t1_s);
  const Curves& c = doc_.curve_set(set);
  const long n = c.frames();
  std::vector<float> col(static_cast<size_t>(n));
  for (long k = 0; k < n; ++k) col[size_t(k)] = c.values(k, index(ch));
  for (int p = 0; p < passes; ++p) {
    std::vector<float> next = col;
    for (long k = k0; k <= k1; ++k) {
      double sum = 0;
      int cnt = 0;
      for (long j = std::max(0L, k - radius_frames); j <= std::min(n - 1, k + radius_frames); ++j, ++cnt)
        sum += col[size_t(j)];
      next[size_t(k)] = float(sum / cnt);
    }
    col.swap(next);
  }
  std::vector<float> after(col.begin() + k0, col.begin() + k1 + 1);
  for (float& v : after) v = clamp_value(ch, v);
  commit_curve("smooth " + std::string(name(ch)), set, ch, k0, std::move(after));
}

void Editor::scale(CurveSet set, Channel ch, double t0_s, double t1_s, float factor, float pivot) {
  if (!std::isfinite(factor) || !std::isfinite(pivot) || std::abs(factor) > 100)
    throw Error("scale factor must be a number in [-100, 100]");
  auto [k0, k1] = frame_span(set, t0_s, t1_s);
  const Curves& c = doc_.curve_set(set);
  std::vector<float> after(size_t(k1 - k0 + 1));
  for (long k = k0; k <= k1; ++k)
    after[size_t(k - k0)] = clamp_value(ch, pivot + factor * (c.values(k, index(ch)) - pivot));
  commit_curve("scale " + std::string(name(ch)), set, ch, k0, std::move(after));
}

void Editor::set_keyframes(CurveSet set, Channel ch, std::vector<CurvePoint> keys, Interpolation interp) {
  if (keys.size() < 2) throw Error("keyframes need at least two keys");
  for (const auto& k : keys)
    if (!std::isfinite(k.t_s) || !std::isfinite(k.value)) throw Error("a keyframe is not a number");
  std::stable_sort(keys.begin(), keys.end(),
                   [](const CurvePoint& a, const CurvePoint& b) { return a.t_s < b.t_s; });
  auto [k0, k1] = frame_span(set, keys.front().t_s, keys.back().t_s);
  const Curves& c = doc_.curve_set(set);
  std::vector<float> after(size_t(k1 - k0 + 1));
  for (long k = k0; k <= k1; ++k)
    after[size_t(k - k0)] = clamp_value(ch, interpolate(keys, double(k) / c.fps, interp));
  commit_curve("keyframes " + std::string(name(ch)), set, ch, k0, std::move(after));
}

void Editor::replace_tier(TierId tier, Tier items, const std::string& description) {
  Document probe;
  probe.duration_s = doc_.duration_s;
  probe.tier(tier) = items;
  validate(probe);
  const Tier& cur = doc_.tier(tier);
  const bool same = cur.name == items.name && cur.items.size() == items.items.size() &&
                    std::equal(cur.items.begin(), cur.items.end(), items.items.begin(),
                               [](const Interval& a, const Interval& b) {
                                 return a.start_s == b.start_s && a.end_s == b.end_s && a.label == b.label;
                               });
  if (same) return;
  commit_tiers(description, {tier}, {std::move(items)});
}

void Editor::replace_curves(CurveSet set, Curves curves, const std::string& description) {
  if (curves.frames() > 0 && !(curves.fps > 0)) throw Error("curves have no frame rate");
  const Curves& cur = doc_.curve_set(set);
  if (cur.fps == curves.fps && cur.synthetic == curves.synthetic && cur.source == curves.source &&
      cur.values.rows() == curves.values.rows() && cur.values == curves.values)
    return;  // nothing changes: no undo step
  Step s;
  s.description = description;
  CurvePatch p;
  p.set = set;
  p.whole = true;
  p.before_all = doc_.curve_set(set);
  p.after_all = std::move(curves);
  s.curves.push_back(std::move(p));
  apply(s, true);
  push(std::move(s));
}

// [SECTION] history

void Editor::commit_tiers(std::string description, std::vector<TierId> ids, std::vector<Tier> after) {
  Step s;
  s.description = std::move(description);
  for (size_t i = 0; i < ids.size(); ++i) s.tiers.push_back({ids[i], doc_.tier(ids[i]), std::move(after[i])});
  apply(s, true);
  push(std::move(s));
}

void Editor::commit_curve(std::string description, CurveSet set, Channel ch, long first,
                          std::vector<float> after) {
  const Curves& c = doc_.curve_set(set);
  CurvePatch p;
  p.set = set;
  p.ch = ch;
  p.first = first;
  p.before.resize(after.size());
  for (size_t i = 0; i < after.size(); ++i) p.before[i] = c.values(first + long(i), index(ch));
  if (p.before == after) return;  // nothing changed: no undo step
  p.after = std::move(after);
  Step s;
  s.description = std::move(description);
  s.curves.push_back(std::move(p));
  apply(s, true);
  push(std::move(s));
}

void Editor::apply(const Step& s, bool forward) {
  for (const TierPatch& p : s.tiers) doc_.tier(p.tier) = forward ? p.after : p.before;
  for (const CurvePatch& p : s.curves) {
    Curves& c = doc_.curve_set(p.set);
    if (p.whole) {
      c = forward ? p.after_all : p.before_all;
      continue;
    }
    const auto& v = forward ? p.after : p.before;
    for (size_t i = 0; i < v.size(); ++i) c.values(p.first + long(i), index(p.ch)) = v[i];
  }
  ++revision_;
}

void Editor::push(Step s) {
  s.id = next_id_++;
  undo_.push_back(std::move(s));
  redo_.clear();
  if (undo_.size() > options_.max_undo) {
    base_id_ = undo_.front().id;
    undo_.erase(undo_.begin());
  }
}

std::string Editor::undo_description() const { return undo_.empty() ? "" : undo_.back().description; }
std::string Editor::redo_description() const { return redo_.empty() ? "" : redo_.back().description; }

bool Editor::undo() {
  if (undo_.empty()) return false;
  apply(undo_.back(), false);
  redo_.push_back(std::move(undo_.back()));
  undo_.pop_back();
  return true;
}

bool Editor::redo() {
  if (redo_.empty()) return false;
  apply(redo_.back(), true);
  undo_.push_back(std::move(redo_.back()));
  redo_.pop_back();
  return true;
}

bool Editor::modified() const { return (undo_.empty() ? base_id_ : undo_.back().id) != saved_id_; }

void Editor::mark_saved() { saved_id_ = undo_.empty() ? base_id_ : undo_.back().id; }

// [SECTION] JSON (autosave)

nlohmann::json document_to_json(const Document& doc) {
  nlohmann::json j;
  j["format"] = "upperface-edit-document";
  j["version"] = 1;
  j["duration_s"] = doc.duration_s;
  for (int t = 0; t < kNumTiers; ++t) {
    nlohmann::json items = nlohmann::json::array();
    for (const Interval& it : doc.tiers[size_t(t)].items) items.push_back({it.start_s, it.end_s, it.label});
    j["tiers"][std::string(tier_name(TierId(t)))] = {{"name", doc.tiers[size_t(t)].name}, {"items", items}};
  }
  for (int s = 0; s < kNumCurveSets; ++s) {
    const Curves& c = doc.curves[size_t(s)];
    nlohmann::json rows = nlohmann::json::array();
    for (long k = 0; k < c.frames(); ++k) {
      nlohmann::json row = nlohmann::json::array();
      for (int ch = 0; ch < kNumChannels; ++ch) row.push_back(c.values(k, ch));
      rows.push_back(std::move(row));
    }
    j["curves"][std::string(curve_set_name(CurveSet(s)))] = {
        {"fps", c.fps}, {"synthetic", c.synthetic}, {"source", c.source}, {"values", rows}};
  }
  return j;
}

Document document_from_json(const nlohmann::json& j) {
  try {
    if (j.at("format").get<std::string>() != "upperface-edit-document")
      throw Error("not an upperface edit document (format is " + j.at("format").dump() + ")");
    if (j.at("version").get<int>() != 1)
      throw Error("unknown edit document version " + j.at("version").dump());
    Document d;
    d.duration_s = j.at("duration_s").get<double>();
    for (int t = 0; t < kNumTiers; ++t) {
      const auto& jt = j.at("tiers").at(std::string(tier_name(TierId(t))));
      Tier& tier = d.tiers[size_t(t)];
      tier.name = jt.at("name").get<std::string>();
      for (const auto& it : jt.at("items")) {
        if (!it.is_array() || it.size() != 3) throw Error("a tier item is not [start, end, label]");
        tier.items.push_back({it[0].get<double>(), it[1].get<double>(), it[2].get<std::string>()});
      }
    }
    for (int s = 0; s < kNumCurveSets; ++s) {
      const auto& jc = j.at("curves").at(std::string(curve_set_name(CurveSet(s))));
      Curves& c = d.curves[size_t(s)];
      c.fps = jc.at("fps").get<double>();
      c.synthetic = jc.at("synthetic").get<bool>();
      c.source = jc.at("source").get<std::string>();
      const auto& rows = jc.at("values");
      c.values.resize(long(rows.size()), kNumChannels);
      for (size_t k = 0; k < rows.size(); ++k) {
        if (!rows[k].is_array() || rows[k].size() != size_t(kNumChannels))
          throw Error("curve row " + std::to_string(k) + " does not hold " + std::to_string(kNumChannels) +
                      " values");
        for (int ch = 0; ch < kNumChannels; ++ch) c.values(long(k), ch) = rows[k][size_t(ch)].get<float>();
      }
    }
    validate(d);
    return d;
  } catch (const nlohmann::json::exception& e) {
    throw Error(std::string("malformed edit document: ") + e.what());
  }
}

}  // namespace upperface::edit
