// The training corpus: recording feature files, the manifest, splits and batching.
#include "upperface/train/corpus.hpp"

#include <algorithm>
#include <functional>
#include <cmath>
#include <fstream>
#include <map>
#include <set>

#include "train_safetensors.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/model/model.hpp"

namespace upperface::train {

namespace fs = std::filesystem;

// ---- config ----

nlohmann::json CorpusConfig::to_json() const {
  nlohmann::json j = {{"fps", fps},
                      {"bins", bins},
                      {"f0_frames_per_word", f0_frames_per_word},
                      {"f0_hop_s", f0_hop_s},
                      {"max_words", max_words},
                      {"max_frames", max_frames},
                      {"text_dim", text_dim},
                      {"f0_min_hz", f0_min_hz},
                      {"f0_max_hz", f0_max_hz},
                      {"au_max", au_max},
                      {"rot_range_rad", rot_range_rad},
                      {"ipu_pause_s", ipu_pause_s}};
  if (!text_embedding.empty()) j["text_embedding"] = text_embedding;
  return j;
}

CorpusConfig CorpusConfig::from_json(const nlohmann::json& j, const fs::path& src) {
  CorpusConfig c;
  try {
    c.fps = j.at("fps");
    c.bins = json_int(j.at("bins"), "bins", 2, 4096);
    c.f0_frames_per_word = json_int(j.at("f0_frames_per_word"), "f0_frames_per_word", 1, 10000);
    c.f0_hop_s = j.at("f0_hop_s");
    c.max_words = json_int(j.at("max_words"), "max_words", 1, 1 << 20);
    c.max_frames = json_int(j.at("max_frames"), "max_frames", 1, 1 << 24);
    c.text_dim = json_int(j.at("text_dim"), "text_dim", 0, 100000);
    c.f0_min_hz = j.at("f0_min_hz");
    c.f0_max_hz = j.at("f0_max_hz");
    c.au_max = j.at("au_max");
    c.rot_range_rad = j.at("rot_range_rad");
    c.ipu_pause_s = j.at("ipu_pause_s");
    c.text_embedding = j.value("text_embedding", std::string());
  } catch (const std::exception& e) {
    throw FileError(src, std::string("corpus config: ") + e.what());
  }
  if (!(c.fps > 0) || c.bins < 2 || c.bins > 4096 || c.f0_frames_per_word < 1 ||
      c.f0_frames_per_word > 10000 || c.text_dim < 0 || c.text_dim > 100000 || c.max_words < 1 ||
      c.max_frames < 1)
    throw FileError(src, "corpus config has out-of-range values: " + j.dump());
  return c;
}

// ---- F0 references (the f0_relative extension) ----

void RecordingFeatures::set_voiced_f0(std::vector<float> voiced_hz) {
  voiced_f0_hz = std::move(voiced_hz);
  f0_ref_hz = f0_reference_hz(voiced_f0_hz);
  has_f0_ref = true;
}

std::map<std::string, SpeakerF0Ref> speaker_f0_refs(const std::vector<RecordingFeatures>& recs) {
  std::map<std::string, std::vector<float>> pooled;
  std::map<std::string, SpeakerF0Ref> out;
  for (const auto& r : recs) {
    if (!r.has_f0_ref) return {};
    if (!r.augments.empty()) continue;  // the same audio as its original: counted once
    auto& v = pooled[r.speaker];
    v.insert(v.end(), r.voiced_f0_hz.begin(), r.voiced_f0_hz.end());
    out[r.speaker].recordings++;
  }
  for (auto& [spk, v] : pooled) {
    out[spk].voiced_frames = long(v.size());
    out[spk].f0_ref_hz = f0_reference_hz(std::move(v));
  }
  return out;
}

nlohmann::json speaker_f0_refs_json(const std::map<std::string, SpeakerF0Ref>& refs) {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [spk, r] : refs)
    j[spk] = {{"f0_ref_hz", r.f0_ref_hz}, {"voiced_frames", r.voiced_frames}, {"recordings", r.recordings}};
  return j;
}

bool reads_f0_relative(const nlohmann::json& model_config) {
  if (!model_config.is_object() || !model_config.contains("extensions") ||
      !model_config["extensions"].is_array())
    return false;
  for (const auto& e : model_config["extensions"])
    if (e.is_string() && e.get<std::string>() == kExtF0Relative) return true;
  return false;
}

// ---- recording files ----

void write_recording(const fs::path& path, const CorpusConfig& cfg, const RecordingFeatures& rec) {
  const int L = cfg.f0_frames_per_word, E = cfg.text_dim, C = kNumChannels;
  std::vector<int64_t> nw, nt, f0_len, targets_all;
  std::vector<float> f0, text, word_pos, values;
  nlohmann::json ipus = nlohmann::json::array();
  long total_frames = 0;
  for (const auto& ip : rec.ipus) total_frames += ip.num_frames();
  std::vector<std::vector<int64_t>> per_channel(static_cast<size_t>(C));
  for (const auto& ip : rec.ipus) {
    const int W = ip.num_words(), T = ip.num_frames();
    if (ip.f0.size() != size_t(W) * L || ip.f0_len.size() != size_t(W) || ip.text.size() != size_t(W) * E ||
        ip.word_pos.size() != size_t(W) || ip.targets.size() != size_t(C) * T)
      throw FileError(path, "IPU features of recording '" + rec.id + "' have inconsistent sizes");
    nw.push_back(W);
    nt.push_back(T);
    for (int l : ip.f0_len) f0_len.push_back(l);
    f0.insert(f0.end(), ip.f0.begin(), ip.f0.end());
    text.insert(text.end(), ip.text.begin(), ip.text.end());
    word_pos.insert(word_pos.end(), ip.word_pos.begin(), ip.word_pos.end());
    values.insert(values.end(), ip.values.begin(), ip.values.end());
    for (int c = 0; c < C; ++c)
      per_channel[size_t(c)].insert(per_channel[size_t(c)].end(), ip.targets.begin() + long(c) * T,
                                    ip.targets.begin() + long(c + 1) * T);
    ipus.push_back({{"start_s", ip.start_s}, {"end_s", ip.end_s}, {"words", ip.words}});
  }
  for (const auto& ch : per_channel) targets_all.insert(targets_all.end(), ch.begin(), ch.end());
  const int64_t N = int64_t(rec.ipus.size()), Wt = int64_t(f0_len.size()), Ft = total_frames;
  detail::SafeTensorsWriter w;
  w.set_metadata("format", "upperface-corpus-recording");
  w.set_metadata("version", "1");
  w.set_metadata("id", rec.id);
  w.set_metadata("speaker", rec.speaker);
  w.set_metadata("synthetic", rec.synthetic ? "true" : "false");
  w.set_metadata("ipus", ipus.dump());
  w.add("ipu_words", {N}, nw.data());
  w.add("ipu_frames", {N}, nt.data());
  w.add("f0", {Wt, L}, f0.data());
  w.add("f0_len", {Wt}, f0_len.data());
  w.add("text", {Wt, E}, text.data());
  w.add("word_pos", {Wt}, word_pos.data());
  w.add("targets", {C, Ft}, targets_all.data());
  w.add("values", {Ft, C}, values.data());
  if (rec.has_f0_ref) {
    const int64_t Nv = int64_t(rec.voiced_f0_hz.size());
    w.set_metadata("f0_ref_hz", nlohmann::json(rec.f0_ref_hz).dump());
    w.set_metadata("f0_voiced_frames", std::to_string(Nv));
    if (Nv > 0) w.add("f0_voiced_hz", {Nv}, rec.voiced_f0_hz.data());
  }
  w.write(path);
}

RecordingFeatures read_recording(const fs::path& path, const CorpusConfig& cfg) {
  auto st = detail::SafeTensors::read(path);
  const auto& md = st.metadata();
  auto meta = [&](const std::string& k) {
    auto it = md.find(k);
    if (it == md.end())
      throw FileError(path, "missing __metadata__." + k + ": not an upperface corpus recording");
    return it->second;
  };
  if (meta("format") != "upperface-corpus-recording")
    throw FileError(path, "format '" + meta("format") + "' is not upperface-corpus-recording");
  if (meta("version") != "1")
    throw FileError(path, "recording version " + meta("version") + " is not supported");
  RecordingFeatures rec;
  rec.id = meta("id");
  rec.speaker = meta("speaker");
  rec.synthetic = meta("synthetic") == "true";
  const nlohmann::json ipus = parse_json(meta("ipus"), path, "__metadata__.ipus is not valid JSON");
  const int L = cfg.f0_frames_per_word, E = cfg.text_dim, C = kNumChannels;
  auto shape = [&](const std::string& name, const detail::Shape& want) {
    const auto& t = st.at(name);
    if (t.shape != want)
      throw FileError(path, "tensor '" + name + "': got " + detail::shape_str(t.shape) + ", expected " +
                                detail::shape_str(want));
  };
  const auto nw = st.ints("ipu_words"), nt = st.ints("ipu_frames");
  const int64_t N = int64_t(nw.size());
  shape("ipu_frames", {N});
  if (!ipus.is_array() || int64_t(ipus.size()) != N)
    throw FileError(path, "__metadata__.ipus lists " + std::to_string(ipus.size()) + " IPUs, tensors have " +
                              std::to_string(N));
  int64_t Wt = 0, Ft = 0;
  for (int64_t i = 0; i < N; ++i) {
    if (nw[size_t(i)] < 1 || nw[size_t(i)] > 100000 || nt[size_t(i)] < 1 || nt[size_t(i)] > 1000000)
      throw FileError(path, "IPU " + std::to_string(i) + " has " + std::to_string(nw[size_t(i)]) +
                                " words and " + std::to_string(nt[size_t(i)]) +
                                " frames (each must be at least 1)");
    Wt += nw[size_t(i)];
    Ft += nt[size_t(i)];
  }
  shape("f0", {Wt, L});
  shape("f0_len", {Wt});
  shape("text", {Wt, E});
  shape("word_pos", {Wt});
  shape("targets", {C, Ft});
  shape("values", {Ft, C});
  const auto f0 = st.floats("f0"), text = st.floats("text"), wp = st.floats("word_pos"),
             vals = st.floats("values");
  const auto f0_len = st.ints("f0_len"), tg = st.ints("targets");
  int64_t wo = 0, fo = 0;
  for (int64_t i = 0; i < N; ++i) {
    IpuFeatures ip;
    const int W = int(nw[size_t(i)]), T = int(nt[size_t(i)]);
    try {
      ip.start_s = ipus[size_t(i)].at("start_s");
      ip.end_s = ipus[size_t(i)].at("end_s");
      ip.words = ipus[size_t(i)].at("words").get<std::vector<std::string>>();
    } catch (const std::exception& e) {
      throw FileError(path, "__metadata__.ipus[" + std::to_string(i) + "]: " + e.what());
    }
    if (int(ip.words.size()) != W)
      throw FileError(path, "IPU " + std::to_string(i) + " lists " + std::to_string(ip.words.size()) +
                                " words, its tensors have " + std::to_string(W));
    ip.f0.assign(f0.begin() + wo * L, f0.begin() + (wo + W) * L);
    ip.text.assign(text.begin() + wo * E, text.begin() + (wo + W) * E);
    ip.word_pos.assign(wp.begin() + wo, wp.begin() + wo + W);
    for (int w = 0; w < W; ++w) {
      const int64_t l = f0_len[size_t(wo + w)];
      if (l < 1 || l > L)
        throw FileError(path, "IPU " + std::to_string(i) + " word " + std::to_string(w) + " has f0_len " +
                                  std::to_string(l) + ", expected 1.." + std::to_string(L));
      ip.f0_len.push_back(int(l));
    }
    ip.targets.resize(size_t(C) * T);
    for (int c = 0; c < C; ++c)
      for (int t = 0; t < T; ++t) {
        const int64_t v = tg[size_t(c * Ft + fo + t)];
        if (v < 0 || v >= cfg.bins)
          throw FileError(path, "target token " + std::to_string(v) + " of IPU " + std::to_string(i) +
                                    " is outside 0.." + std::to_string(cfg.bins - 1));
        ip.targets[size_t(c) * T + t] = int32_t(v);
      }
    ip.values.assign(vals.begin() + fo * C, vals.begin() + (fo + T) * C);
    wo += W;
    fo += T;
    rec.ipus.push_back(std::move(ip));
  }
  if (md.count("f0_voiced_frames")) {  // written with the f0_relative references
    long nv = -1;
    try {
      nv = std::stol(md.at("f0_voiced_frames"));
    } catch (const std::exception&) {
    }
    if (nv < 0) throw FileError(path, "__metadata__.f0_voiced_frames is not a count");
    std::vector<float> voiced;
    if (nv > 0) {
      shape("f0_voiced_hz", {int64_t(nv)});
      voiced = st.floats("f0_voiced_hz");
      for (float v : voiced)
        if (!(v > 0.f) || std::isinf(v))
          throw FileError(path, "tensor 'f0_voiced_hz' holds a value that is not a positive F0");
    }
    rec.set_voiced_f0(std::move(voiced));
  }
  return rec;
}

// ---- splits ----

std::vector<Split> make_splits(const std::vector<RecordingFeatures>& recs, const SplitOptions& opt) {
  std::vector<IpuRef> all;
  std::map<std::string, int> original;  // id -> index, original recordings
  for (size_t r = 0; r < recs.size(); ++r) {
    if (!recs[r].augments.empty()) continue;
    original[recs[r].id] = int(r);
    for (size_t i = 0; i < recs[r].ipus.size(); ++i) all.push_back({int(r), int(i)});
  }
  // The augmenting copies' IPUs whose original IPU satisfies `trains`, appended to `train`.
  auto add_copies = [&](std::vector<IpuRef>& train, const std::function<bool(const IpuRef&)>& trains) {
    for (size_t r = 0; r < recs.size(); ++r) {
      if (recs[r].augments.empty()) continue;
      const auto o = original.find(recs[r].augments);
      if (o == original.end())
        throw Error("corpus: recording '" + recs[r].id + "' augments '" + recs[r].augments +
                    "', which is not an original recording of the corpus");
      const size_t n = std::min(recs[r].ipus.size(), recs[size_t(o->second)].ipus.size());
      for (size_t i = 0; i < n; ++i)
        if (trains({o->second, int(i)})) train.push_back({int(r), int(i)});
    }
  };
  auto shuffle = [](std::vector<IpuRef>& v, Rng& rng) {
    for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[rng.below(i)]);
  };
  std::vector<Split> out;
  {
    Split sd;
    sd.name = "sd";
    auto v = all;
    Rng rng(opt.seed, 0x5d, 0);
    shuffle(v, rng);
    const size_t n = v.size();
    size_t nval = size_t(std::lround(0.1 * double(n))), ntest = nval;
    if (n >= 3) nval = std::max<size_t>(nval, 1), ntest = std::max<size_t>(ntest, 1);
    const size_t ntrain = n - nval - ntest;
    sd.train.assign(v.begin(), v.begin() + long(ntrain));
    sd.val.assign(v.begin() + long(ntrain), v.begin() + long(ntrain + nval));
    sd.test.assign(v.begin() + long(ntrain + nval), v.end());
    std::set<std::pair<int, int>> in_train;
    for (const auto& x : sd.train) in_train.insert({x.recording, x.ipu});
    add_copies(sd.train, [&](const IpuRef& x) { return in_train.count({x.recording, x.ipu}) > 0; });
    out.push_back(std::move(sd));
  }
  std::vector<std::string> speakers;
  for (const auto& r : recs)
    if (std::find(speakers.begin(), speakers.end(), r.speaker) == speakers.end())
      speakers.push_back(r.speaker);
  std::sort(speakers.begin(), speakers.end());
  for (const auto& s : opt.si_val_speakers)
    if (std::find(speakers.begin(), speakers.end(), s) == speakers.end())
      throw Error("SI split: validation speaker '" + s + "' is not in the corpus");
  for (const auto& s : opt.si_test_speakers)
    if (std::find(speakers.begin(), speakers.end(), s) == speakers.end())
      throw Error("SI split: test speaker '" + s + "' is not in the corpus");
  Split si;
  si.name = "si";
  si.val_speakers = opt.si_val_speakers;
  si.test_speakers = opt.si_test_speakers;
  if (si.val_speakers.empty() && si.test_speakers.empty() && speakers.size() >= 3) {
    auto v = speakers;
    Rng rng(opt.seed, 0x51, 0);
    for (size_t i = v.size(); i > 1; --i) std::swap(v[i - 1], v[rng.below(i)]);
    const size_t k = std::max<size_t>(1, size_t(std::lround(0.1 * double(v.size()))));
    si.test_speakers.assign(v.begin(), v.begin() + long(k));
    si.val_speakers.assign(v.begin() + long(k), v.begin() + long(2 * k));
  }
  for (const auto& s : si.val_speakers)
    if (std::find(si.test_speakers.begin(), si.test_speakers.end(), s) != si.test_speakers.end())
      throw Error("SI split: speaker '" + s + "' is both a validation and a test speaker");
  if (!si.val_speakers.empty() || !si.test_speakers.empty()) {
    auto in = [](const std::vector<std::string>& v, const std::string& s) {
      return std::find(v.begin(), v.end(), s) != v.end();
    };
    for (const auto& ref : all) {
      const auto& spk = recs[size_t(ref.recording)].speaker;
      (in(si.test_speakers, spk) ? si.test : in(si.val_speakers, spk) ? si.val : si.train).push_back(ref);
    }
    add_copies(si.train, [&](const IpuRef& x) {
      const auto& spk = recs[size_t(x.recording)].speaker;
      return !in(si.test_speakers, spk) && !in(si.val_speakers, spk);
    });
    out.push_back(std::move(si));
  }
  return out;
}

// ---- manifest ----

namespace {
nlohmann::json refs_json(const std::vector<IpuRef>& v, const std::vector<RecordingEntry>& e) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& r : v) a.push_back({e[size_t(r.recording)].id, r.ipu});
  return a;
}
}  // namespace

void write_manifest(const fs::path& dir, const CorpusConfig& cfg, const std::vector<RecordingEntry>& entries,
                    const std::vector<Split>& splits, const SplitOptions& split_opt,
                    const nlohmann::json& extra) {
  nlohmann::json recs = nlohmann::json::array();
  bool synthetic = false;
  for (const auto& e : entries) {
    recs.push_back({{"id", e.id},
                    {"speaker", e.speaker},
                    {"file", e.file},
                    {"ipus", e.ipus},
                    {"frames", e.frames},
                    {"synthetic", e.synthetic},
                    {"inputs", e.inputs}});
    if (!e.augments.empty()) recs.back()["augments"] = e.augments;
    if (e.has_f0_ref) recs.back()["f0_ref_hz"] = e.f0_ref_hz, recs.back()["voiced_frames"] = e.voiced_frames;
    synthetic = synthetic || e.synthetic;
  }
  nlohmann::json sp = nlohmann::json::object();
  for (const auto& s : splits) {
    nlohmann::json j = {{"train", refs_json(s.train, entries)},
                        {"val", refs_json(s.val, entries)},
                        {"test", refs_json(s.test, entries)}};
    if (s.name == "si") j["val_speakers"] = s.val_speakers, j["test_speakers"] = s.test_speakers;
    sp[s.name] = j;
  }
  nlohmann::json m = {{"format", "upperface-corpus"},
                      {"version", 1},
                      {"synthetic", synthetic},
                      {"config", cfg.to_json()},
                      {"split_seed", split_opt.seed},
                      {"recordings", recs},
                      {"splits", sp}};
  for (auto it = extra.begin(); it != extra.end(); ++it) m[it.key()] = *it;
  fs::create_directories(dir);
  detail::write_file_atomic(dir / "manifest.json", m.dump(1) + "\n");
}

void write_corpus(const fs::path& dir, const CorpusConfig& cfg, const std::vector<RecordingFeatures>& recs,
                  std::vector<RecordingEntry> entries, const SplitOptions& split_opt) {
  fs::create_directories(dir / "recordings");
  entries.resize(recs.size());
  for (size_t i = 0; i < recs.size(); ++i) {
    auto& e = entries[i];
    e.id = recs[i].id;
    e.speaker = recs[i].speaker;
    e.synthetic = recs[i].synthetic;
    e.augments = recs[i].augments;
    if (e.file.empty()) e.file = "recordings/" + recs[i].id + ".safetensors";
    e.ipus = int(recs[i].ipus.size());
    e.frames = 0;
    for (const auto& ip : recs[i].ipus) e.frames += ip.num_frames();
    e.has_f0_ref = recs[i].has_f0_ref;
    e.f0_ref_hz = recs[i].f0_ref_hz;
    e.voiced_frames = long(recs[i].voiced_f0_hz.size());
    write_recording(dir / e.file, cfg, recs[i]);
  }
  nlohmann::json extra = nlohmann::json::object();
  if (const auto refs = speaker_f0_refs(recs); !refs.empty()) extra["speakers"] = speaker_f0_refs_json(refs);
  write_manifest(dir, cfg, entries, make_splits(recs, split_opt), split_opt, extra);
}

Corpus Corpus::open(const fs::path& dir) {
  const fs::path mp = dir / "manifest.json";
  if (!fs::exists(mp)) throw FileError(dir, "not a corpus folder: manifest.json is missing");
  const nlohmann::json m = read_json_file(mp);
  return with_json_errors(mp, [&] { return from_manifest(dir, mp, m); });
}

Corpus Corpus::from_manifest(const fs::path& dir, const fs::path& mp, const nlohmann::json& m) {
  if (!m.is_object() || m.value("format", "") != "upperface-corpus")
    throw FileError(mp, "format is not 'upperface-corpus'");
  if (m.value("version", -1) != 1)
    throw FileError(mp, "corpus version " + m.value("version", nlohmann::json()).dump() +
                            " is not supported (this program reads version 1)");
  Corpus c;
  c.dir_ = dir;
  if (!m.contains("config")) throw FileError(mp, "missing 'config'");
  c.cfg_ = CorpusConfig::from_json(m["config"], mp);
  std::map<std::string, int> index;
  try {
    for (const auto& r : m.at("recordings")) {
      RecordingEntry e;
      e.id = r.at("id");
      e.speaker = r.at("speaker");
      e.file = r.at("file");
      e.ipus = r.at("ipus");
      e.frames = r.value("frames", 0L);
      e.synthetic = r.value("synthetic", false);
      e.inputs = r.value("inputs", nlohmann::json::object());
      e.augments = r.value("augments", "");
      if (r.contains("f0_ref_hz")) {
        e.has_f0_ref = true;
        e.f0_ref_hz = r.at("f0_ref_hz").get<double>();
        e.voiced_frames = r.value("voiced_frames", 0L);
      }
      if (index.count(e.id)) throw FileError(mp, "recording id '" + e.id + "' appears twice");
      index[e.id] = int(c.entries_.size());
      c.entries_.push_back(std::move(e));
    }
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(mp, std::string("malformed 'recordings': ") + e.what());
  }
  for (const auto& e : c.entries_) {
    if (e.file.find("..") != std::string::npos || fs::path(e.file).is_absolute())
      throw FileError(mp, "recording file '" + e.file + "' must be a path inside the corpus folder");
    auto rec = read_recording(dir / e.file, c.cfg_);
    if (rec.id != e.id)
      throw FileError(dir / e.file, "holds recording '" + rec.id + "', the manifest expects '" + e.id + "'");
    if (int(rec.ipus.size()) != e.ipus)
      throw FileError(dir / e.file, "has " + std::to_string(rec.ipus.size()) + " IPUs, the manifest says " +
                                        std::to_string(e.ipus));
    c.recs_.push_back(std::move(rec));
  }
  if (m.contains("speakers")) {
    try {
      for (auto it = m["speakers"].begin(); it != m["speakers"].end(); ++it) {
        SpeakerF0Ref r;
        r.f0_ref_hz = it->at("f0_ref_hz").get<double>();
        r.voiced_frames = it->value("voiced_frames", 0L);
        r.recordings = it->value("recordings", 0);
        if (!(r.f0_ref_hz > 0) || std::isinf(r.f0_ref_hz))
          throw FileError(mp, "speaker '" + it.key() + "' has F0 reference " + it->at("f0_ref_hz").dump() +
                                  ", expected a positive number of Hz");
        c.speaker_refs_[it.key()] = r;
      }
    } catch (const FileError&) {
      throw;
    } catch (const std::exception& e) {
      throw FileError(mp, std::string("malformed 'speakers': ") + e.what());
    }
    for (const auto& e : c.entries_)
      if (!c.speaker_refs_.count(e.speaker))
        throw FileError(
            mp, "'speakers' has no F0 reference for speaker '" + e.speaker + "' of recording '" + e.id + "'");
  }
  try {
    for (auto it = m.at("splits").begin(); it != m.at("splits").end(); ++it) {
      Split s;
      s.name = it.key();
      auto refs = [&](const char* part, std::vector<IpuRef>& out) {
        for (const auto& r : it->at(part)) {
          const std::string id = r.at(0);
          const int ipu = r.at(1);
          auto f = index.find(id);
          if (f == index.end())
            throw FileError(mp, "split " + s.name + " names unknown recording '" + id + "'");
          if (ipu < 0 || ipu >= c.entries_[size_t(f->second)].ipus)
            throw FileError(mp, "split " + s.name + " names IPU " + std::to_string(ipu) + " of '" + id +
                                    "', which has " + std::to_string(c.entries_[size_t(f->second)].ipus));
          out.push_back({f->second, ipu});
        }
      };
      refs("train", s.train);
      refs("val", s.val);
      refs("test", s.test);
      s.val_speakers = it->value("val_speakers", std::vector<std::string>{});
      s.test_speakers = it->value("test_speakers", std::vector<std::string>{});
      c.splits_.push_back(std::move(s));
    }
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(mp, std::string("malformed 'splits': ") + e.what());
  }
  return c;
}

bool Corpus::synthetic() const {
  return std::any_of(recs_.begin(), recs_.end(), [](const auto& r) { return r.synthetic; });
}

const Split& Corpus::split(const std::string& name) const {
  for (const auto& s : splits_)
    if (s.name == name) return s;
  throw Error("corpus " + dir_.string() + " has no '" + name + "' split" +
              (name == "si" ? " (SI needs at least three speakers, or speakers named at build time)" : ""));
}

long Corpus::num_ipus() const {
  long n = 0;
  for (const auto& r : recs_) n += long(r.ipus.size());
  return n;
}

const IpuFeatures& Corpus::ipu(const IpuRef& r) const {
  return recs_.at(size_t(r.recording)).ipus.at(size_t(r.ipu));
}

double Corpus::speaker_f0_ref_hz(const std::string& speaker) const {
  const auto it = speaker_refs_.find(speaker);
  if (it == speaker_refs_.end()) {
    require_f0_refs();
    throw FileError(dir_ / "manifest.json", "has no F0 reference for speaker '" + speaker + "'");
  }
  return it->second.f0_ref_hz;
}

void Corpus::require_f0_refs() const {
  if (speaker_refs_.empty())
    throw FileError(dir_ / "manifest.json",
                    "has no per-speaker F0 references, which an f0_relative model reads: rebuild with corpus "
                    "build (an incremental build adds them without recomputing the other features)");
}

std::vector<float> Corpus::ipu_f0(const IpuRef& r, bool f0_relative) const {
  const IpuFeatures& ip = ipu(r);
  if (!f0_relative) return ip.f0;
  NormParams p;
  p.f0_min_hz = cfg_.f0_min_hz;
  p.f0_max_hz = cfg_.f0_max_hz;
  p.f0_relative = true;
  p.f0_ref_hz = speaker_f0_ref_hz(recs_.at(size_t(r.recording)).speaker);
  const int L = cfg_.f0_frames_per_word;
  std::vector<float> out(ip.f0.size(), 0.f);
  for (int w = 0; w < ip.num_words(); ++w)
    for (int l = 0; l < ip.f0_len[size_t(w)]; ++l) {
      const size_t k = size_t(w) * L + size_t(l);
      out[k] = float(normalise_f0(denormalise_f0_absolute(ip.f0[k], p), p));
    }
  return out;
}

Batch Corpus::make_batch(std::span<const IpuRef> refs, bool f0_relative) const {
  int W = 1, T = 1;
  for (const auto& r : refs) W = std::max(W, ipu(r).num_words()), T = std::max(T, ipu(r).num_frames());
  const int L = cfg_.f0_frames_per_word, E = cfg_.text_dim, C = kNumChannels;
  Batch b;
  b.resize(int(refs.size()), W, L, E, T, C);
  for (size_t i = 0; i < refs.size(); ++i) {
    const auto& ip = ipu(refs[i]);
    const std::vector<float> f0 = ipu_f0(refs[i], f0_relative);
    const int nw = ip.num_words(), nt = ip.num_frames();
    for (int w = 0; w < nw; ++w) {
      const size_t bw = i * size_t(W) + size_t(w);
      b.word_mask[bw] = 1.f;
      b.word_pos[bw] = ip.word_pos[size_t(w)];
      for (int l = 0; l < ip.f0_len[size_t(w)]; ++l) {
        b.f0[bw * L + size_t(l)] = f0[size_t(w) * L + size_t(l)];
        b.f0_mask[bw * L + size_t(l)] = 1.f;
      }
      std::copy_n(ip.text.begin() + long(w) * E, E, b.text.begin() + long(bw) * E);
    }
    for (int t = 0; t < nt; ++t) b.frame_mask[i * size_t(T) + size_t(t)] = 1.f;
    for (int c = 0; c < C; ++c) {
      int32_t* tin = b.tokens_in.data() + (i * C + size_t(c)) * T;
      int32_t* tgt = b.targets.data() + (i * C + size_t(c)) * T;
      for (int t = 0; t < nt; ++t) {
        tgt[t] = ip.targets[size_t(c) * nt + size_t(t)];
        tin[t] = t == 0 ? cfg_.bins : ip.targets[size_t(c) * nt + size_t(t) - 1];
      }
    }
  }
  return b;
}

// ---- synthetic data ----

std::vector<RecordingFeatures> synthetic_recordings(const CorpusConfig& cfg, int speakers,
                                                    int recs_per_speaker, int ipus_per_rec, uint64_t seed) {
  const int L = cfg.f0_frames_per_word, E = cfg.text_dim, C = kNumChannels, V = cfg.bins;
  std::vector<RecordingFeatures> out;
  for (int s = 0; s < speakers; ++s)
    for (int r = 0; r < recs_per_speaker; ++r) {
      Rng rng(seed, uint64_t(s), uint64_t(r));
      RecordingFeatures rec;
      rec.speaker = "syn_s";
      rec.speaker += std::to_string(s);
      rec.id = rec.speaker + "_r";
      rec.id += std::to_string(r);
      rec.synthetic = true;
      const float speaker_pitch = 0.15f + 0.1f * float(s % 3);
      double t0 = 0;
      for (int k = 0; k < ipus_per_rec; ++k) {
        IpuFeatures ip;
        const int W = 2 + int(rng.below(uint64_t(std::max(1, std::min(cfg.max_words, 8) - 1))));
        float pos = 0;
        for (int w = 0; w < W; ++w) {
          std::string word = "w";
          word += std::to_string(rng.below(50));
          ip.words.push_back(std::move(word));
          const int len = 1 + int(rng.below(uint64_t(L)));
          const float level = speaker_pitch + 0.3f * float(rng.uniform());
          const float slope = float(rng.uniform() - 0.5) * 0.2f;
          for (int l = 0; l < L; ++l)
            ip.f0.push_back(l < len ? std::clamp(level + slope * float(l) / float(L), 0.f, 1.f) : 0.f);
          ip.f0_len.push_back(len);
          for (int e = 0; e < E; ++e) ip.text.push_back(rng.normal() * 0.5f);
          ip.word_pos.push_back(pos);
          pos += 1.0f + float(rng.below(4));
        }
        const int T = std::min(cfg.max_frames, int(std::ceil(pos)));
        ip.targets.resize(size_t(C) * T);
        ip.values.resize(size_t(T) * C);
        int w = 0;
        for (int t = 0; t < T; ++t) {
          while (w + 1 < W && ip.word_pos[size_t(w) + 1] <= float(t)) ++w;
          double mean = 0;
          for (int l = 0; l < ip.f0_len[size_t(w)]; ++l) mean += ip.f0[size_t(w) * L + size_t(l)];
          mean /= ip.f0_len[size_t(w)];
          for (int c = 0; c < C; ++c) {
            const double e = E > 0 ? ip.text[size_t(w) * E + size_t(c % E)] : 0.0;
            const double x = 0.5 + 0.45 * std::tanh(4.0 * (mean - 0.35) * (c % 2 ? -1 : 1) + 3.0 * e);
            ip.values[size_t(t) * C + size_t(c)] = float(x);
            ip.targets[size_t(c) * T + size_t(t)] = std::min(V - 1, int(std::floor(x * V)));
          }
        }
        ip.start_s = t0;
        ip.end_s = t0 + T / cfg.fps;
        t0 = ip.end_s + 0.5;
        rec.ipus.push_back(std::move(ip));
      }
      // Every real F0 frame counts as voiced (the contours have no unvoiced gaps).
      std::vector<float> voiced;
      NormParams np;
      np.f0_min_hz = cfg.f0_min_hz, np.f0_max_hz = cfg.f0_max_hz;
      for (const auto& ip : rec.ipus)
        for (int w = 0; w < ip.num_words(); ++w)
          for (int l = 0; l < ip.f0_len[size_t(w)]; ++l)
            voiced.push_back(float(denormalise_f0_absolute(ip.f0[size_t(w) * L + size_t(l)], np)));
      rec.set_voiced_f0(std::move(voiced));
      out.push_back(std::move(rec));
    }
  return out;
}

}  // namespace upperface::train
