// Trainable layers as llm.c-style forward/backward pairs over plain row-major buffers.
// Instantiated for float (training) and double (finite-difference gradient checks).
// Backward functions ADD into their gradient outputs (callers zero them once per step);
// a null input-gradient pointer skips that gradient.
#pragma once
#include <cstddef>
#include <cstdint>

#include "upperface/base/rng.hpp"

namespace upperface::nn {

// The linear layer is linear_forward / linear_backward (upperface/nn/linear.hpp), shared with the
// transformer and inference.

// out[n] = in[n] > 0 ? in[n] : alpha * in[n]
template <class T>
void leaky_relu_forward(T* out, const T* in, size_t n, T alpha);
template <class T>
void leaky_relu_backward(T* din, const T* dout, const T* in, size_t n, T alpha);

// Inverted dropout: keep[n] = 1/(1-p) with probability 1-p, else 0 (unit n dropped when the n-th
// rng.uniform() < p); out = in * keep (out may alias in).
template <class T>
void dropout_forward(T* out, T* keep, const T* in, size_t n, double p, Rng& rng);
template <class T>
void dropout_backward(T* din, const T* dout, const T* keep, size_t n);

// One direction of an LSTM (PyTorch gate order i, f, g, o) over B sequences of T steps.
//   x     [B,T,D]      input
//   mask  [B,T]        1 on real steps; on a 0 step the state passes through unchanged and y is 0,
//                      so a padded sequence runs as if it were cut to its real steps, in either
//                      direction (reverse starts at each sequence's own last real step)
//   w_ih  [4H,D], w_hh [4H,H], b_ih [4H], b_hh [4H]
//   y     [B,T,H] written with row stride `y_stride` (2H when two directions share one buffer)
// Cache (kept for backward): gates [B,T,4H] (activated i,f,g,o), c [B,T,H], h [B,T,H].
struct LstmDims {
  int B = 0, T = 0, D = 0, H = 0;
  bool reverse = false;
  int y_stride = 0;  // 0 means H
};
template <class T>
void lstm_forward(T* y, T* gates, T* c, T* h, const T* x, const T* mask, const T* w_ih, const T* w_hh,
                  const T* b_ih, const T* b_hh, const LstmDims& d);
// dy is read with the same row stride as y. Needs scratch dgates [B,T,4H] and 2·B·H more floats.
template <class T>
void lstm_backward(T* dx, T* dw_ih, T* dw_hh, T* db_ih, T* db_hh, const T* dy, const T* gates, const T* c,
                   const T* h, const T* x, const T* mask, const T* w_ih, const T* w_hh, T* dgates, T* scratch,
                   const LstmDims& d);

// Mean-style cross-entropy with per-row weights:
//   loss = Σ_n weight[n] · (−log softmax(logits[n])[target[n]])     logits [N,V], target [N], weight [N]
// probs [N,V] is the cache. Rows with weight 0 are skipped (their target may be anything).
template <class T>
double softmax_cross_entropy_forward(T* probs, const T* logits, const int32_t* target, const T* weight, int N,
                                     int V);
// dlogits[n] += dloss · weight[n] · (probs[n] − onehot(target[n]))
template <class T>
void softmax_cross_entropy_backward(T* dlogits, const T* probs, const int32_t* target, const T* weight, int N,
                                    int V, T dloss);

// Frames take the encoding of the word they fall in:
//   out[b,t,:] = enc[b, word_of[b,t], :]   enc [B,W,K], out [B,T,K], word_of [B,T] (−1: padding, out 0)
template <class T>
void expand_words_forward(T* out, const T* enc, const int32_t* word_of, int B, int W, int T_, int K);
// denc[b, word_of[b,t], :] += dout[b,t,:]
template <class T>
void expand_words_backward(T* denc, const T* dout, const int32_t* word_of, int B, int W, int T_, int K);

}  // namespace upperface::nn
