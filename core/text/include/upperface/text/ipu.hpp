// Inter-pausal units (MODEL.md "Segmentation"): cut a word tier at long silences, mark short
// pauses with "," words, and split units too long for the model.
//
//   Tier words = upperface::read_words("a.TextGrid");
//   std::vector<Ipu> ipus = upperface::segment_ipus(words);             // MODEL.md defaults
//   auto refs = upperface::word_refs(ipus[0], words);                   // for WordEmbeddings
//
// The rule, in order:
//  1. Intervals whose label is a silence label (is_silence_label) are dropped; what remains are
//     the words. A silence is the time between two consecutive words (an empty/silence interval,
//     or a gap in the tier).
//  2. A silence longer than `min_pause_s` ends an IPU. A shorter one (longer than 1 microsecond)
//     becomes a "," word spanning exactly the silence.
//  3. An IPU needing more than `max_frames` frames (ipu_frames) or holding more than `max_words`
//     tokens ("," included) is split at its longest "," pause (the first of equal ones), which is
//     removed; both halves are split again if needed. Without any pause it is split at the word
//     boundary nearest its temporal midpoint (words touching each other have no longer gap to
//     prefer). One word longer than `max_frames` cannot be split: that is an Error.
// IPU times are those of its first and last word.
#pragma once
#include <string_view>
#include <vector>

#include "upperface/base/types.hpp"
#include "upperface/text/embeddings.hpp"

namespace upperface {

struct IpuOptions {
  double min_pause_s = 0.2;  // a silence longer than this ends an IPU
  double fps = 24.0;         // output frame rate of the model
  long max_frames = 124;     // the model's longest IPU, in frames at `fps`
  long max_words = 64;       // the model's most word tokens per IPU
};

// True for labels that mean silence: after trimming spaces, case-insensitively one of
// "", "sil", "sp", "pau", "<sil>", "<sp>", "<p:>", "#", "_", "silence". ("spn", MFA's spoken
// noise, and "<unk>" are speech and stay words.)
bool is_silence_label(std::string_view label);

// Frames at `fps` that an IPU of `duration_s` occupies: ceil(duration_s * fps), at least 1.
long ipu_frames(double duration_s, double fps);

// Segments an interval word tier. Throws Error on a point tier, bad options, a word that does
// not fit in max_frames, or words out of time order.
std::vector<Ipu> segment_ipus(const Tier& words, const IpuOptions& opt = {});

// The WordRef of each word of `ipu`: its index among the non-silence intervals of `words` (the
// tier it was segmented from; what per-word vector files are indexed by), -1 for "," pauses.
std::vector<WordRef> word_refs(const Ipu& ipu, const Tier& words);

}  // namespace upperface
