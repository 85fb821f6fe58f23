// Whole utterances, the model layer's part: IPUs placed on the utterance's frames, cut into lockstep
// batches, and joined into one set of curves, the face easing back to rest between IPUs. The decoding
// that runs the batches on a thread pool is decode_utterance (predictor.hpp).
#pragma once
#include <vector>

#include "upperface/base/progress.hpp"
#include "upperface/model/bin_probabilities.hpp"
#include "upperface/model/model.hpp"

namespace upperface {

inline constexpr int kMaxLockstepBatch = 8;

// One IPU placed on the utterance's frame axis (frame k at k / fps of the model).
struct PlacedIpu {
  IpuInputs inputs;      // inputs.frames = the IPU's length in frames
  long start_frame = 0;  // where its first frame goes
};

struct UtteranceOptions {
  DecodeOptions decode;
  int threads = 2;
  // IPUs per lockstep batch; 0 = batches of equal frame totals, one per thread (more when a batch
  // would hold more than kMaxLockstepBatch IPUs); 1 = one IPU per task.
  int batch = 0;
  RotationCentre centre;  // added back to RX RY RZ; rest pose of the rotations
  // Between IPUs the face eases to rest (AU 0, rotations = centre) and out of it again with raised-
  // cosine ramps of at most rest_ramp_s each, never longer than half the gap.
  double rest_ramp_s = 0.5;
  // The curves are the expectation of the model's distribution over bins at every frame, sum_k p_k
  // (k + 0.5) / V denormalised, instead of the chosen tokens' values (`decode` still chooses the tokens
  // an autoregressive model feeds back). The estimate that RMSE and Pearson's r reward; a model that
  // scores every frame at once (frame_decoder, the LSTM baseline) needs no draws for it.
  bool expected = false;
};

// The batches decode_utterance (predictor.hpp) runs, each IPU in exactly one. With opt.batch > 0: IPU
// indices ordered by length (longest first, so a batch has similar lengths), cut into batches of
// opt.batch. By default: a multiple of opt.threads batches of at most kMaxLockstepBatch IPUs each
// (bounded KV-cache memory), as few as that allows, filled longest first into the batch with the
// fewest frames so far so that their frame totals match; the heaviest batch first.
std::vector<std::vector<int>> lockstep_batches(const std::vector<PlacedIpu>& ipus,
                                               const UtteranceOptions& opt);

// The joining step of decode_utterance: each IPU's tokens [C,T] to curves (tokens_to_curves with
// opt.centre) at its start frame, then the rest rule in the gaps. With `probs`, ipu_probs holds per
// IPU its (C*T, V) distributions, placed on the utterance's frames as decode_utterance describes.
// With opt.expected the values come from ipu_probs (required then) instead of the tokens.
// Throws Error when IPUs overlap.
Curves join_ipus(const ModelConfig& cfg, const std::vector<PlacedIpu>& ipus,
                 const std::vector<Tokens>& tokens, long total_frames, const UtteranceOptions& opt,
                 const std::vector<nn::RowMat>* ipu_probs = nullptr, BinProbabilities* probs = nullptr);

// Curves (T frames) from per-frame distributions (C*T, V), row c*T + t: the expected normalised value
// sum_k p_k (k + 0.5) / V, denormalised as tokens_to_curves does.
Curves expected_curves(const ModelConfig& cfg, const nn::RowMat& probs, long T, const RotationCentre& centre);

// The rest-return rule alone: fills the frames of `curves` outside every [start, start+frames) span
// (flags 0 in `covered`) by easing from the previous span's last value to rest and from rest to the
// next span's first value. Exposed for tests.
void fill_rest_gaps(Curves& curves, const std::vector<uint8_t>& covered, const RotationCentre& centre,
                    double rest_ramp_s);

}  // namespace upperface
