// The on-disk training corpus: cached per-IPU features (per-word F0, embeddings, target tokens),
// a JSON manifest with speaker and recording ids, and the SD / SI splits.
//
//   DIR/manifest.json                 format "upperface-corpus", version 1 (docs/formats/corpus.md),
//                                     with every recording's and speaker's F0 reference
//   DIR/recordings/<id>.safetensors   one file per recording, every IPU of it concatenated
//
//   auto corpus = upperface::train::Corpus::open("corpus/");
//   auto split = corpus.split("sd");                      // train / val / test IPU lists
//   Batch b = corpus.make_batch({split.train.begin(), split.train.begin() + 32});
#pragma once
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <span>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/model/batch.hpp"

namespace upperface::train {

// What every feature was computed with (stored in the manifest; a model trained on the corpus
// copies these into its config).
struct CorpusConfig {
  double fps = 24.0;
  int bins = 64;
  int f0_frames_per_word = 100;
  double f0_hop_s = 0.005;
  int max_words = 64;
  int max_frames = 124;
  int text_dim = 768;
  std::string text_embedding;  // the embedding source's name ("precomputed" for per-word vectors)
  double f0_min_hz = 50.0, f0_max_hz = 550.0, au_max = 5.0, rot_range_rad = 0.5;
  double ipu_pause_s = 0.2;

  nlohmann::json to_json() const;
  static CorpusConfig from_json(const nlohmann::json& j, const std::filesystem::path& source);
};

// One IPU's cached features. W words, T frames, L = f0_frames_per_word, E = text_dim.
struct IpuFeatures {
  double start_s = 0, end_s = 0;   // in the recording
  std::vector<std::string> words;  // W labels ("," for a short pause)
  std::vector<float> f0;           // [W,L] normalised F0, 0 after each word's f0_len
  std::vector<int> f0_len;         // [W]   real F0 frames per word (>= 1)
  std::vector<float> text;         // [W,E]
  std::vector<float> word_pos;     // [W]   word start in frames from the IPU start
  std::vector<int32_t> targets;    // [C,T] tokens 0..bins-1
  std::vector<float> values;       // [T,C] the normalised [0,1] values the tokens quantise
  int num_words() const { return int(words.size()); }
  int num_frames() const { return int(values.size() / kNumChannels); }
};

struct RecordingFeatures {
  std::string id, speaker;
  bool synthetic = false;  // ground truth made by a generator, not measured
  std::string augments;    // training-only copy of this recording id (corpus_build.hpp); empty: original
  std::vector<IpuFeatures> ipus;
  // The f0_relative references' data: the raw F0 (Hz) of every voiced frame of the recording, and
  // their median (kF0RefFallbackHz with none). has_f0_ref is false for a recording file written
  // without them (an incremental `corpus build` adds them).
  bool has_f0_ref = false;
  double f0_ref_hz = 0.0;
  std::vector<float> voiced_f0_hz;
  void set_voiced_f0(std::vector<float> voiced_hz);  // sets all three
};

// Writes/reads recordings/<id>.safetensors; every shape is checked against `cfg` on read.
void write_recording(const std::filesystem::path& path, const CorpusConfig& cfg,
                     const RecordingFeatures& rec);
RecordingFeatures read_recording(const std::filesystem::path& path, const CorpusConfig& cfg);

// One IPU of the corpus: recording index (in manifest order) and IPU index in that recording.
struct IpuRef {
  int recording = 0, ipu = 0;
  bool operator==(const IpuRef&) const = default;
};

struct Split {
  std::string name;  // "sd" or "si"
  std::vector<IpuRef> train, val, test;
  std::vector<std::string> val_speakers, test_speakers;  // SI only
};

struct SplitOptions {
  uint64_t seed = 1;
  // SI: speakers held out for validation / test; empty: drawn with `seed` (10 % each, at least one,
  // when there are at least three speakers).
  std::vector<std::string> si_val_speakers, si_test_speakers;
};

// SD: all IPUs shuffled with the seed, 80/10/10. SI: whole speakers held out. Throws Error when a
// named speaker is unknown. Both are drawn over the original recordings alone, so that adding
// augmenting copies changes no original's split; an augmenting copy's IPU then joins the training
// set when its original's IPU is in it (SD) or its speaker trains (SI), and no other set.
std::vector<Split> make_splits(const std::vector<RecordingFeatures>& recs, const SplitOptions& opt);

// Per recording, what the manifest records besides the features (for incremental builds).
struct RecordingEntry {
  std::string id, speaker, file;  // file relative to the corpus folder
  std::string augments;           // RecordingFeatures::augments
  int ipus = 0;
  long frames = 0;
  bool synthetic = false;
  nlohmann::json inputs = nlohmann::json::object();  // input files with size and mtime
  // f0_ref_hz: the recording's median voiced F0 (Hz), when has_f0_ref.
  bool has_f0_ref = false;
  double f0_ref_hz = 0.0;
  long voiced_frames = 0;
};

// A speaker's f0_relative reference: the median raw F0 over the voiced frames of all its recordings.
struct SpeakerF0Ref {
  double f0_ref_hz = 0.0;
  long voiced_frames = 0;
  int recordings = 0;
};
// Per speaker, from recordings that all have their references (has_f0_ref); empty when one lacks it.
std::map<std::string, SpeakerF0Ref> speaker_f0_refs(const std::vector<RecordingFeatures>& recs);
nlohmann::json speaker_f0_refs_json(const std::map<std::string, SpeakerF0Ref>& refs);

// Whether a model config (`__metadata__.config` of either architecture) reads the relative F0 form.
bool reads_f0_relative(const nlohmann::json& model_config);

class Corpus {
 public:
  // Reads the manifest and every recording file; throws FileError naming the file and the problem.
  static Corpus open(const std::filesystem::path& dir);

  const std::filesystem::path& dir() const { return dir_; }
  const CorpusConfig& config() const { return cfg_; }
  const std::vector<RecordingEntry>& entries() const { return entries_; }
  const std::vector<RecordingFeatures>& recordings() const { return recs_; }
  bool synthetic() const;                             // any recording's ground truth is synthetic
  const Split& split(const std::string& name) const;  // throws Error for an unknown split
  const std::vector<Split>& splits() const { return splits_; }
  long num_ipus() const;
  const IpuFeatures& ipu(const IpuRef& r) const;

  // The IPUs as one batch padded to the longest (tokens_in = BOS, then targets shifted right). With
  // f0_relative, the F0 is in the relative form computed with the speaker's reference (ipu_f0).
  Batch make_batch(std::span<const IpuRef> refs, bool f0_relative = false) const;

  // f0_relative: whether the manifest holds every speaker's reference; a speaker's reference (Hz).
  // speaker_f0_ref_hz throws FileError naming the manifest ("rebuild with corpus build") when absent.
  bool has_f0_refs() const { return !speaker_refs_.empty(); }
  const std::map<std::string, SpeakerF0Ref>& speaker_refs() const { return speaker_refs_; }
  double speaker_f0_ref_hz(const std::string& speaker) const;
  // Throws that FileError unless every speaker has a reference (what an f0_relative model checks first).
  void require_f0_refs() const;
  // An IPU's F0 [W,L] in the form a model reads: as cached (absolute), or relative to its speaker's
  // reference, recomputed from the Hz the absolute form holds exactly. Padding stays 0.
  std::vector<float> ipu_f0(const IpuRef& r, bool f0_relative) const;

 private:
  static Corpus from_manifest(const std::filesystem::path& dir, const std::filesystem::path& manifest,
                              const nlohmann::json& m);

  std::filesystem::path dir_;
  CorpusConfig cfg_;
  std::vector<RecordingEntry> entries_;
  std::vector<RecordingFeatures> recs_;
  std::vector<Split> splits_;
  std::map<std::string, SpeakerF0Ref> speaker_refs_;
};

// Writes recording files and the manifest (atomically, manifest last). `entries` parallels `recs`
// (its `file` is filled in when empty).
void write_corpus(const std::filesystem::path& dir, const CorpusConfig& cfg,
                  const std::vector<RecordingFeatures>& recs, std::vector<RecordingEntry> entries,
                  const SplitOptions& split_opt);
// The manifest alone (the recording files already written); `extra` keys are added to it (a
// "speakers" key from speaker_f0_refs_json holds the per-speaker F0 references).
void write_manifest(const std::filesystem::path& dir, const CorpusConfig& cfg,
                    const std::vector<RecordingEntry>& entries, const std::vector<Split>& splits,
                    const SplitOptions& split_opt, const nlohmann::json& extra = nlohmann::json::object());

// Synthetic recordings for tests and benchmarks (labelled synthetic): random F0 contours and
// embeddings, and targets that are a fixed function of the current word's F0 and embedding, so
// that a model can learn them.
std::vector<RecordingFeatures> synthetic_recordings(const CorpusConfig& cfg, int speakers,
                                                    int recordings_per_speaker, int ipus_per_recording,
                                                    uint64_t seed);

}  // namespace upperface::train
