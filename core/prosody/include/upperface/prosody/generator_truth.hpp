// The rule-based generator's ground truth for any recording: its F0 tracked as `say` tracks it,
// its words, a gesture speaker (style, speaker seed) and a gesture seed; with several draws, the
// mean of the generator's curves over the seeds seed, seed+1, ... (its expectation for those words,
// that F0 and that speaker: the ceiling reference of an evaluation).
//
//   upperface::GeneratorTruthOptions o;  o.style = "neutral";  o.speaker_seed = 7;  o.seed = 42;
//   upperface::Curves gt = upperface::generator_truth(upperface::read_audio("a.wav"),
//                                                     upperface::read_words("a.TextGrid").items, o);
//   upperface::write_curves_csv(gt, "a.gt.csv");   // SYNTHETIC (synthetic = 1)
#pragma once
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface {

struct GeneratorTruthOptions {
  std::string style = "neutral";  // make_speaker(style, speaker_seed)
  uint64_t speaker_seed = 1;
  uint64_t seed = 1;  // the first gesture seed
  int draws = 1;      // 1..1000: the mean of the draws with seeds seed .. seed + draws - 1
};

// The F0 the generator reads: track_f0 with its default options (5 ms hop, 50..550 Hz search), as
// synthesize_utterance tracks it.
F0Track generator_f0(const Audio& audio);

// The generator's curves (24 fps, synthetic = true) lasting as long as the audio. One draw gives
// exactly what say and the demo corpus wrote for the same inputs and seed; several draws are
// averaged frame by frame and the source names every seed. Throws Error for an unknown style or
// draws outside 1..1000.
Curves generator_truth(const std::vector<Interval>& words, const F0Track& f0, double duration_s,
                       const GeneratorTruthOptions& opt);
Curves generator_truth(const Audio& audio, const std::vector<Interval>& words,
                       const GeneratorTruthOptions& opt);

// What a curves file made by the generator says about its inputs: the `source` text
// "synthetic:upperface-rules-v1 style=S speaker=N seed=N" parsed; nullopt for any other source.
std::optional<GeneratorTruthOptions> parse_generator_source(std::string_view source);

}  // namespace upperface
