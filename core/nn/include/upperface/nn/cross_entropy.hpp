// Softmax cross-entropy of token logits over masked frames (the training loss).
#pragma once
#include <cstdint>

namespace upperface::nn {

struct LossSum {
  double sum = 0;  // sum of -log p(target) over counted positions
  long count = 0;  // number of counted positions
};

// logits (C,T,V), targets (C,T), frame_mask (T): counts (c,t) where frame_mask[t] > 0.5.
// Targets are checked against V (throws Error). The batch loss is sum / count.
LossSum cross_entropy_forward(const float* logits, const int32_t* targets, const float* frame_mask, int C,
                              int T, int V);

}  // namespace upperface::nn
