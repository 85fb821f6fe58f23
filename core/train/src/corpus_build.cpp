// `corpus build`: feature extraction per recording, the recordings list, .npy embeddings, and the
// incremental parallel build (see upperface/train/corpus_build.hpp).
#include "upperface/train/corpus_build.hpp"

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <mutex>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/comm.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/formats/openface.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/text/ipu.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

namespace upperface::train {

namespace fs = std::filesystem;

// ---- recordings list ----

std::vector<RecordingSource> read_recordings_list(const fs::path& list) {
  nlohmann::json j = parse_json(read_file_bytes(list, size_t(64) << 20), list);
  if (j.is_object() && j.contains("recordings")) j = j["recordings"];
  if (!j.is_array()) throw FileError(list, "expected {\"recordings\": [...]} or an array of recordings");
  const fs::path base = list.parent_path();
  std::vector<RecordingSource> out;
  std::map<std::string, int> ids;
  for (size_t i = 0; i < j.size(); ++i) {
    const auto& e = j[i];
    const std::string where = "recording " + std::to_string(i + 1);
    auto str = [&](const char* key, bool required) -> std::string {
      if (!e.is_object()) throw FileError(list, where + " is not an object");
      if (!e.contains(key)) {
        if (required) throw FileError(list, where + " has no \"" + key + "\"");
        return {};
      }
      if (!e[key].is_string() || e[key].get<std::string>().empty())
        throw FileError(list, where + ": \"" + key + "\" must be a non-empty string");
      return e[key].get<std::string>();
    };
    RecordingSource r;
    r.speaker = str("speaker", true);
    r.id = str("id", true);
    if (r.id.find_first_of("/\\") != std::string::npos || r.id == "." || r.id == "..")
      throw FileError(list, where + ": id '" + r.id + "' must be usable as a file name");
    if (ids.count(r.id)) throw FileError(list, where + ": id '" + r.id + "' is used twice");
    ids[r.id] = 1;
    auto path = [&](const char* key, bool required) -> fs::path {
      const std::string s = str(key, required);
      if (s.empty()) return {};
      fs::path p = fs::path(s).is_absolute() ? fs::path(s) : base / s;
      if (!fs::exists(p))
        throw FileError(list,
                        where + " ('" + r.id + "'): " + key + " file " + p.string() + " does not exist");
      return p;
    };
    r.audio = path("audio", true);
    r.words = path("words", true);
    r.openface = path("openface", true);
    r.embeddings = path("embeddings", false);
    if (e.contains("synthetic")) {
      if (!e["synthetic"].is_boolean())
        throw FileError(list, where + ": \"synthetic\" must be true or false");
      r.synthetic = e["synthetic"].get<bool>();
    }
    r.augments = str("augments", false);
    out.push_back(std::move(r));
  }
  if (out.empty()) throw FileError(list, "lists no recordings");
  for (const auto& r : out) {
    if (r.augments.empty()) continue;
    const auto o = std::find_if(out.begin(), out.end(), [&](const RecordingSource& x) { return x.id == r.augments; });
    if (o == out.end() || !o->augments.empty() || o->speaker != r.speaker)
      throw FileError(list, "recording '" + r.id + "' augments '" + r.augments +
                                "', which is not an original recording of speaker '" + r.speaker + "' in the list");
  }
  return out;
}

long npy_columns(const fs::path& path) { return read_npy_matrix(path).cols; }

// ---- features of one recording ----

namespace {
F0Options corpus_f0_options(const CorpusConfig& cfg) {
  F0Options fo;
  fo.hop_s = cfg.f0_hop_s;
  fo.min_hz = cfg.f0_min_hz;
  fo.max_hz = cfg.f0_max_hz;
  return fo;
}
}  // namespace

void add_f0_reference(RecordingFeatures& rec, const RecordingSource& src, const CorpusConfig& cfg) {
  const Audio audio = read_audio(src.audio);
  try {
    rec.set_voiced_f0(voiced_f0_hz(track_f0(audio, corpus_f0_options(cfg))));
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(src.audio, e.what());
  }
}

RecordingFeatures extract_recording(const RecordingSource& src, const BuildOptions& opt, long* skipped) {
  const CorpusConfig& cfg = opt.cfg;
  const int L = cfg.f0_frames_per_word, E = cfg.text_dim, C = kNumChannels, V = cfg.bins;
  RecordingFeatures rec;
  rec.id = src.id;
  rec.speaker = src.speaker;
  rec.synthetic = src.synthetic;
  rec.augments = src.augments;

  const Tier words = read_words(src.words, opt.words_tier);
  IpuOptions io;
  io.min_pause_s = cfg.ipu_pause_s;
  io.fps = cfg.fps;
  io.max_frames = cfg.max_frames;
  io.max_words = cfg.max_words;
  std::vector<Ipu> ipus;
  try {
    ipus = segment_ipus(words, io);
  } catch (const FileError&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(src.words, e.what());
  }
  if (ipus.empty()) throw FileError(src.words, "has no words in tier '" + opt.words_tier + "'");

  std::vector<float> f0;
  {
    const Audio audio = read_audio(src.audio);
    try {
      const F0Track track = track_f0(audio, corpus_f0_options(cfg));
      rec.set_voiced_f0(voiced_f0_hz(track));
      const auto hz = interpolate_f0(track, cfg.f0_min_hz, cfg.f0_max_hz);
      NormParams np{cfg.f0_min_hz, cfg.f0_max_hz, cfg.au_max, cfg.rot_range_rad};  // absolute form
      f0.resize(hz.size());
      for (size_t i = 0; i < hz.size(); ++i) f0[i] = float(normalise_f0(hz[i], np));
    } catch (const FileError&) {
      throw;
    } catch (const std::exception& e) {
      throw FileError(src.audio, e.what());
    }
  }
  if (f0.empty()) throw FileError(src.audio, "no F0 frames");

  OpenFaceOptions oo;
  oo.fps = cfg.fps;
  const OpenFaceData of = read_openface(src.openface, oo);  // rotations centred by their median
  const NormParams np{cfg.f0_min_hz, cfg.f0_max_hz, cfg.au_max, cfg.rot_range_rad};

  long word_count = 0;  // non-silence intervals: what a per-word vector file has one row for
  for (const auto& iv : words.items) word_count += is_silence_label(iv.label) ? 0 : 1;
  std::unique_ptr<PrecomputedEmbeddings> precomputed;
  const WordEmbeddings* source = nullptr;
  if (E > 0) {
    if (!src.embeddings.empty()) {
      precomputed = std::make_unique<PrecomputedEmbeddings>(src.embeddings, word_count);
      if (precomputed->dim() != E)
        throw FileError(src.embeddings, "embeddings have " + std::to_string(precomputed->dim()) +
                                            " columns, the corpus uses text_dim " + std::to_string(E));
      source = precomputed.get();
    } else if (opt.embeddings) {
      if (opt.embeddings->dim() != E)
        throw Error("the embedding table has dim " + std::to_string(opt.embeddings->dim()) +
                    ", the corpus uses text_dim " + std::to_string(E));
      source = opt.embeddings;
    } else {
      throw FileError(src.words,
                      "recording '" + src.id + "' has no embeddings file and no embedding table was given");
    }
  }

  for (const Ipu& ipu : ipus) {
    IpuFeatures f;
    f.start_s = ipu.start_s;
    f.end_s = ipu.end_s;
    const int T = int(ipu_frames(ipu.duration_s(), cfg.fps));
    // Ground truth must cover the IPU (OpenFace curves at cfg.fps, frame k at k / fps).
    const long last = std::lround((ipu.start_s + double(T - 1) / cfg.fps) * cfg.fps);
    if (last >= of.curves.frames() + 1) {
      if (skipped) ++*skipped;
      continue;
    }
    const auto refs = word_refs(ipu, words);
    Eigen::MatrixXf table;
    if (source) table = source->embed(refs);  // (W, E)
    for (size_t w = 0; w < ipu.words.size(); ++w) {
      const auto& iv = ipu.words[w];
      f.words.push_back(iv.label);
      f.word_pos.push_back(float((iv.start_s - ipu.start_s) * cfg.fps));
      const long i0 = std::lround(iv.start_s / cfg.f0_hop_s);
      const int n = int(std::clamp<long>(std::lround(iv.duration_s() / cfg.f0_hop_s), 1, L));
      f.f0_len.push_back(n);
      for (int i = 0; i < L; ++i)
        f.f0.push_back(i < n ? f0[size_t(std::clamp<long>(i0 + i, 0, long(f0.size()) - 1))] : 0.f);
      for (int e = 0; e < E; ++e) f.text.push_back(table(long(w), e));
    }
    f.targets.resize(size_t(C) * T);
    f.values.resize(size_t(T) * C);
    for (int t = 0; t < T; ++t) {
      const long k = std::clamp<long>(std::lround((ipu.start_s + double(t) / cfg.fps) * cfg.fps), 0,
                                      of.curves.frames() - 1);
      for (int c = 0; c < C; ++c) {
        // Rotations are already centred on the recording's median (read_openface).
        const double x = normalise(channel_at(c), of.curves.values(k, c), 0.0, np);
        f.values[size_t(t) * C + size_t(c)] = float(x);
        f.targets[size_t(c) * T + size_t(t)] = quantise(x, V);
      }
    }
    rec.ipus.push_back(std::move(f));
  }
  if (rec.ipus.empty())
    throw FileError(src.openface, "covers none of the recording's IPUs (the ground truth ends at " +
                                      std::to_string(of.curves.duration_s()) + " s)");
  return rec;
}

// ---- the build ----

namespace {
nlohmann::json file_stamp(const fs::path& p) {
  if (p.empty()) return nullptr;
  std::error_code ec;
  const auto size = fs::file_size(p, ec);
  const auto mt = fs::last_write_time(p, ec);
  return {{"path", fs::absolute(p).lexically_normal().string()},
          {"size", ec ? 0 : size},
          {"mtime_ns", std::chrono::duration_cast<std::chrono::nanoseconds>(mt.time_since_epoch()).count()}};
}
}  // namespace

BuildReport build_corpus(const std::vector<RecordingSource>& list, const fs::path& out,
                         const BuildOptions& opt, const Progress& progress, const Comm& comm) {
  if (opt.threads < 1 || opt.threads > 256) throw UsageError("--threads must be 1..256");
  fs::create_directories(out / "recordings");
  const nlohmann::json cfg_json = opt.cfg.to_json();
  // What the previous build recorded, to skip recordings whose inputs did not change.
  std::map<std::string, nlohmann::json> previous;
  if (fs::exists(out / "manifest.json") && !opt.force) {
    try {
      auto m = nlohmann::json::parse(read_file_bytes(out / "manifest.json"));
      if (m.value("config", nlohmann::json()) == cfg_json)
        for (const auto& r : m.at("recordings")) previous[r.at("id")] = r;
    } catch (const std::exception&) {
      previous.clear();  // an unreadable old manifest: rebuild everything
    }
  }
  const size_t n = list.size();
  std::vector<RecordingFeatures> recs(n);
  std::vector<RecordingEntry> entries(n);
  std::vector<std::string> errors(n);
  std::vector<int> reused(n, 0), refs_added(n, 0);
  std::vector<long> skipped(n, 0);
  for (size_t i = 0; i < n; ++i) {
    const auto& src = list[i];
    auto& e = entries[i];
    e.id = src.id;
    e.speaker = src.speaker;
    e.synthetic = src.synthetic;
    e.augments = src.augments;
    e.file = "recordings/" + src.id + ".safetensors";
    e.inputs = {{"audio", file_stamp(src.audio)},       {"words", file_stamp(src.words)},
                {"openface", file_stamp(src.openface)}, {"embeddings", file_stamp(src.embeddings)},
                {"words_tier", opt.words_tier},         {"synthetic", src.synthetic}};
  }
  // What the manifest records of a recording's features.
  auto describe_features = [&](size_t i) {
    auto& e = entries[i];
    e.ipus = int(recs[i].ipus.size());
    e.frames = 0;
    for (const auto& ip : recs[i].ipus) e.frames += ip.num_frames();
    e.has_f0_ref = recs[i].has_f0_ref;
    e.f0_ref_hz = recs[i].f0_ref_hz;
    e.voiced_frames = long(recs[i].voiced_f0_hz.size());
  };
  // Under MPI each rank builds its contiguous share of the list (all of it alone).
  const Share mine = share_of(long(n), comm.rank(), comm.size());
  const long my_count = mine.end - mine.begin;
  std::atomic<long> done{0};
  std::mutex report_mutex;
  // A recording's failure is recorded in errors[i], not thrown: the others still build.
  parallel_for(size_t(my_count), opt.threads, [&](size_t k) {
    if (progress.stop_requested()) return;
    const size_t i = size_t(mine.begin) + k;
    const auto& src = list[i];
    const auto& e = entries[i];
    try {
      auto prev = previous.find(src.id);
      bool ok = false;
      if (prev != previous.end() && prev->second.value("inputs", nlohmann::json()) == e.inputs &&
          prev->second.value("speaker", "") == src.speaker && fs::exists(out / e.file)) {
        try {
          recs[i] = read_recording(out / e.file, opt.cfg);
          skipped[i] = prev->second.value("skipped_ipus", 0L);
          reused[i] = 1;
          ok = true;
        } catch (const std::exception&) {
          ok = false;  // a damaged cache file is rebuilt
        }
        if (ok && !recs[i].has_f0_ref) {  // cached before the F0 references: track F0 only
          add_f0_reference(recs[i], src, opt.cfg);
          write_recording(out / e.file, opt.cfg, recs[i]);
          refs_added[i] = 1;
        }
      }
      if (!ok) {
        recs[i] = extract_recording(src, opt, &skipped[i]);
        write_recording(out / e.file, opt.cfg, recs[i]);
      }
      recs[i].augments = src.augments;  // the list says it (the cache file need not)
      describe_features(i);
    } catch (const std::exception& ex) {
      errors[i] = describe(ex);
    }
    const long d = ++done;
    std::lock_guard<std::mutex> lock(report_mutex);
    progress(d, my_count, src.id);
  });
  // Every rank stops when one was asked to (the same Interrupted everywhere).
  if (comm.any(progress.stop_requested() && done.load() < my_count)) throw Interrupted{};
  if (comm.size() > 1) {
    // Every rank learns every recording's outcome; rank 0 reads the others' recording files back
    // (the corpus folder is shared), so its manifest is the one a single process writes.
    nlohmann::json outcome = nlohmann::json::array();
    for (long i = mine.begin; i < mine.end; ++i)
      outcome.push_back({errors[size_t(i)], reused[size_t(i)], refs_added[size_t(i)], skipped[size_t(i)]});
    size_t i = 0;
    for (const auto& blob : comm.allgather(outcome.dump()))
      for (const auto& o : nlohmann::json::parse(blob)) {
        errors[i] = o[0].get<std::string>();
        reused[i] = o[1].get<int>();
        refs_added[i] = o[2].get<int>();
        skipped[i] = o[3].get<long>();
        ++i;
      }
    if (i != n)
      throw Error("corpus build: the ranks reported " + std::to_string(i) + " of " + std::to_string(n) +
                  " recordings");
    if (comm.rank() == 0)
      for (size_t j = 0; j < n; ++j)
        if (errors[j].empty() && (long(j) < mine.begin || long(j) >= mine.end)) {
          recs[j] = read_recording(out / entries[j].file, opt.cfg);
          recs[j].augments = list[j].augments;
          describe_features(j);
        }
  }

  BuildReport rep;
  std::vector<RecordingFeatures> good;
  std::vector<RecordingEntry> good_entries;
  nlohmann::json failed = nlohmann::json::array(), skipped_json = nlohmann::json::object();
  for (size_t i = 0; i < n; ++i) {
    if (!errors[i].empty()) {
      rep.failed.push_back({list[i].id, errors[i]});
      failed.push_back({{"id", list[i].id}, {"speaker", list[i].speaker}, {"error", errors[i]}});
      continue;
    }
    (reused[i] ? rep.reused : rep.built)++;
    rep.f0_refs_added += refs_added[i];
    rep.ipus += long(recs[i].ipus.size());
    rep.skipped_ipus += skipped[i];
    good.push_back(std::move(recs[i]));
    good_entries.push_back(entries[i]);
  }
  if (good.empty())
    throw Error("corpus build: every recording failed; the first: " + failed[0]["id"].get<std::string>() +
                ": " + failed[0]["error"].get<std::string>());
  if (comm.rank() != 0) return rep;  // rank 0 writes the manifest
  nlohmann::json extra = {{"failed", failed}, {"speakers", speaker_f0_refs_json(speaker_f0_refs(good))}};
  // The skipped-IPU count per recording (reused by the next incremental build).
  write_manifest(out, opt.cfg, good_entries, make_splits(good, opt.split), opt.split, extra);
  {
    // Record skipped_ipus per recording in the manifest (kept beside each entry).
    auto m = nlohmann::json::parse(read_file_bytes(out / "manifest.json"));
    size_t k = 0;
    for (size_t i = 0; i < n; ++i)
      if (errors[i].empty()) m["recordings"][k++]["skipped_ipus"] = skipped[i];
    write_file_atomic(out / "manifest.json", m.dump(1) + "\n");
  }
  // Files of recordings no longer listed are removed so the folder matches its manifest.
  std::map<std::string, int> keep;
  for (const auto& e : good_entries) keep[fs::path(e.file).filename().string()] = 1;
  for (const auto& f : fs::directory_iterator(out / "recordings"))
    if (f.path().extension() == ".safetensors" && !keep.count(f.path().filename().string()))
      fs::remove(f.path());
  return rep;
}

}  // namespace upperface::train
