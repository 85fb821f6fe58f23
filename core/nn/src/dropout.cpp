// Inverted dropout (see upperface/nn/layers.hpp), the draws of the generator's one stream exactly:
// on AVX-512, 16 copies of it jumped ahead to 16 consecutive segments of the units (xoshiro256's
// transition is linear, so jumping ahead is a 256 x 256 bit matrix) and stepped side by side;
// elsewhere, and for short calls, the outputs in a tight scalar loop per block, then the masks.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <type_traits>
#include <vector>

#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layers.hpp"

#include "simd.hpp"

namespace upperface::nn {

namespace {


// ---- jumping the stream ahead ----
// xoshiro256**'s state transition is linear over GF(2): s' = T s for a 256 x 256 bit matrix T, so
// the state n draws ahead is T^n s. Bit b of word w is bit 64 w + b.
using State = std::array<uint64_t, 4>;
struct BitMatrix {
  State col[256];  // column j = the image of unit vector j
};

inline uint64_t rotl64(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

State transition(State s) {  // Rng::next()'s update, without its output
  const uint64_t t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = rotl64(s[3], 45);
  return s;
}

State times(const BitMatrix& m, const State& v) {
  State r{0, 0, 0, 0};
  for (int w = 0; w < 4; ++w)
    for (int b = 0; b < 64; ++b) {
      const uint64_t sel = 0 - ((v[size_t(w)] >> b) & 1u);
      const State& c = m.col[w * 64 + b];
      for (int i = 0; i < 4; ++i) r[size_t(i)] ^= c[size_t(i)] & sel;
    }
  return r;
}

std::unique_ptr<BitMatrix> product(const BitMatrix& a, const BitMatrix& b) {
  auto r = std::make_unique<BitMatrix>();
  for (int j = 0; j < 256; ++j) r->col[j] = times(a, b.col[j]);
  return r;
}

constexpr int kMaxLog = 40;  // jumps below 2^40 draws; longer calls stay serial

// T^(2^i) for i < kMaxLog, built once (about 10 ms).
const std::vector<std::unique_ptr<BitMatrix>>& powers_of_two() {
  static const std::vector<std::unique_ptr<BitMatrix>> p = [] {
    std::vector<std::unique_ptr<BitMatrix>> v;
    auto t = std::make_unique<BitMatrix>();
    for (int j = 0; j < 256; ++j) {
      State e{0, 0, 0, 0};
      e[size_t(j / 64)] = uint64_t(1) << (j % 64);
      t->col[j] = transition(e);
    }
    v.push_back(std::move(t));
    for (int i = 1; i < kMaxLog; ++i) v.push_back(product(*v.back(), *v.back()));
    return v;
  }();
  return p;
}

// T^e, kept for the exponents in use (a training step asks for the same few sizes every time). Shared
// pointers: a caller keeps its matrix while another thread clears the cache.
std::shared_ptr<const BitMatrix> jump_matrix(uint64_t e) {
  static std::mutex mu;
  static std::map<uint64_t, std::shared_ptr<const BitMatrix>> cache;
  const auto& p2 = powers_of_two();
  {
    std::lock_guard<std::mutex> lock(mu);
    auto it = cache.find(e);
    if (it != cache.end()) return it->second;
  }
  std::unique_ptr<BitMatrix> m;
  for (int i = 0; i < kMaxLog; ++i)
    if ((e >> i) & 1u) m = m ? product(*m, *p2[size_t(i)]) : std::make_unique<BitMatrix>(*p2[size_t(i)]);
  std::shared_ptr<const BitMatrix> r = std::move(m);
  std::lock_guard<std::mutex> lock(mu);
  if (cache.size() >= 256) cache.clear();  // bounded: odd sizes do not accumulate
  cache.emplace(e, r);
  return r;
}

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
// 16 copies of the stream, copy l at draw l * S (S a multiple of 16, 15 S < n), stepped together:
// per 16 steps, each step's 16 comparisons are one mask register, and the 16 x 16 bits are then
// regrouped per copy (pext), so that copy l writes 16 consecutive units of its segment at once.
constexpr int kCopies = 16;
constexpr size_t kMinJumped = 8192;  // below this the matrices cost more than they save

struct Regs8 {
  __m512i s0, s1, s2, s3;
};

__attribute__((target("avx512f"))) inline __m512i next8(Regs8& q) {
  const __m512i x5 = _mm512_add_epi64(_mm512_slli_epi64(q.s1, 2), q.s1);
  const __m512i rot = _mm512_rol_epi64(x5, 7);
  const __m512i r = _mm512_add_epi64(_mm512_slli_epi64(rot, 3), rot);
  const __m512i t = _mm512_slli_epi64(q.s1, 17);
  q.s2 = _mm512_xor_si512(q.s2, q.s0);
  q.s3 = _mm512_xor_si512(q.s3, q.s1);
  q.s1 = _mm512_xor_si512(q.s1, q.s2);
  q.s0 = _mm512_xor_si512(q.s0, q.s3);
  q.s2 = _mm512_xor_si512(q.s2, t);
  q.s3 = _mm512_rol_epi64(q.s3, 45);
  return _mm512_srli_epi64(r, 11);
}

__attribute__((target("avx512f,bmi2"))) void jumped_avx512(float* out, float* keep, const float* in, size_t n,
                                                           uint64_t thr, float scale, Rng& rng) {
  const size_t S = ((n + kCopies - 1) / kCopies + 15) / 16 * 16;
  const State s0{rng.words()[0], rng.words()[1], rng.words()[2], rng.words()[3]};
  alignas(64) uint64_t w[4][kCopies];
  State st = s0;
  const auto js = jump_matrix(S);
  for (int l = 0; l < kCopies; ++l) {
    for (int i = 0; i < 4; ++i) w[i][l] = st[size_t(i)];
    if (l + 1 < kCopies) st = times(*js, st);
  }
  Regs8 a{_mm512_load_si512(w[0]), _mm512_load_si512(w[1]), _mm512_load_si512(w[2]), _mm512_load_si512(w[3])};
  Regs8 b{_mm512_load_si512(w[0] + 8), _mm512_load_si512(w[1] + 8), _mm512_load_si512(w[2] + 8),
          _mm512_load_si512(w[3] + 8)};
  const __m512i th = _mm512_set1_epi64(int64_t(thr));
  const __m512 sc = _mm512_set1_ps(scale);
  for (size_t t0 = 0; t0 < S; t0 += 16) {
    uint64_t q[4];  // step t's 16 lane bits at bits 16 (t % 4) of q[t / 4]
    for (int k = 0; k < 4; ++k) {
      uint64_t word = 0;
      for (int j = 0; j < 4; ++j) {
        const unsigned lo = _mm512_cmpge_epu64_mask(next8(a), th);
        const unsigned hi = _mm512_cmpge_epu64_mask(next8(b), th);
        word |= uint64_t(lo | (hi << 8)) << (16 * j);
      }
      q[k] = word;
    }
    for (int l = 0; l < kCopies; ++l) {
      const size_t i = size_t(l) * S + t0;
      if (i >= n) break;
      const uint64_t sel = uint64_t(0x0001000100010001ull) << l;
      const unsigned bits = unsigned(_pext_u64(q[0], sel) | (_pext_u64(q[1], sel) << 4) |
                                     (_pext_u64(q[2], sel) << 8) | (_pext_u64(q[3], sel) << 12));
      const size_t r = std::min<size_t>(16, n - i);
      const __mmask16 lanes = r >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << r) - 1u);
      const __m512 k = _mm512_maskz_mov_ps(__mmask16(bits), sc);
      _mm512_mask_storeu_ps(keep + i, lanes, k);
      _mm512_mask_storeu_ps(out + i, lanes, _mm512_mul_ps(_mm512_maskz_loadu_ps(lanes, in + i), k));
    }
  }
  const State end = times(*jump_matrix(n), s0);
  rng.set_words(end.data());
}

bool has_bmi2() {
  static const bool yes = __builtin_cpu_supports("bmi2");
  return yes;
}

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
  if constexpr (std::is_same_v<T, float>) {
    avx512 = kernels_use_avx512();
    if (avx512 && n >= kMinJumped && (uint64_t(n) >> kMaxLog) == 0 && has_bmi2())
      return jumped_avx512(out, keep, in, n, thr, scale, rng);
  }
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
