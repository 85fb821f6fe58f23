// `corpus build`: turns recordings (audio, words, OpenFace CSV, optional per-word embeddings)
// into the on-disk training corpus (corpus.hpp), incrementally and in parallel.
//
//   auto list = upperface::train::read_recordings_list("recordings.json");
//   upperface::train::BuildOptions opt;  opt.cfg.text_dim = npy_columns(list[0].embeddings);
//   auto report = upperface::train::build_corpus(list, "corpus/", opt, progress);
//
// Recordings list (JSON): {"recordings": [{"speaker": "s1", "id": "s1_a", "audio": "a.wav",
// "words": "a.TextGrid", "openface": "a.csv", "embeddings": "a.npy"}, ...]} (or the bare array);
// paths relative to the list's folder; "embeddings" optional; "synthetic": true marks ground
// truth made by a generator (the corpus and every model trained on it are then labelled synthetic).
#pragma once
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include "upperface/base/comm.hpp"
#include "upperface/base/progress.hpp"
#include "upperface/text/embeddings.hpp"
#include "upperface/train/corpus.hpp"

namespace upperface::train {

struct RecordingSource {
  std::string speaker, id;
  std::filesystem::path audio, words, openface, embeddings;  // embeddings may be empty
  bool synthetic = false;  // "synthetic": true in the list: the OpenFace ground truth was generated
  // "augments": the id of another listed recording of the same speaker whose audio and words this
  // one shares, with other ground truth (another draw of a generator): training data only. Such a
  // recording goes to the training set of a split when its original does, and never to validation
  // or test (corpus.hpp, make_splits). Empty: an original recording.
  std::string augments;
};

// Throws FileError naming the list and the entry on a missing key, a duplicate id, an id that is
// not a plain file name, a listed file that does not exist, or an "augments" that does not name
// an original recording of the same speaker.
std::vector<RecordingSource> read_recordings_list(const std::filesystem::path& list);

// A per-word embedding file (read by upperface/text/precomputed_embeddings.hpp): NumPy .npy, float32 or
// float64, C order, [N, E] with one row per non-silence word of the word tier, optionally one more
// row: the embedding of ",". Returns E.
long npy_columns(const std::filesystem::path& path);

struct BuildOptions {
  CorpusConfig cfg;  // text_dim must match the embedding files (0: no text input)
  SplitOptions split;
  std::string words_tier = "words";
  int threads = 2;
  bool force = false;  // rebuild every recording even if its inputs are unchanged
  // Used for recordings without an embeddings file (when cfg.text_dim > 0); may be null.
  const WordEmbeddings* embeddings = nullptr;
};

struct BuildReport {
  int built = 0, reused = 0;
  int f0_refs_added = 0;  // reused recordings cached without F0 references: F0 tracked again for them
  long ipus = 0;
  long skipped_ipus = 0;  // IPUs beyond the end of the OpenFace ground truth
  std::vector<std::pair<std::string, std::string>> failed;  // recording id, error
};

// The features of one recording (what `build_corpus` caches). Throws on any bad input.
RecordingFeatures extract_recording(const RecordingSource& src, const BuildOptions& opt,
                                    long* skipped_ipus = nullptr);

// The f0_relative references of a recording cached without them: F0 tracked again from its audio
// (nothing else recomputed). Throws FileError naming the audio.
void add_f0_reference(RecordingFeatures& rec, const RecordingSource& src, const CorpusConfig& cfg);

// Builds or updates the corpus in `out`: recordings whose input files (size and mtime) and build
// config are unchanged since the last build are reused (their F0 references added when the cache
// predates them); the manifest gets every recording's and speaker's F0 reference; a recording
// that fails is reported in the result and in the manifest's "failed" list and skipped. Throws
// Error when none succeeds.
// Progress: one unit per recording; Interrupted when progress.stop is set (finished recordings
// are kept and reused by the next build).
// Under MPI (`comm` of several ranks) rank r builds the recordings of its contiguous share of the
// list (share_of), every rank learns every outcome, and rank 0 reads the others' recording files
// back from `out` (a folder every rank sees) and writes the manifest: the corpus is byte for byte
// the one a single process builds. Every rank throws the same Error or Interrupted; the report's
// ipus count, on ranks other than 0, is that of their own share.
BuildReport build_corpus(const std::vector<RecordingSource>& list, const std::filesystem::path& out,
                         const BuildOptions& opt, const Progress& progress = {},
                         const Comm& comm = single_process());

}  // namespace upperface::train
