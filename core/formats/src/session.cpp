// Session JSON: load with path resolution and validation, save atomically with relative paths.
#include "upperface/formats/session.hpp"

#include <cmath>
#include <ctime>
#include <set>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"

namespace upperface {

namespace fs = std::filesystem;
using nlohmann::json;

const SessionPrediction* Session::prediction(const std::string& pred_name) const {
  for (const auto& p : predictions)
    if (p.name == pred_name) return &p;
  return nullptr;
}

namespace {

// Reads keys of one JSON object, naming the object ("words", "predictions[2]") in errors, and
// keeps whatever it did not read as `extra`.
class ObjectReader {
 public:
  ObjectReader(const fs::path& file, const json& obj, std::string where)
      : file_(file), obj_(obj), where_(std::move(where)) {
    if (!obj_.is_object()) fail("must be a JSON object, got " + std::string(obj_.type_name()));
  }
  [[noreturn]] void fail(const std::string& what) const {
    throw FileError(file_, (where_.empty() ? std::string() : where_ + ": ") + what);
  }
  const json* find(const std::string& key) {
    seen_.insert(key);
    auto it = obj_.find(key);
    return it == obj_.end() || it->is_null() ? nullptr : &*it;
  }
  std::string key_name(const std::string& key) const { return where_.empty() ? key : where_ + "." + key; }
  std::string string(const std::string& key, bool required, const std::string& fallback = {}) {
    const json* v = find(key);
    if (!v) {
      if (required) throw FileError(file_, "missing key '" + key_name(key) + "'");
      return fallback;
    }
    if (!v->is_string())
      throw FileError(file_, "'" + key_name(key) + "' must be a string, got " + std::string(v->type_name()));
    return v->get<std::string>();
  }
  fs::path path(const std::string& key, const fs::path& dir) {
    std::string s = string(key, true);
    if (s.empty()) throw FileError(file_, "'" + key_name(key) + "' is an empty path");
    fs::path p(s);
    return (p.is_absolute() ? p : dir / p).lexically_normal();
  }
  bool boolean(const std::string& key, bool fallback) {
    const json* v = find(key);
    if (!v) return fallback;
    if (!v->is_boolean())
      throw FileError(file_,
                      "'" + key_name(key) + "' must be true or false, got " + std::string(v->type_name()));
    return v->get<bool>();
  }
  json extra() const {
    json e = json::object();
    for (auto it = obj_.begin(); it != obj_.end(); ++it)
      if (!seen_.count(it.key())) e[it.key()] = it.value();
    return e;
  }

 private:
  const fs::path& file_;
  const json& obj_;
  std::string where_;
  std::set<std::string> seen_;
};

std::string relative_to(const fs::path& p, const fs::path& dir) {
  if (p.empty()) return {};
  if (p.is_relative()) return p.generic_string();  // already relative to the session's folder
  // A path the file system refuses to resolve (a name longer than it allows, a loop of links) is
  // made relative lexically: saving a session never depends on the files it names being reachable.
  std::error_code ec;
  fs::path base = fs::absolute(dir, ec);
  if (!ec) base = fs::weakly_canonical(base, ec);
  if (ec) base = dir.lexically_normal();
  fs::path target = fs::weakly_canonical(p, ec);
  if (ec) target = p.lexically_normal();
  fs::path rel = target.lexically_relative(base);
  return rel.empty() ? target.generic_string() : rel.generic_string();
}

void check_structure(const Session& s, const fs::path& file) {
  if (s.audio.empty()) throw FileError(file, "the session has no audio path");
  if (s.words.path.empty()) throw FileError(file, "the session has no words path");
  if (s.words.tier.empty()) throw FileError(file, "'words.tier' is empty");
  if (s.ground_truth && s.ground_truth->path.empty()) throw FileError(file, "'ground_truth.path' is empty");
  if (s.annotations && s.annotations->path.empty()) throw FileError(file, "'annotations.path' is empty");
  if (s.video && s.video->path.empty()) throw FileError(file, "'video.path' is empty");
  if (s.video && !std::isfinite(s.video->offset_s)) throw FileError(file, "'video.offset_s' is not finite");
  std::set<std::string> names;
  for (size_t i = 0; i < s.predictions.size(); ++i) {
    const auto& p = s.predictions[i];
    const std::string where = "predictions[" + std::to_string(i) + "]";
    if (p.name.empty()) throw FileError(file, where + ": 'name' is empty");
    if (p.path.empty()) throw FileError(file, where + " (" + p.name + "): 'path' is empty");
    if (!names.insert(p.name).second) throw FileError(file, "two predictions are named '" + p.name + "'");
    if (!p.decoding.is_object()) throw FileError(file, where + ": 'decoding' must be a JSON object");
  }
}

}  // namespace

void validate_session_files(const Session& s, const fs::path& session_path) {
  auto need = [&](const fs::path& p, const std::string& what) {
    std::error_code ec;
    if (!fs::is_regular_file(p, ec))
      throw FileError(session_path,
                      what + " file " + p.string() + (fs::exists(p, ec) ? " is not a file" : " is missing"));
  };
  const fs::path dir = session_path.parent_path();
  auto abs = [&](const fs::path& p) { return p.is_absolute() ? p : dir / p; };
  need(abs(s.audio), "audio");
  need(abs(s.words.path), "words");
  if (s.ground_truth) need(abs(s.ground_truth->path), "ground truth");
  for (const auto& p : s.predictions) need(abs(p.path), "prediction '" + p.name + "'");
  if (s.video) need(abs(s.video->path), "video");
}

namespace {
Session session_from_json(const fs::path& path, const json& doc, const SessionLoadOptions& opt);
}  // namespace

Session load_session(const fs::path& path, const SessionLoadOptions& opt) {
  const json doc = parse_json(read_file_bytes(path, std::size_t(64) << 20), path);
  return with_json_errors(path, [&] { return session_from_json(path, doc, opt); });
}

namespace {
Session session_from_json(const fs::path& path, const json& doc, const SessionLoadOptions& opt) {
  const fs::path dir = fs::absolute(path).parent_path();
  ObjectReader top(path, doc, "");
  const std::string format = top.string("format", true);
  if (format != kSessionFormat)
    throw FileError(path, "'format' is '" + format + "', expected '" + std::string(kSessionFormat) + "'");
  const json* ver = top.find("version");
  if (!ver) throw FileError(path, "missing key 'version'");
  if (!ver->is_number_integer())
    throw FileError(path, "'version' must be an integer, got " + std::string(ver->type_name()));
  if (ver->get<long>() != kSessionVersion)
    throw FileError(path, "unknown session version " + std::to_string(ver->get<long>()) +
                              " (this program reads " + std::to_string(kSessionVersion) + ")");

  Session s;
  s.name = top.string("name", false);
  s.audio = top.path("audio", dir);

  const json* w = top.find("words");
  if (!w) throw FileError(path, "missing key 'words'");
  {
    ObjectReader r(path, *w, "words");
    s.words.path = r.path("path", dir);
    s.words.tier = r.string("tier", false, "words");
    s.words.extra = r.extra();
  }
  if (const json* g = top.find("ground_truth")) {
    ObjectReader r(path, *g, "ground_truth");
    SessionGroundTruth gt;
    gt.path = r.path("path", dir);
    gt.synthetic = r.boolean("synthetic", false);
    gt.extra = r.extra();
    s.ground_truth = std::move(gt);
  }
  if (const json* ps = top.find("predictions")) {
    if (!ps->is_array())
      throw FileError(path, "'predictions' must be an array, got " + std::string(ps->type_name()));
    for (size_t i = 0; i < ps->size(); ++i) {
      ObjectReader r(path, (*ps)[i], "predictions[" + std::to_string(i) + "]");
      SessionPrediction p;
      p.name = r.string("name", true);
      p.path = r.path("path", dir);
      p.model = r.string("model", false);
      if (const json* d = r.find("decoding")) {
        if (!d->is_object()) r.fail("'decoding' must be a JSON object, got " + std::string(d->type_name()));
        p.decoding = *d;
      }
      p.created = r.string("created", false);
      p.extra = r.extra();
      s.predictions.push_back(std::move(p));
    }
  }
  if (const json* a = top.find("annotations")) {
    ObjectReader r(path, *a, "annotations");
    SessionAnnotations an;
    an.path = r.path("path", dir);
    an.extra = r.extra();
    s.annotations = std::move(an);
  }
  if (const json* v = top.find("video")) {
    ObjectReader r(path, *v, "video");
    SessionVideo vid;
    vid.path = r.path("path", dir);
    if (const json* o = r.find("offset_s")) {
      if (!o->is_number() || !std::isfinite(o->get<double>()))
        r.fail("'offset_s' must be a number of seconds, got " + std::string(o->type_name()));
      vid.offset_s = o->get<double>();
    }
    vid.extra = r.extra();
    s.video = std::move(vid);
  }
  s.extra = top.extra();
  check_structure(s, path);
  if (opt.require_files) validate_session_files(s, path);
  return s;
}
}  // namespace

nlohmann::ordered_json session_to_json(const Session& s, const fs::path& dir) {
  using ojson = nlohmann::ordered_json;
  // Known keys first in a fixed order, then the unknown ones that were kept.
  auto with_extra = [](ojson o, const json& extra, std::initializer_list<const char*> known) {
    if (extra.is_object())
      for (auto it = extra.begin(); it != extra.end(); ++it) {
        bool is_known = false;
        for (const char* k : known) is_known = is_known || it.key() == k;
        if (!is_known) o[it.key()] = ojson::parse(it.value().dump());
      }
    return o;
  };
  ojson doc;
  doc["format"] = kSessionFormat;
  doc["version"] = kSessionVersion;
  if (!s.name.empty()) doc["name"] = s.name;
  doc["audio"] = relative_to(s.audio, dir);
  ojson w;
  w["path"] = relative_to(s.words.path, dir);
  w["tier"] = s.words.tier;
  doc["words"] = with_extra(w, s.words.extra, {"path", "tier"});
  if (s.ground_truth) {
    ojson g;
    g["path"] = relative_to(s.ground_truth->path, dir);
    g["synthetic"] = s.ground_truth->synthetic;
    doc["ground_truth"] = with_extra(g, s.ground_truth->extra, {"path", "synthetic"});
  }
  ojson ps = ojson::array();
  for (const auto& p : s.predictions) {
    ojson o;
    o["name"] = p.name;
    o["path"] = relative_to(p.path, dir);
    if (!p.model.empty()) o["model"] = p.model;
    o["decoding"] = ojson::parse(p.decoding.dump());
    if (!p.created.empty()) o["created"] = p.created;
    ps.push_back(with_extra(o, p.extra, {"name", "path", "model", "decoding", "created"}));
  }
  doc["predictions"] = ps;
  if (s.annotations) {
    ojson a;
    a["path"] = relative_to(s.annotations->path, dir);
    doc["annotations"] = with_extra(a, s.annotations->extra, {"path"});
  }
  if (s.video) {
    ojson v;
    v["path"] = relative_to(s.video->path, dir);
    v["offset_s"] = s.video->offset_s;
    doc["video"] = with_extra(v, s.video->extra, {"path", "offset_s"});
  }
  return with_extra(doc, s.extra,
                    {"format", "version", "name", "audio", "words", "ground_truth", "predictions", "annotations",
                     "video"});
}

void save_session(const Session& s, const fs::path& path) {
  check_structure(s, path);
  const fs::path dir = fs::absolute(path).parent_path();
  write_file_atomic(path, session_to_json(s, dir).dump(2) + "\n");
}

std::string now_utc_iso8601() {
  std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

}  // namespace upperface
