// Inverted dropout (see upperface/nn/layers.hpp): the generator's draws in one tight scalar loop per
// block, then the masks and products of the block as vectors (AVX-512 when the CPU has it).
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layers.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define UPPERFACE_X86 1
#endif

#pragma GCC diagnostic ignored "-Wpsabi"
// GCC 12 flags the _mm256_undefined_*() placeholders inside its own AVX-512 intrinsics.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif

namespace upperface::nn {

namespace {

// Draws per block: 2 KiB of them, which stay in L1 between the two passes.
constexpr size_t kBlock = 256;

// u[j] = the top 53 bits of the generator's next m outputs: uniform()'s numerator, so that comparing it
// with ceil(p * 2^53) as an integer decides exactly what rng.uniform() < p would. Only the generator's
// own dependency chain is left in this loop; the stores of the masks, which cost far more when they
// were interleaved with it, go to the vector pass.
inline void draw(uint64_t* u, size_t m, Rng& rng) {
  for (size_t j = 0; j < m; ++j) u[j] = rng.next() >> 11;
}

template <class T>
void apply_generic(T* out, T* keep, const T* in, const uint64_t* u, size_t m, uint64_t thr, T scale) {
  // A product with 0 or 1 rather than a branch: one draw in ten drops, unpredictably.
  for (size_t j = 0; j < m; ++j) {
    const T k = scale * T(u[j] >= thr);
    keep[j] = k;
    out[j] = in[j] * k;
  }
}

#ifdef UPPERFACE_X86
__attribute__((target("avx512f"))) void apply_avx512(float* out, float* keep, const float* in,
                                                     const uint64_t* u, size_t m, uint64_t thr, float scale) {
  const __m512i th = _mm512_set1_epi64(int64_t(thr));
  const __m512 sc = _mm512_set1_ps(scale);
  for (size_t j = 0; j < m; j += 16) {
    const size_t r = std::min<size_t>(16, m - j);
    const __mmask16 lanes = r >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << r) - 1u);
    // Two comparisons of 8 draws each make the 16-lane mask.
    const __mmask8 l0 = __mmask8(lanes & 0xFF), l1 = __mmask8(lanes >> 8);
    const __mmask8 lo = _mm512_mask_cmpge_epu64_mask(l0, _mm512_maskz_loadu_epi64(l0, u + j), th);
    const __mmask8 hi = _mm512_mask_cmpge_epu64_mask(l1, _mm512_maskz_loadu_epi64(l1, u + j + 8), th);
    const __m512 k = _mm512_maskz_mov_ps(__mmask16(lo | (unsigned(hi) << 8)), sc);
    _mm512_mask_storeu_ps(keep + j, lanes, k);
    _mm512_mask_storeu_ps(out + j, lanes, _mm512_mul_ps(_mm512_maskz_loadu_ps(lanes, in + j), k));
  }
}
#endif

}  // namespace

template <class T>
void dropout_forward(T* out, T* keep, const T* in, size_t n, double p, Rng& rng) {
  const T scale = T(1.0 / (1.0 - p));
  const uint64_t thr = uint64_t(std::ceil(std::ldexp(p, 53)));
  bool avx512 = false;
#ifdef UPPERFACE_X86
  if constexpr (std::is_same_v<T, float>) avx512 = kernels_use_avx512();
#endif
  alignas(64) uint64_t u[kBlock];
  for (size_t i = 0; i < n; i += kBlock) {
    const size_t m = std::min(kBlock, n - i);
    draw(u, m, rng);
#ifdef UPPERFACE_X86
    if constexpr (std::is_same_v<T, float>) {
      if (avx512) {
        apply_avx512(out + i, keep + i, in + i, u, m, thr, scale);
        continue;
      }
    }
#endif
    apply_generic(out + i, keep + i, in + i, u, m, thr, scale);
  }
  (void)avx512;
}

template <class T>
void dropout_backward(T* din, const T* dout, const T* keep, size_t n) {
  for (size_t i = 0; i < n; ++i) din[i] += dout[i] * keep[i];
}

template void dropout_forward<float>(float*, float*, const float*, size_t, double, Rng&);
template void dropout_forward<double>(double*, double*, const double*, size_t, double, Rng&);
template void dropout_backward<float>(float*, const float*, const float*, size_t);
template void dropout_backward<double>(double*, const double*, const double*, size_t);

}  // namespace upperface::nn
