// The `frame_decoder` extension (docs/model.md, "Extensions"): a non-autoregressive decoder that reads
// the CMAM memory M frame by frame through the word alignment, in place of the nine autoregressive
// channel decoders and the AU/R decoder (FastSpeech's length regulator, Ren et al. 2019, over M).
//
// Per IPU (W words, T frames), frame t reads
//   word(t) = the last real word whose start word_pos is <= t + 0.5 (word 0 before the first start),
//   X[t]    = [ M[word(t)] (d) | M[word(t)+1], or zeros after the last word (d)
//             | M[word(t)-1], or zeros before the first word (d; only with frame_words 3)
//             | E[word(t)], the word's text embedding as given (text_dim; only with frame_text 1)
//             | kFrameFeatures | kFrameProsody (only with frame_prosody)
//             | P[word(t)] | P[word(t)+1] | P[word(t)-1] (only with word_prior; 9 each, zeros where
//               there is no such word; the previous word's only with frame_words 3) ]
//                                                          (frame_words*d + text + 7 [+ 4] [+ 9*frame_words])
// with the features (seconds, clipped): the frame's F0 (the mean of the word's normalised F0 samples
// whose time falls within half a frame of t, held from the previous frame when none does), whether any
// sample fell there, time since word(t) started, time to the next word's start (or the IPU's end),
// word(t)'s duration, time since the IPU's start, time to its end. With the frame_prosody extension,
// four more (frame_prosody_features below): the F0's prominence over its local register, the
// prominence of a local F0 peak in frame t, the register's height over the IPU's median register, and
// the register itself, all in semitones scaled to about unit size. Then frame_layers "same"
// convolutions (frame_kernel taps, frame_channels filters, ReLU), each output zeroed on padding
// frames so that a padded batch computes exactly what each IPU alone does, and one
// Linear(frame_channels -> bins) per channel: logits (C, T, V) for every frame at once.
//
// With the word_prior extension, P (W, 9) is the word prior of word_prior_forward: for each word, a
// fixed linear map of its unit-length embedding to the nine channels' standardised expected response,
// fitted by ridge regression on the training corpus (train/word_prior.hpp) and not trained further.
//
// Shapes below: B sequences padded to T frames and W words; rows b*T + t and b*W + w.
#pragma once
#include <array>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/nn/transformer.hpp"

namespace upperface {

struct ModelConfig;

inline constexpr int kFrameFeatures = 7;
inline constexpr int kFrameProsody = 4;  // the frame_prosody extension's features

// The frame_prosody features of one IPU's frames, from its F0 samples in time order: st[k] in
// semitones (relative to the reference with f0_relative, re 150 Hz otherwise) at time time_frames[k]
// (frames from the IPU's start). Smoothed over 25 ms (5 samples), the local register reg[k] is the 20th
// percentile of the smoothed F0 within +-1 s (the floor that accents stand out of). Frame t gets, from
// the samples nearest to it (held from the previous frame when none is):
//   [0] (sm - reg) / 2, the largest in the frame: prominence over the local register;
//   [1] (sm - reg) / 2 of a local maximum of sm within +-60 ms lying in the frame, if positive, else 0;
//   [2] (reg - median reg over the IPU) / 2: register drift within the IPU;
//   [3] reg / 6: the register against the reference.
// out: (frames, kFrameProsody), zero-filled first.
void frame_prosody_features(const std::vector<double>& time_frames, const std::vector<double>& st, double fps,
                            int frames, float* out);

struct FrameDecoderW {
  std::vector<nn::LinearW> conv;                // (H, din | H, K), (H)
  std::array<nn::LinearW, kNumChannels> heads;  // (V, H), (V)
  nn::LinearW prior;                            // word_prior only: (9, text_dim), (9); fixed
  const float* vocab = nullptr;                 // word_prior_vocab > 0: (vocab_rows, text_dim) unit rows; fixed
  int vocab_rows = 0;
};

// With a word_prior vocabulary: zeroes each of `rows` text rows (rows, E) whose unit-length vector has
// a cosine below kKnownWordCosine with every vocabulary row, i.e. a word the training never saw;
// all-zero rows stay. Returns the number zeroed. Without a vocabulary (w.vocab_rows 0): nothing.
inline constexpr double kKnownWordCosine = 0.999;
long zero_unknown_words(float* text, long rows, int E, const FrameDecoderW& w);

// The word prior (rows, 9) of `rows` text embeddings (rows, E): W * e / |e| + b for each row, and
// zeros for an all-zero row (padding, dropped or ablated text: no word to read).
void word_prior_forward(float* prior, const float* text, long rows, int E, const nn::LinearW& w);

struct FrameDims {
  int d = 64, H = 128, K = 9, layers = 3, V = 64;
  int words = 2;  // M rows per frame: 2 (word, next) or 3 (word, next, previous)
  int E = 0;      // text embedding columns per frame: 0, or text_dim with frame_text
  int P = 0;      // prosody features per frame: 0, or kFrameProsody with frame_prosody
  int R = 0;      // word-prior columns per word read: 0, or kNumChannels with word_prior
  int nf() const { return kFrameFeatures + P; }
  int din() const { return words * d + E + nf() + words * R; }
};
FrameDims frame_dims(const ModelConfig& cfg);

// The alignment and features of a padded batch: what X is made of, and the activations kept for the
// backward. Rebuilt by frame_decoder_forward; the buffers are reused across calls.
struct FrameDecoderCache {
  std::vector<int> word, next, prev;  // (B*T) rows into M, -1 = none (padding frame, no next/previous word)
  std::vector<float> feat;         // (B*T, nf): kFrameFeatures, then kFrameProsody with frame_prosody
  std::vector<float> mask;         // (B*T) 1 on real frames
  std::vector<float> x;            // (B*T, din)
  std::vector<std::vector<float>> cols, h;  // per layer: im2col (B*T, K*ic), masked ReLU output (B*T, H)
  std::vector<float> dcur, dpre, dcols;     // backward scratch
};

// Fills cache.word/next/feat/mask for B IPUs: word_pos, word_mask (B*W); f0, f0_mask (B*W*L) as
// MODEL.md's inputs; frames[b] = the real frames of IPU b (<= T). zero_f0: the F0 features are zeroed
// (the speech ablation and dropped speech).
void frame_align(const ModelConfig& cfg, int B, int W, int L, int T, const float* word_pos,
                 const float* word_mask, const float* f0, const float* f0_mask, const int* frames, bool zero_f0,
                 FrameDecoderCache& cache);

// logits (C, B*T, V), channel-major, from M (B*W, d), with dims.E > 0 the text embeddings
// text (B*W, E) (zeros where the text is dropped or ablated) and with dims.R > 0 the word prior
// prior (B*W, R); frame_align must have filled `cache`.
void frame_decoder_forward(float* logits, const float* M, const float* text, const float* prior,
                           const FrameDecoderW& w, const FrameDims& dims, int B, int T, FrameDecoderCache& cache);

// Backward of frame_decoder_forward from dlogits (C, B*T, V). ADDS: dM (B*W, d) and the gradients g.
void frame_decoder_backward(float* dM, const FrameDecoderW& g, const float* dlogits, const FrameDecoderW& w,
                            const FrameDims& dims, int B, int T, FrameDecoderCache& cache);

}  // namespace upperface
