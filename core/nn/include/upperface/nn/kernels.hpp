// The two hot loops of the model, with AVX-512 / AVX2+FMA paths chosen at run time (the build targets plain
// x86-64, so the binary runs anywhere) and a portable fallback.
#pragma once

namespace upperface::nn {

// out (N,OC) = x (N,C) * w (OC,C)^T + b (OC, may be null): dot products against w's contiguous
// rows, blocked 2 rows x 4 outputs. No packing, so it suits the small N of a decoding step.
void matmul_bt(float* out, const float* x, const float* w, const float* b, int N, int C, int OC);

// One attention head for one query: att[j] = scale * q . k_j for j < M (k rows of stride ldk), softmax
// over the keys with key_mask[j] > 0.5 (null: all), out (dh) = sum_j att[j] v_j. Masked keys get
// weight 0; when no key is visible out and att are zeros and it returns false.
bool attend_head(float* out, float* att, const float* q, const float* k, int ldk, const float* v, int ldv,
                 int M, int dh, float scale, const float* key_mask);

// The same for a decoding step's self-attention over a cache whose keys are kept in blocks of 16:
// key j's element e is at kb[(j / 16) * ldb + e * 16 + j % 16] (ldb >= 16 * dh), so 16 keys' scores
// are 16 lanes of one FMA chain over contiguous memory, with no horizontal sums; value j is the row
// v + j * ldv. key_mask (M) as attend_head's (null: all keys visible); returns false, with zeros,
// when no key is visible.
bool attend_head_blocked(float* out, float* att, const float* q, const float* kb, long ldb, const float* v,
                         int ldv, int M, int dh, float scale, const float* key_mask = nullptr);
// All H heads of one query at once (head h: q, keys and values in columns [h*dh, (h+1)*dh), dh =
// d / H): one pass over the key blocks and one over the value rows instead of H strided ones.
// att holds H * M floats. Results equal attend_head_blocked's head by head.
bool attend_heads_blocked(float* out, float* att, const float* q, const float* kb, long ldb, const float* v,
                          int ldv, int M, int d, int H, float scale, const float* key_mask = nullptr);

// Keys k (M, d) with row stride ldk into that layout for every head at once: block j / 16 at
// kb + (j / 16) * ldb holds (d, 16), head h's part starting at h * dh * 16 (lanes past M untouched).
void block_keys(float* kb, long ldb, const float* k, int ldk, int M, int d);

// c (M,N) = a (M,K) * b (K,N), or c += a * b with accumulate; row-major with leading dimensions
// lda, ldb, ldc. Register-blocked outer products (12 rows x 32 columns of c in registers), the GEMM of
// the training backward and of long forwards. AVX-512 only: returns false, touching nothing, on a
// machine without it (or when the kernels are limited), so that callers keep their other path.
bool gemm_nn(float* c, int ldc, const float* a, int lda, const float* b, int ldb, int M, int N, int K,
             bool accumulate);
// The same with a stored transposed: c (M,N) = a^T * b (+ c), a (K,M) with leading dimension lda
// (the weight gradients dW += dY^T X without a transposed copy of dY).
bool gemm_tn(float* c, int ldc, const float* a, int lda, const float* b, int ldb, int M, int N, int K,
             bool accumulate);

// One LSTM cell step of one sequence: g (4H, gates stacked i,f,g,o) holds the pre-activations and
// receives the activations (sigmoid, sigmoid, tanh, sigmoid); c = f * cprev + i * g and
// h = o * tanh(c). cprev null: the zero state. The AVX-512 path evaluates exp as a polynomial
// (about 1e-7 from libm's sigmoid and tanh).
void lstm_cell_forward(float* g, float* c, float* h, const float* cprev, int H);
// Its backward: g the forward's activations (4H), c the cell state, cprev the previous one (null: the
// zero state), dy the gradient of this step's output h and dh_next the gradient reaching h from
// later steps (H each). Writes dg (4H), the gradient of the pre-activations, and replaces dc_next
// (H, in: from later steps) by the gradient reaching cprev. tanh(c) as the forward's.
void lstm_cell_backward(float* dg, float* dc_next, const float* g, const float* c, const float* cprev,
                        const float* dy, const float* dh_next, int H);
// out[j] = tanh(in[j]) for j < n (the same polynomial on AVX-512; out may be in).
void tanh_forward(float* out, const float* in, long n);

// True when the AVX2+FMA (resp. AVX-512) kernels are in use on this machine.
bool kernels_use_avx2();
bool kernels_use_avx512();

// Caps the kernels used from now on (tests run every path on one machine): best = what the CPU has.
enum class KernelSet { best, avx2, portable };
void limit_kernels(KernelSet k);

}  // namespace upperface::nn
