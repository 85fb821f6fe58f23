// Synthetic visual prosody: a rule-based generator of upper-face AUs and head rotations from words
// and F0, the (synthetic) ground truth until real paired recordings arrive.
//
//   auto speaker = upperface::make_speaker("expressive", 7);
//   auto gen = upperface::generate_visual_prosody(words, f0, speaker, /*seed=*/1);
//   // gen.curves: 24 fps, synthetic = true, source "synthetic:upperface-rules-v1 ..."
//   // gen.events: every gesture the rules placed (channel, times, amplitude, rule, word)
//
// The rules (docs/synthesis-and-prosody.md gives the citations):
//   needs words AND F0:  brow raise AU01+AU02 on accented content words (an F0 peak inside the word),
//                        onset 100-200 ms before the F0 peak
//   needs words only:    AU04 on negations and hesitations, AU06 on positive words, AU07 on negative or
//                        effortful words, RX nods on stressed content words, RY shakes on negations,
//                        RZ tilts at IPU ends
//   needs F0 only:       AU05 on strong F0 peaks (emphasis), RX drift following the F0 register
//                        (declination)
//   neither:             rest levels, spontaneous brow flashes at a speaker base rate, low-pass noise
// Deterministic: the same inputs, speaker and seed give the same curves bit for bit.
#pragma once
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface {

inline constexpr const char* kProsodyGeneratorName = "upperface-rules-v1";

// One speaker's gesture habits. Amplitudes in raw units (AU intensity 0..5, rotations in radians).
struct SpeakerStyle {
  std::string style = "neutral";
  uint64_t speaker_seed = 0;
  // Brows on accents (AU01 apex; AU02 follows at a ratio, slightly later).
  double brow_raise = 2.6, outer_brow_ratio = 0.8, brow_lead_s = 0.15, brow_hold_s = 0.15;
  double brow_prob = 0.85;                    // share of accented content words that get a raise (base rate)
  double spontaneous_brow_hz = 0.12;          // brow flashes not tied to any accent
  double frown = 2.2;                         // AU04 on negations / hesitations
  double lid_raise = 1.6, emphasis_st = 4.5;  // AU05 on F0 peaks at least emphasis_st above the register
  double cheek_raise = 2.0;                   // AU06 on positive words
  double lid_tighten = 1.8;                   // AU07 on negative / effortful words
  double nod_rad = 0.06, nod_prob = 0.7;      // RX nods on stressed content words
  double drift_rad_per_st = 0.008;            // RX drift: head rises with the F0 register
  double shake_rad = 0.08, shake_hz = 2.2;    // RY on negations
  double tilt_rad = 0.05, tilt_right = 0.6;   // RZ at IPU ends; tilt_right = share tilting right (+)
  double au_noise = 0.12, rot_noise_rad = 0.01;
  double rest[kNumChannels] = {0.3, 0.2, 0.4, 0.3, 0.2, 0.5, 0.05, 0.0, 0.0};  // rest level / base pose
};

// Named styles: "neutral", "expressive", "reserved", "nodder", "frowner". The speaker seed jitters
// every amplitude (x0.85..1.15), the brow latency (within 100-200 ms), rates and rest levels, so
// that each (style, seed) pair is its own speaker. Throws Error for an unknown style name.
SpeakerStyle make_speaker(std::string_view style, uint64_t speaker_seed);
std::vector<std::string> speaker_styles();

// Which input a rule reads, for ablations.
enum class RuleInput { words_and_f0, words, f0, none };

struct GestureEvent {
  Channel channel;
  double onset_s = 0, apex_s = 0, hold_end_s = 0, offset_s = 0;  // the shape's knots
  double amplitude = 0;  // raw units above rest (rotations may be negative)
  std::string rule;      // "accent-brow", "negation-frown", ...
  std::string word;      // the word that triggered it, if any
  RuleInput input = RuleInput::none;
  double f0_peak_s = -1;      // the F0 peak it is timed to, if any
  double oscillation_hz = 0;  // > 0: a Hann-windowed sine from onset to offset instead of a bump
};

struct ProsodyGenOptions {
  double fps = 24.0;
  double duration_s = 0;  // 0: the longer of the words and the F0 track
  bool noise = true;      // false: no noise, no spontaneous flashes, no random gating (for tests)
};

struct ProsodyGen {
  Curves curves;  // synthetic = true
  std::vector<GestureEvent> events;
};

// words: the word tier's intervals (empty labels and "," pause words are structure only);
// f0: raw F0 at its own hop (0 where unvoiced). Throws Error on unordered or negative times.
ProsodyGen generate_visual_prosody(const std::vector<Interval>& words, const F0Track& f0,
                                   const SpeakerStyle& speaker, uint64_t seed,
                                   const ProsodyGenOptions& options = {});

// The built-in word lists the lexical rules use (lower-case, edge punctuation stripped).
enum class WordClass { function, negation, hesitation, positive, negative };
bool word_in_class(std::string_view word, WordClass cls);
bool is_content_word(std::string_view word);

}  // namespace upperface
