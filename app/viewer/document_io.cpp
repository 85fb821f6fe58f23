// Session <-> editable document: reading every referenced file, saving edits back atomically.
#include "document_io.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/eaf.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface::viewer {

namespace fs = std::filesystem;

namespace {

constexpr const char* kIpuTier = "ipus";
constexpr const char* kAnnotationTier = "annotations";
constexpr size_t kMaxRecent = 10;

const Tier* tier_named(const TextGrid& g, const std::string& name) {
  for (const Tier& t : g.tiers)
    if (t.name == name) return &t;
  return nullptr;
}

bool same_tier(const Tier& a, const Tier& b) {
  return a.items.size() == b.items.size() && std::equal(a.items.begin(), a.items.end(), b.items.begin(),
                                                        [](const Interval& x, const Interval& y) {
                                                          return x.start_s == y.start_s &&
                                                                 x.end_s == y.end_s && x.label == y.label;
                                                        });
}

bool same_curves(const Curves& a, const Curves& b) {
  return a.fps == b.fps && a.values.rows() == b.values.rows() && a.values == b.values;
}

// Praat writes interval tiers without gaps; the editor keeps gaps (e.g. between annotations).
Tier without_empty(const Tier& t) {
  Tier out{t.name, t.is_point, {}};
  for (const Interval& it : t.items)
    if (!it.label.empty()) out.items.push_back(it);
  return out;
}

fs::path default_annotations_path(const fs::path& session_path) {
  fs::path p = session_path;
  p.replace_extension(".annotations.TextGrid");
  return p;
}

}  // namespace

std::pair<SessionData, edit::Document> load_for_viewing(const fs::path& session_path,
                                                        const Progress& progress) {
  SessionData d;
  d.path = fs::absolute(session_path).lexically_normal();
  d.session = load_session(d.path);
  progress(0, 4, "audio");
  d.audio = read_audio(d.session.audio);
  progress(1, 4, "F0");
  d.f0 = track_f0(d.audio);
  d.f0_interp = interpolate_f0(d.f0);
  if (d.audio.duration_s() > 6.4 / IntensityOptions{}.min_pitch_hz) d.intensity = compute_intensity(d.audio);

  edit::Document doc;
  progress(2, 4, "words");
  Tier words = read_words(d.session.words.path, d.session.words.tier);
  words.name = d.session.words.tier;
  double dur = d.audio.duration_s();
  for (const Interval& it : words.items) dur = std::max(dur, it.end_s);

  Tier ipus{kIpuTier, false, {}}, notes{kAnnotationTier, false, {}};
  if (d.session.annotations && fs::exists(d.session.annotations->path)) {
    const TextGrid g = read_tiers(d.session.annotations->path);  // TextGrid or ELAN .eaf
    if (const Tier* t = tier_named(g, kIpuTier)) {
      ipus.items = t->items;
      d.ipus_from_file = true;
    }
    if (const Tier* t = tier_named(g, kAnnotationTier)) notes.items = without_empty(*t).items;
    for (const Tier* t : {&ipus, &notes})
      for (const Interval& it : t->items) dur = std::max(dur, it.end_s);
  }
  if (!d.ipus_from_file) {
    // The model's segmentation (MODEL.md): silences longer than 0.2 s cut IPUs.
    for (const Ipu& u : segment_ipus(words)) ipus.items.push_back({u.start_s, u.end_s, ""});
    for (size_t i = 0; i < ipus.items.size(); ++i) ipus.items[i].label = "IPU " + std::to_string(i + 1);
  }
  ipus.items = without_empty(ipus).items;
  doc.duration_s = dur;
  doc.tier(edit::TierId::kWords) = std::move(words);
  doc.tier(edit::TierId::kIpus) = std::move(ipus);
  doc.tier(edit::TierId::kAnnotations) = std::move(notes);

  progress(3, 4, "curves");
  if (d.session.ground_truth) {
    Curves gt = read_curves_csv(d.session.ground_truth->path);
    gt.synthetic = gt.synthetic || d.session.ground_truth->synthetic;
    doc.curve_set(edit::CurveSet::kGroundTruth) = std::move(gt);
  }
  if (!d.session.predictions.empty()) {
    // The newest, as `upperface render` shows it.
    LoadedPrediction p = load_prediction(d.session.predictions.back());
    doc.curve_set(edit::CurveSet::kPrediction) = std::move(p.curves);
    d.prediction_name = p.name;
    d.probabilities = std::move(p.probabilities);
    d.probabilities_note = p.note;
  }
  try {
    edit::validate(doc);
  } catch (const Error& e) {
    throw FileError(d.path, e.what());
  }
  d.loaded = doc;
  progress(4, 4, "");
  return {std::move(d), std::move(doc)};
}

LoadedPrediction load_prediction(const SessionPrediction& p) {
  LoadedPrediction out;
  out.name = p.name;
  out.curves = read_curves_csv(p.path);
  const fs::path side = bin_probabilities_path(p.path);
  std::error_code ec;
  if (!fs::exists(side, ec)) return out;
  try {
    out.probabilities = read_bin_probabilities(side);
    if (std::abs(out.probabilities->fps - out.curves.fps) > 1e-9 ||
        out.probabilities->frames != out.curves.frames())
      throw FileError(side, std::to_string(out.probabilities->frames) + " frames at " +
                                std::to_string(out.probabilities->fps) + " fps do not match the curves' " +
                                std::to_string(out.curves.frames()) + " frames at " +
                                std::to_string(out.curves.fps) + " fps");
  } catch (const std::exception& e) {
    out.probabilities.reset();
    out.note = "probabilities not shown: " + describe(e);
  }
  return out;
}

void save_document(SessionData& data, const edit::Document& doc) {
  Session& s = data.session;
  // Words: into the session's words file, keeping its other tiers (phones, ...).
  const Tier& words = doc.tier(edit::TierId::kWords);
  if (!same_tier(words, data.loaded.tier(edit::TierId::kWords))) {
    if (s.words.path.extension() == ".csv") {
      write_words_csv(without_empty(words), s.words.path);
    } else if (is_eaf_path(s.words.path)) {
      // Only this tier's annotations change; the rest of the ELAN document is kept.
      Tier t = without_empty(words);
      t.name = find_tier(read_eaf(s.words.path), s.words.tier, s.words.path).name;
      update_eaf_tier(s.words.path, t);
    } else {
      TextGrid g;
      if (fs::exists(s.words.path)) g = read_textgrid(s.words.path);
      g.xmin = 0;
      g.xmax = std::max(g.xmax, doc.duration_s);
      bool replaced = false;
      for (Tier& t : g.tiers)
        if (&t == &find_tier(g, s.words.tier, s.words.path)) {
          t.items = words.items;
          replaced = true;
        }
      if (!replaced) g.tiers.push_back(Tier{s.words.tier, false, words.items});
      write_textgrid(g, s.words.path);
    }
  }
  // IPUs and annotations: the annotations TextGrid (created beside the session on first save).
  if (!s.annotations) s.annotations = SessionAnnotations{default_annotations_path(data.path), {}};
  {
    TextGrid g;
    g.xmin = 0;
    g.xmax = doc.duration_s;
    Tier ipus = doc.tier(edit::TierId::kIpus), notes = doc.tier(edit::TierId::kAnnotations);
    ipus.name = kIpuTier;
    notes.name = kAnnotationTier;
    g.tiers = {ipus, notes};
    if (is_eaf_path(s.annotations->path) && fs::exists(s.annotations->path)) {
      for (const Tier& t : g.tiers) update_eaf_tier(s.annotations->path, without_empty(t));
    } else {
      write_tiers(g, s.annotations->path);
    }
  }
  // Curves: only the sets that changed (the files may be shared, read-only sources otherwise).
  const Curves& gt = doc.curve_set(edit::CurveSet::kGroundTruth);
  if (s.ground_truth && !same_curves(gt, data.loaded.curve_set(edit::CurveSet::kGroundTruth)))
    write_curves_csv(gt, s.ground_truth->path);
  const Curves& pr = doc.curve_set(edit::CurveSet::kPrediction);
  if (!s.predictions.empty() && !same_curves(pr, data.loaded.curve_set(edit::CurveSet::kPrediction)))
    write_curves_csv(pr, s.predictions.back().path);
  save_session(s, data.path);
  data.loaded = doc;
  std::error_code ec;
  fs::remove(autosave_path(data.path), ec);
}

fs::path autosave_path(const fs::path& session_path) {
  fs::path p = session_path;
  p += ".autosave";
  return p;
}

void write_autosave(const fs::path& session_path, const edit::Document& doc) {
  write_file_atomic(autosave_path(session_path), edit::document_to_json(doc).dump());
}

std::optional<edit::Document> read_autosave(const fs::path& session_path) {
  const fs::path p = autosave_path(session_path);
  std::error_code ec;
  if (!fs::exists(p, ec)) return std::nullopt;
  if (fs::last_write_time(p, ec) < fs::last_write_time(session_path, ec)) return std::nullopt;
  try {
    const auto j = parse_json(read_file_bytes(p), p, "autosave is not JSON");
    return with_json_errors(p, [&] { return edit::document_from_json(j); });
  } catch (const nlohmann::json::exception& e) {
    throw FileError(p, std::string("autosave is not JSON: ") + e.what());
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(p, e.what());
  }
}

void export_textgrid(const edit::Document& doc, const fs::path& path) {
  TextGrid g;
  g.xmin = 0;
  g.xmax = doc.duration_s;
  const char* names[] = {"words", kIpuTier, kAnnotationTier};
  for (int t = 0; t < edit::kNumTiers; ++t) {
    Tier tier = doc.tiers[size_t(t)];
    tier.name = names[t];
    g.tiers.push_back(is_eaf_path(path) ? without_empty(tier) : std::move(tier));
  }
  write_tiers(g, path);  // .eaf: ELAN EAF 3.0, else a TextGrid
}

void export_curves(const edit::Document& doc, edit::CurveSet set, const fs::path& path) {
  const Curves& c = doc.curve_set(set);
  if (c.frames() == 0)
    throw FileError(path, "there are no " + std::string(edit::curve_set_name(set)) + " curves to export");
  write_curves_csv(c, path);
}

fs::path recent_file() {
  fs::path base;
  if (const char* x = std::getenv("XDG_CONFIG_HOME"); x && *x)
    base = x;
  else if (const char* h = std::getenv("HOME"); h && *h)
    base = fs::path(h) / ".config";
  else
    base = fs::temp_directory_path();
  return base / "upperface" / "recent.json";
}

std::vector<fs::path> read_recent() {
  const fs::path p = recent_file();
  std::vector<fs::path> out;
  if (!fs::exists(p)) return out;
  try {
    const auto j = parse_json(read_file_bytes(p, 1 << 20), p, "not a recent-sessions list");
    for (const auto& e : j.at("recent")) out.emplace_back(e.get<std::string>());
  } catch (const nlohmann::json::exception& e) {
    throw FileError(p, std::string("not a recent-sessions list: ") + e.what());
  }
  return out;
}

void add_recent(const fs::path& session_path) {
  std::vector<fs::path> r;
  try {
    r = read_recent();
  } catch (const Error&) {
    // A corrupt list is replaced by a fresh one.
  }
  const fs::path abs = fs::absolute(session_path).lexically_normal();
  r.erase(std::remove(r.begin(), r.end(), abs), r.end());
  r.insert(r.begin(), abs);
  if (r.size() > kMaxRecent) r.resize(kMaxRecent);
  nlohmann::json j;
  j["recent"] = nlohmann::json::array();
  for (const auto& p : r) j["recent"].push_back(p.string());
  fs::create_directories(recent_file().parent_path());
  write_file_atomic(recent_file(), j.dump(2));
}

}  // namespace upperface::viewer
