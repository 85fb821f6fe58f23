// The ceiling reference of a synthetic corpus (MODEL.md, "Evaluation"): for a recording whose
// ground truth the rule-based generator made, the generator's own expectation for the same words,
// F0 and gesture speaker: the mean of K re-draws with other gesture seeds, normalised as the corpus
// normalises its targets and cut into the recording's IPUs.
//
//   auto src = upperface::eval::find_generator_sources(corpus);   // DIR/source/recordings.json
//   if (src.available) values = upperface::eval::ceiling_values(corpus.config(), rec, src.at(rec.id), 6);
//
// A recording's generator inputs are its source files: the audio (F0 tracked as the generator
// tracked it), the word tier, and the ground-truth curves, whose `source` names the style, the
// speaker seed and the gesture seed S. The K draws use the seeds S+1 .. S+K, so the ceiling of a
// recording is what `upperface gt --seed S+1 --draws K` writes for it.
#pragma once
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "upperface/prosody/generator_truth.hpp"
#include "upperface/train/corpus.hpp"

namespace upperface::eval {

struct GeneratorSource {
  std::filesystem::path audio, words, truth;
  std::string tier = "words";
};

struct GeneratorSources {
  bool available = false;
  std::string why_not;  // when not available: one sentence naming what is missing
  std::map<std::string, GeneratorSource> recordings;       // by recording id
  const GeneratorSource& at(const std::string& id) const;  // throws Error naming the id
};

// The sources of a corpus that keeps them (the demo corpus layout: DIR/source/recordings.json with
// paths relative to it). Not available for a corpus whose manifest marks no recording synthetic,
// or that has no such list; never throws for a missing list, throws FileError for a malformed one.
GeneratorSources find_generator_sources(const train::Corpus& corpus);

// The ceiling of one recording: per IPU of `rec` (in order), its [T, C] normalised values, the mean
// of `draws` generator draws with the seeds S + seed_offset, S + seed_offset + 1, ... (S: the seed
// the ground truth names; the ceiling uses seed_offset 1, so that no draw is the ground truth
// itself; seed_offset 0 with one draw re-creates the corpus's targets). Throws FileError naming
// the file when a source is unreadable or its ground truth does not name the generator's seeds.
std::vector<std::vector<float>> ceiling_values(const train::CorpusConfig& cfg,
                                               const train::RecordingFeatures& rec,
                                               const GeneratorSource& src, int draws,
                                               uint64_t seed_offset = 1);

// The population ceiling of one recording: what a model that is not told who the gesture speaker is
// can at best predict. Per IPU of `rec`, the mean of `draws` generator draws on the same words and
// F0, draw k by the gesture speaker population_speaker(rec.id, k) (a style drawn uniformly from the
// generator's styles, a fresh speaker seed and a gesture seed), normalised and cut as
// ceiling_values. The ground truth's own speaker takes no part (its source is checked only to be the
// generator's). drop_speech: every F0 frame unvoiced, so that only the rules on words and the base
// rate remain: the population ceiling with the speech dropped, whose difference from the population
// ceiling is the most that dropping F0 can cost any model. Throws as ceiling_values, and Error for
// draws outside 1..1000.
std::vector<std::vector<float>> population_ceiling_values(const train::CorpusConfig& cfg,
                                                          const train::RecordingFeatures& rec,
                                                          const GeneratorSource& src, int draws,
                                                          bool drop_speech = false);

// The three references of one recording at once (the sources read and the F0 tracked once): the
// ceiling (seed offset 1), the population ceiling and the population ceiling with the speech dropped,
// each exactly what the functions above return. Throws as they do.
struct GeneratorReferences {
  std::vector<std::vector<float>> ceiling, population, population_no_speech;
};
GeneratorReferences generator_references(const train::CorpusConfig& cfg, const train::RecordingFeatures& rec,
                                         const GeneratorSource& src, int draws);

// Draw k of the population ceiling of the recording `recording_id`: the same for the same id and k.
GeneratorTruthOptions population_speaker(const std::string& recording_id, int k);

}  // namespace upperface::eval
