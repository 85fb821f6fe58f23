// A mini-batch of IPUs padded to the longest one (the model's inputs, MODEL.md).
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"

namespace upperface {

// B IPUs padded to W words, L F0 frames per word and T output frames. All buffers row-major.
struct Batch {
  int B = 0, W = 0, L = 0, E = 0, C = kNumChannels, T = 0;
  std::vector<float> f0;           // [B,W,L] normalised F0 (0 on padding)
  std::vector<float> f0_mask;      // [B,W,L] 1 on real F0 frames
  std::vector<float> text;         // [B,W,E] word embeddings
  std::vector<float> word_pos;     // [B,W]   word start in output frames from the IPU start
  std::vector<float> word_mask;    // [B,W]   1 on real words
  std::vector<int32_t> tokens_in;  // [B,C,T] BOS then the targets shifted right by one
  std::vector<int32_t> targets;    // [B,C,T] target tokens (0 on padding)
  std::vector<float> frame_mask;   // [B,T]   1 on real frames

  // Allocates every buffer for the given shape, zero-filled.
  void resize(int b, int w, int l, int e, int t, int c = kNumChannels);
  // Real words / frames of IPU b (the masks are prefixes: padding comes last).
  int words(int b) const;
  int frames(int b) const;
  // Number of (channel, real frame) terms the mean cross-entropy averages over.
  double loss_terms() const;
  // IPUs [begin, end) as a batch of their own, re-padded to their own longest IPU.
  Batch slice(int begin, int end) const;
  // Throws upperface::Error when buffer sizes disagree with the shape or masks are not prefixes.
  void validate() const;
  // validate(), then throws Error unless the batch fits a model: f0_frames_per_word L, text_dim E, the
  // nine channels, at least one word per IPU and every real frame's target in 0..bins-1.
  void check_fits(int f0_frames_per_word, int text_dim, int bins) const;
};

// word_of [B,T] from a batch: the last real word w with word_pos[w] <= t (word 0 before the first),
// −1 on padded frames.
void word_of_frames(int32_t* word_of, const Batch& batch);

namespace train {
using upperface::Batch;  // the trainer's name for it
}

}  // namespace upperface
