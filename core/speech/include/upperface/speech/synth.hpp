// Speech synthesis with libespeak-ng: audio plus exact word timings from text, in a chosen voice.
//
//   auto speech = upperface::synthesize("Hello there, world.", upperface::Voice::parse("en-gb+f2"));
//   // speech.audio: 22050 Hz mono; speech.words: one Interval per written word, pauses as gaps
//
// Word starts are espeak-ng's own espeakEVENT_WORD sample positions. A word ends where the next
// word starts, unless the end of its span is silent for at least `min_pause_s` (a pause, e.g. at a
// comma): then it ends where its sound ends, and the silence is a gap between words. espeak-ng's
// engine is global, so calls are serialised with a mutex (safe from any thread, not parallel), or
// each runs in a child process of its own (SynthOptions::isolated: parallel and order-independent).
#pragma once
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface {

inline constexpr int kSynthSampleRate = 22050;  // espeak-ng's fixed output rate

struct Voice {
  std::string language = "en-us";  // an espeak-ng voice: en-us, en-gb, en-gb-scotland (alias en-sc), ...
  std::string variant;             // "" or an espeak-ng variant: m1..m7, f1..f5, klatt, ...
  int pitch = 50;                  // base pitch 0..100 (espeak-ng's scale, 50 = the voice's normal)
  int rate = 175;                  // words per minute, 80..450
  int range = 50;                  // pitch range 0..100 (how much F0 moves)

  // "LANG[+VARIANT]", e.g. "en-us", "en-gb+f2", "en-sc+m3" (pitch/rate/range keep their defaults).
  // Throws Error for an unknown language or variant (the message lists the known ones).
  static Voice parse(std::string_view spec);
  std::string spec() const;  // "en-gb+f2"
};

// English voices (espeak-ng voice names) and the variants this espeak-ng installation offers.
std::vector<std::string> synth_languages();
std::vector<std::string> synth_variants();

struct SynthOptions {
  double lead_silence_s = 0.3;  // silence added before the speech (the head starts at rest)
  double tail_silence_s = 0.5;  // and after it (lets the last movements settle)
  double min_pause_s = 0.05;    // a silent end of a word's span at least this long is a pause
  double silence_rms = 1e-3;    // 5 ms frames below this RMS (-60 dBFS) count as silent
  // Synthesise in a child process (fork): espeak-ng keeps state between calls (its pitch-flutter
  // phase), so in-process audio depends on what was said before; a child of a process that never
  // synthesises in-process starts from the same state, so the same text and voice give the same
  // samples in any order, and children run in parallel. Off: in-process, serialised.
  bool isolated = false;
};

struct Speech {
  std::string text;
  Voice voice;
  Audio audio;                  // kSynthSampleRate, mono
  std::vector<Interval> words;  // one per written word, in order; labels without edge punctuation
};

// Throws Error for text with no word, text over 20,000 characters, or an espeak-ng failure.
Speech synthesize(std::string_view text, const Voice& voice, const SynthOptions& options = {});

}  // namespace upperface
