// Packed F32 / F16 / BF16 linear layers for decoding: AVX-512 and AVX2+F16C kernels chosen at run time
// (the same switch as kernels.cpp), a portable fallback, and the scalar conversions.
#include "upperface/nn/packed.hpp"

#include <algorithm>
#include <cstring>

#include "upperface/nn/kernels.hpp"

#include "simd.hpp"

namespace upperface::nn {

const char* weight_type_name(WeightType t) {
  switch (t) {
    case WeightType::f16:
      return "F16";
    case WeightType::bf16:
      return "BF16";
    default:
      return "F32";
  }
}

uint16_t float_to_f16(float f) {
  uint32_t x;
  std::memcpy(&x, &f, 4);
  const uint32_t sign = (x >> 16) & 0x8000u;
  const uint32_t ax = x & 0x7FFFFFFFu;
  if (ax >= 0x7F800000u) return uint16_t(sign | 0x7C00u | (ax > 0x7F800000u ? 0x200u : 0u));  // inf, NaN
  if (ax >= 0x477FF000u) return uint16_t(sign | 0x7C00u);  // rounds to beyond 65504: inf
  if (ax < 0x38800000u) {                                  // subnormal or zero in F16
    if (ax < 0x33000000u) return uint16_t(sign);           // below half the smallest subnormal
    const uint32_t e = ax >> 23, m = (ax & 0x7FFFFFu) | 0x800000u;
    const uint32_t shift = 126u - e;  // 14 + (113 - e): the mantissa's shift into subnormal units
    uint32_t r = m >> shift;
    const uint32_t rem = m & ((1u << shift) - 1u), half = 1u << (shift - 1u);
    if (rem > half || (rem == half && (r & 1u))) ++r;
    return uint16_t(sign | r);
  }
  uint32_t r = ((ax >> 13) - (112u << 10));  // rebias the exponent (127 -> 15)
  const uint32_t rem = ax & 0x1FFFu;
  if (rem > 0x1000u || (rem == 0x1000u && (r & 1u))) ++r;  // carries into the exponent correctly
  return uint16_t(sign | r);
}

float f16_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16;
  uint32_t e = (h >> 10) & 0x1Fu, m = h & 0x3FFu, x;
  if (e == 0) {
    if (m == 0) {
      x = sign;
    } else {  // subnormal: normalise
      e = 113;
      while (!(m & 0x400u)) {
        m <<= 1;
        --e;
      }
      x = sign | (e << 23) | ((m & 0x3FFu) << 13);
    }
  } else if (e == 31) {
    x = sign | 0x7F800000u | (m << 13);
  } else {
    x = sign | ((e + 112u) << 23) | (m << 13);
  }
  float f;
  std::memcpy(&f, &x, 4);
  return f;
}

uint16_t float_to_bf16(float f) {
  uint32_t x;
  std::memcpy(&x, &f, 4);
  if ((x & 0x7FFFFFFFu) > 0x7F800000u) return uint16_t((x >> 16) | 0x40u);  // NaN stays NaN
  x += 0x7FFFu + ((x >> 16) & 1u);
  return uint16_t(x >> 16);
}

float bf16_to_float(uint16_t h) {
  const uint32_t x = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &x, 4);
  return f;
}

PackedLinear pack_linear(const float* w, const float* b, int OC, int C, WeightType type) {
  PackedLinear p;
  p.type = type;
  p.C = C;
  p.OC = OC;
  const int P = p.panels();
  const size_t n = size_t(P) * 16 * size_t(C);
  std::vector<float> v(n, 0.f);
  for (int g = 0; g * 4 < P; ++g) {
    const int np = std::min(4, P - 4 * g);
    float* grp = v.data() + size_t(4 * g) * 16 * size_t(C);
    for (int c = 0; c < C; ++c)
      for (int j = 0; j < np * 16; ++j) {
        const int o = 64 * g + j;
        grp[size_t(c) * size_t(np) * 16 + size_t(j)] = o < OC ? w[long(o) * C + c] : 0.f;
      }
  }
  if (type == WeightType::f32) {
    p.f32 = std::move(v);
  } else {
    p.bits.resize(n);
    for (size_t i = 0; i < n; ++i)
      p.bits[i] = type == WeightType::f16 ? float_to_f16(v[i]) : float_to_bf16(v[i]);
  }
  p.bias.assign(size_t(P) * 16, 0.f);
  if (b) std::copy(b, b + OC, p.bias.begin());
  return p;
}

namespace {

float widen(const PackedLinear& w, size_t i) {
  switch (w.type) {
    case WeightType::f16:
      return f16_to_float(w.bits[i]);
    case WeightType::bf16:
      return bf16_to_float(w.bits[i]);
    default:
      return w.f32[i];
  }
}

void packed_generic(float* out, int ldo, const float* x, int ldx, int N, const PackedLinear& w, bool relu) {
  const int C = w.C, P = w.panels();
  std::vector<float> acc(64);
  for (int g = 0; g * 4 < P; ++g) {
    const int np = std::min(4, P - 4 * g), width = np * 16;
    const size_t base = size_t(4 * g) * 16 * size_t(C);
    for (int n = 0; n < N; ++n) {
      std::fill(acc.begin(), acc.end(), 0.f);
      const float* xn = x + long(n) * ldx;
      for (int c = 0; c < C; ++c) {
        const float xc = xn[c];
        const size_t row = base + size_t(c) * size_t(width);
        for (int j = 0; j < width; ++j) acc[size_t(j)] += xc * widen(w, row + size_t(j));
      }
      for (int j = 0; j < width && 64 * g + j < w.OC; ++j) {
        const float y = acc[size_t(j)] + w.bias[size_t(64 * g + j)];
        out[long(n) * ldo + 64 * g + j] = relu ? std::max(y, 0.f) : y;
      }
    }
  }
}

#ifdef UPPERFACE_X86
#define UPPERFACE_AVX512 "avx512f,avx512dq,avx2,fma,f16c"
#define UPPERFACE_AVX2 "avx2,fma,f16c"

template <WeightType T>
__attribute__((target(UPPERFACE_AVX512))) inline __m512 load16(const void* p, size_t i) {
  if constexpr (T == WeightType::f32) {
    return _mm512_loadu_ps(static_cast<const float*>(p) + i);
  } else {
    const __m256i h =
        _mm256_loadu_si256(reinterpret_cast<const __m256i*>(static_cast<const uint16_t*>(p) + i));
    if constexpr (T == WeightType::f16)
      return _mm512_cvtph_ps(h);
    else
      return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(h), 16));
  }
}

// R rows x NP panels of one group: acc[r][p] += x[r][c] * panel p's 16 weights of input c.
template <WeightType T, int R, int NP>
__attribute__((target(UPPERFACE_AVX512))) void tile512(float* out, int ldo, const float* x, int ldx,
                                                       const void* grp, int C, const float* bias, int o0,
                                                       int OC, bool relu) {
  __m512 acc[R][NP];
  for (int r = 0; r < R; ++r)
    for (int p = 0; p < NP; ++p) acc[r][p] = _mm512_setzero_ps();
  for (int c = 0; c < C; ++c) {
    __m512 wv[NP];
    for (int p = 0; p < NP; ++p) wv[p] = load16<T>(grp, (size_t(c) * NP + size_t(p)) * 16);
    for (int r = 0; r < R; ++r) {
      const __m512 xb = _mm512_set1_ps(x[long(r) * ldx + c]);
      for (int p = 0; p < NP; ++p) acc[r][p] = _mm512_fmadd_ps(xb, wv[p], acc[r][p]);
    }
  }
  for (int p = 0; p < NP; ++p) {
    const int o = o0 + 16 * p, left = OC - o;
    const __mmask16 m = left >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << left) - 1u);
    const __m512 bv = _mm512_loadu_ps(bias + o);
    for (int r = 0; r < R; ++r) {
      __m512 y = _mm512_add_ps(acc[r][p], bv);
      if (relu) y = _mm512_max_ps(y, _mm512_setzero_ps());
      _mm512_mask_storeu_ps(out + long(r) * ldo + o, m, y);
    }
  }
}

template <WeightType T, int R>
__attribute__((target(UPPERFACE_AVX512))) void group512(float* out, int ldo, const float* x, int ldx,
                                                        const void* grp, int C, int np, const float* bias,
                                                        int o0, int OC, bool relu) {
  switch (np) {
    case 4:
      return tile512<T, R, 4>(out, ldo, x, ldx, grp, C, bias, o0, OC, relu);
    case 3:
      return tile512<T, R, 3>(out, ldo, x, ldx, grp, C, bias, o0, OC, relu);
    case 2:
      return tile512<T, R, 2>(out, ldo, x, ldx, grp, C, bias, o0, OC, relu);
    default:
      return tile512<T, R, 1>(out, ldo, x, ldx, grp, C, bias, o0, OC, relu);
  }
}

template <WeightType T>
__attribute__((target(UPPERFACE_AVX512))) void packed_avx512(float* out, int ldo, const float* x, int ldx,
                                                             int N, const PackedLinear& w, const void* data,
                                                             bool relu) {
  const int C = w.C, P = w.panels();
  // Row blocks of at most 6 (24 accumulators, 4 weight vectors and a broadcast fit the 32 registers),
  // balanced so that 8 rows run as 4 + 4 rather than 6 + 2.
  const int blocks = (N + 5) / 6;
  for (int g = 0; g * 4 < P; ++g) {
    const int np = std::min(4, P - 4 * g), o0 = 64 * g;
    const size_t base = size_t(4 * g) * 16 * size_t(C);
    const void* grp = T == WeightType::f32
                          ? static_cast<const void*>(static_cast<const float*>(data) + base)
                          : static_cast<const void*>(static_cast<const uint16_t*>(data) + base);
    int n = 0;
    for (int k = 0; k < blocks; ++k) {
      const int R = (N - n + (blocks - k) - 1) / (blocks - k);
      float* o = out + long(n) * ldo;
      const float* xr = x + long(n) * ldx;
      switch (R) {
        case 6:
          group512<T, 6>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
        case 5:
          group512<T, 5>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
        case 4:
          group512<T, 4>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
        case 3:
          group512<T, 3>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
        case 2:
          group512<T, 2>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
        default:
          group512<T, 1>(o, ldo, xr, ldx, grp, C, np, w.bias.data(), o0, w.OC, relu);
          break;
      }
      n += R;
    }
  }
}

template <WeightType T>
__attribute__((target(UPPERFACE_AVX2))) inline __m256 load8(const void* p, size_t i) {
  if constexpr (T == WeightType::f32) {
    return _mm256_loadu_ps(static_cast<const float*>(p) + i);
  } else {
    const __m128i h = _mm_loadu_si128(reinterpret_cast<const __m128i*>(static_cast<const uint16_t*>(p) + i));
    if constexpr (T == WeightType::f16)
      return _mm256_cvtph_ps(h);
    else
      return _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_cvtepu16_epi32(h), 16));
  }
}

// R rows x one panel (two 8-lane halves) of a group of np panels.
template <WeightType T, int R>
__attribute__((target(UPPERFACE_AVX2))) void panel256(float* out, int ldo, const float* x, int ldx,
                                                      const void* grp, int C, int np, int p,
                                                      const float* bias, int o, int OC, bool relu) {
  __m256 lo[R], hi[R];
  for (int r = 0; r < R; ++r) lo[r] = hi[r] = _mm256_setzero_ps();
  for (int c = 0; c < C; ++c) {
    const size_t at = (size_t(c) * size_t(np) + size_t(p)) * 16;
    const __m256 w0 = load8<T>(grp, at), w1 = load8<T>(grp, at + 8);
    for (int r = 0; r < R; ++r) {
      const __m256 xb = _mm256_broadcast_ss(x + long(r) * ldx + c);
      lo[r] = _mm256_fmadd_ps(xb, w0, lo[r]);
      hi[r] = _mm256_fmadd_ps(xb, w1, hi[r]);
    }
  }
  const __m256 b0 = _mm256_loadu_ps(bias + o), b1 = _mm256_loadu_ps(bias + o + 8);
  alignas(32) float t[16];
  const int width = std::min(16, OC - o);
  for (int r = 0; r < R; ++r) {
    __m256 y0 = _mm256_add_ps(lo[r], b0), y1 = _mm256_add_ps(hi[r], b1);
    if (relu) {
      y0 = _mm256_max_ps(y0, _mm256_setzero_ps());
      y1 = _mm256_max_ps(y1, _mm256_setzero_ps());
    }
    float* dst = out + long(r) * ldo + o;
    if (width == 16) {
      _mm256_storeu_ps(dst, y0);
      _mm256_storeu_ps(dst + 8, y1);
    } else {
      _mm256_store_ps(t, y0);
      _mm256_store_ps(t + 8, y1);
      std::copy(t, t + width, dst);
    }
  }
}

template <WeightType T>
__attribute__((target(UPPERFACE_AVX2))) void packed_avx2(float* out, int ldo, const float* x, int ldx, int N,
                                                         const PackedLinear& w, const void* data, bool relu) {
  const int C = w.C, P = w.panels();
  for (int g = 0; g * 4 < P; ++g) {
    const int np = std::min(4, P - 4 * g);
    const size_t base = size_t(4 * g) * 16 * size_t(C);
    const void* grp = T == WeightType::f32
                          ? static_cast<const void*>(static_cast<const float*>(data) + base)
                          : static_cast<const void*>(static_cast<const uint16_t*>(data) + base);
    for (int p = 0; p < np; ++p) {
      const int o = 64 * g + 16 * p;
      for (int n = 0; n < N;) {
        const int R = std::min(4, N - n);
        float* on = out + long(n) * ldo;
        const float* xn = x + long(n) * ldx;
        switch (R) {
          case 4:
            panel256<T, 4>(on, ldo, xn, ldx, grp, C, np, p, w.bias.data(), o, w.OC, relu);
            break;
          case 3:
            panel256<T, 3>(on, ldo, xn, ldx, grp, C, np, p, w.bias.data(), o, w.OC, relu);
            break;
          case 2:
            panel256<T, 2>(on, ldo, xn, ldx, grp, C, np, p, w.bias.data(), o, w.OC, relu);
            break;
          default:
            panel256<T, 1>(on, ldo, xn, ldx, grp, C, np, p, w.bias.data(), o, w.OC, relu);
            break;
        }
        n += R;
      }
    }
  }
}
#endif

}  // namespace

void packed_linear_forward(float* out, int ldo, const float* x, int ldx, int N, const PackedLinear& w,
                           bool relu) {
  if (N <= 0 || w.OC <= 0) return;
#ifdef UPPERFACE_X86
  const void* data = w.type == WeightType::f32 ? static_cast<const void*>(w.f32.data())
                                               : static_cast<const void*>(w.bits.data());
  if (kernels_use_avx512()) {
    switch (w.type) {
      case WeightType::f16:
        return packed_avx512<WeightType::f16>(out, ldo, x, ldx, N, w, data, relu);
      case WeightType::bf16:
        return packed_avx512<WeightType::bf16>(out, ldo, x, ldx, N, w, data, relu);
      default:
        return packed_avx512<WeightType::f32>(out, ldo, x, ldx, N, w, data, relu);
    }
  }
  if (kernels_use_avx2()) {  // every AVX2 processor has F16C
    switch (w.type) {
      case WeightType::f16:
        return packed_avx2<WeightType::f16>(out, ldo, x, ldx, N, w, data, relu);
      case WeightType::bf16:
        return packed_avx2<WeightType::bf16>(out, ldo, x, ldx, N, w, data, relu);
      default:
        return packed_avx2<WeightType::f32>(out, ldo, x, ldx, N, w, data, relu);
    }
  }
#endif
  packed_generic(out, ldo, x, ldx, N, w, relu);
}

}  // namespace upperface::nn
