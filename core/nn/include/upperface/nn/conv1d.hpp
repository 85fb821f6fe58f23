// 1-D convolution over time (PyTorch nn.Conv1d weight layout), as im2col + one GEMM; the masked mean.
#pragma once

namespace upperface::nn {

// out (T,OC) = conv(inp (T,IC)) with w (OC,IC,K), b (OC), zero padding of pad_left frames before
// and K-1-pad_left after, so the output keeps T frames (pad_left 1 for k=3 "same"; K-1 for causal).
// cols (T, IC*K) is scratch, kept for the backward pass: cols[t][ic*K+k] = inp[t+k-pad_left][ic].
// With seqs > 1, inp holds seqs sequences of T rows one after the other, each padded on its own (one
// GEMM for all): out, inp and cols then have seqs*T rows.
void conv1d_forward(float* out, const float* inp, const float* w, const float* b, int T, int IC, int OC,
                    int K, int pad_left, float* cols, int seqs = 1);

// im2col of conv1d_forward alone.
void conv1d_im2col(float* cols, const float* inp, int T, int IC, int K, int pad_left, int seqs = 1);

// Backward of conv1d_forward from its cols. ADDS: dinp (seqs*T,IC) (may be null), dw (OC,IC,K), db (OC).
// dcols (seqs*T, IC*K) is scratch.
void conv1d_backward(float* dinp, float* dw, float* db, const float* dout, const float* cols, const float* w,
                     int T, int IC, int OC, int K, int pad_left, float* dcols, int seqs = 1);

// The F0 encoder's pooling: out (W,C) = per word w, the mean of x rows w*L .. w*L+L-1 (W*L, C) weighted
// by mask (W*L), over its mask sum (at least 1, so a padding word gives zeros).
void masked_mean_forward(float* out, const float* x, const float* mask, int W, int L, int C);
// dx (W*L, C) += dout[w] * mask / max(sum mask, 1).
void masked_mean_backward(float* dx, const float* dout, const float* mask, int W, int L, int C);

}  // namespace upperface::nn
