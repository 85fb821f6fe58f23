// Self-attention caches of decoding kept in F16: half the bytes every step reads back. Keys are in
// blocks of 16 steps as attend_heads_blocked's ((H, dh, 16) per block: key j's element e at
// kb[(j / 16) * ldb + e * 16 + j % 16]), values as rows of d; both widened to F32 in registers.
//
//   if (nn::kv_f16_supported(d, H)) {
//     nn::kv_store_f16(kb + (t / 16) * ldb + t % 16, v + t * d, k_t, v_t, d);   // step t's key, value
//     nn::attend_heads_f16(out, att, q, kb, ldb, v, d, t + 1, d, H, scale);     // query t over 0..t
//   }
#pragma once
#include <cstdint>

namespace upperface::nn {

// Whether this machine runs the F16 cache kernels for heads of d / H: AVX-512 (with F16C) and heads
// of 16 (one vector), at most 8 heads. Callers keep an F32 cache otherwise.
bool kv_f16_supported(int d, int H);

// Key k (d) into lane kb[e * 16] (kb points at its block plus its lane) and value v (d) into the row
// vrow (d), rounded to the nearest F16 (ties to even, as float_to_f16).
void kv_store_f16(uint16_t* kb, uint16_t* vrow, const float* k, const float* v, int d);

// One query q (d) against the first M cached steps, all heads at once (head h in columns
// [h*dh, (h+1)*dh)): att[h*M + j] = softmax_j(scale * q_h . k_j,h), out (d) = sum_j att v_j. Value j
// is the row v + j * ldv. att holds H * M floats. Requires kv_f16_supported(d, H) and M >= 1.
void attend_heads_f16(float* out, float* att, const float* q, const uint16_t* kb, long ldb, const uint16_t* v,
                      int ldv, int M, int d, int H, float scale);

// R queries of the same cache, query i (q + i * ldq) against the first M0 + i cached steps, out + i *
// ldo its result: each key and value is widened once for all of them, and each result is bit for bit
// what attend_heads_f16 gives that query alone. att holds 2 * H * (M0 + R - 1) floats (scratch).
// Requires kv_f16_supported(d, H), M0 >= 1 and R >= 1.
void attend_rows_f16(float* out, int ldo, float* att, const float* q, int ldq, const uint16_t* kb, long ldb,
                     const uint16_t* v, int ldv, int M0, int R, int d, int H, float scale);

}  // namespace upperface::nn
