// The demo corpus: CMU ARCTIC prompts spoken by espeak-ng voices, each voice a speaker with its own
// synthetic visual-prosody habits, turned into a training corpus (corpus.hpp) in one call.
//
//   auto prompts = upperface::read_arctic_prompts("assets/cmuarctic.data");
//   upperface::train::DemoCorpusOptions opt;              // 8 speakers, every prompt, 2 jobs
//   opt.embeddings = &table;                              // the built-in GloVe table
//   auto rep = upperface::train::build_demo_corpus(prompts, "demo-corpus/", opt, synth_progress,
//                                                  build_progress);
//
// Layout (everything generated is SYNTHETIC: speech from espeak-ng, ground truth from the rules):
//   DIR/source/<speaker>/speaker.json           the speaker: voice, pitch, rate, generator parameters
//   DIR/source/<speaker>/<prompt>.wav           espeak-ng speech (22050 Hz)
//   DIR/source/<speaker>/<prompt>.TextGrid      espeak-ng word timings (tier "words")
//   DIR/source/<speaker>/<prompt>.gt.csv        synthetic ground truth (curves CSV, synthetic = 1)
//   DIR/source/<speaker>/<prompt>.g<k>.gt.csv   with gesture_draws > 1: draws k = 2.. by other
//                                               gesture speakers (training-only copies)
//   DIR/source/recordings.json                  the recordings list `corpus build` reads
//   DIR/manifest.json, DIR/recordings/          the corpus, with a "demo" block naming the speakers
#pragma once
#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "upperface/base/progress.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/arctic.hpp"
#include "upperface/text/embeddings.hpp"
#include "upperface/train/corpus_build.hpp"

namespace upperface::train {

// One speaker of the demo corpus: an espeak-ng voice and a synthetic-gesture style.
struct DemoSpeaker {
  std::string id;  // "s01-us-m3": a file name
  Voice voice;     // language, variant, pitch, rate, range
  std::string style;
  uint64_t speaker_seed = 0;  // make_speaker(style, speaker_seed): amplitudes, latencies, base rates
};

inline constexpr int kMaxDemoSpeakers = 12;

// The first `n` (1..kMaxDemoSpeakers) speakers of the fixed table: languages, gender variants,
// pitch and rate all differ. Throws Error for n outside 1..12.
std::vector<DemoSpeaker> demo_speakers(int n);
// The speakers of the table with these ids, in this order (a check corpus of voices the default
// corpus does not have, e.g. s09..s12), their gesture speaker seeds moved by `speaker_seed_offset`
// (0: the table's own, so a speaker is the same gesture speaker in every corpus; N: new gesture
// speakers with the same voices). Throws Error for an unknown or repeated id.
std::vector<DemoSpeaker> demo_speakers(const std::vector<std::string>& ids, uint64_t speaker_seed_offset = 0);

struct DemoCorpusOptions {
  int speakers = 8;
  // When not empty: these speakers of the table instead of the first `speakers`.
  std::vector<std::string> speaker_ids;
  uint64_t speaker_seed_offset = 0;  // added to every gesture speaker seed (demo_speakers)
  int prompts = 0;                   // the first N prompts; 0: all of them
  int jobs = 2;        // worker threads; each synthesises in a child process of its own (synth.hpp)
  uint64_t seed = 1;   // per-recording gesture seeds and the splits
  // Ground truths per utterance (1..16). k > 1 adds, for every utterance, the generator's curves for
  // the same speech and words by another gesture speaker (a style and speaker seed drawn per
  // utterance and k), as a training-only recording "<id>_g<k>" that augments "<id>"
  // (corpus_build.hpp): with a handful of speakers a model could otherwise tie a voice to its one
  // gesture speaker's rest levels and amplitudes, which no input tells on an unseen speaker.
  int gesture_draws = 1;
  bool force = false;  // regenerate every source file and rebuild every corpus recording
  // SI split: test speakers (2 by default when there are 4+ speakers) and one validation speaker,
  // taken from the end of the speaker list; empty: that default.
  std::vector<std::string> si_test_speakers, si_val_speakers;
  const WordEmbeddings* embeddings = nullptr;  // required: the corpus's text input (text_dim = its dim)
  CorpusConfig cfg;                            // fps, bins, ...; text_dim and text_embedding are set here
};

struct DemoCorpusReport {
  int generated = 0, reused = 0;                            // source utterances
  double speech_s = 0;                                      // audio in the source folder (all items)
  std::vector<std::pair<std::string, std::string>> failed;  // recording id, error (synthesis)
  BuildReport build;                                        // the corpus build
  std::vector<std::string> si_val_speakers, si_test_speakers;
};

// Generates the missing source utterances (every item whose files or speaker changed), then
// builds the corpus incrementally. A failing item is reported and skipped. `synthesis` gets one
// unit per utterance, `build` one per corpus recording; both honour `stop` (Interrupted; what is
// finished stays and is reused by the next call). Throws Error when nothing could be made.
DemoCorpusReport build_demo_corpus(const std::vector<Prompt>& prompts, const std::filesystem::path& out,
                                   const DemoCorpusOptions& options, const Progress& synthesis = {},
                                   const Progress& build = {});

}  // namespace upperface::train
