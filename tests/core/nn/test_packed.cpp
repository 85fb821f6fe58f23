// Packed F32 / F16 / BF16 linear kernels and the blocked-key attention head, on every kernel path this
// machine runs, against double-precision references on random data.
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <vector>

#include "core/grad_check.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/packed.hpp"

using namespace upperface;
using Vec = std::vector<float>;

namespace {
const nn::KernelSet kSets[] = {nn::KernelSet::best, nn::KernelSet::avx2, nn::KernelSet::portable};
std::string set_name() {
  return nn::kernels_use_avx512() ? "avx512" : nn::kernels_use_avx2() ? "avx2" : "portable";
}
float rounded(float w, nn::WeightType t) {
  if (t == nn::WeightType::f16) return nn::f16_to_float(nn::float_to_f16(w));
  if (t == nn::WeightType::bf16) return nn::bf16_to_float(nn::float_to_bf16(w));
  return w;
}
}  // namespace

TEST_CASE("f16 and bf16 conversions: exact values, ties to even, limits, every f16 value round-trips") {
  CHECK(nn::float_to_f16(1.0f) == 0x3C00);
  CHECK(nn::float_to_f16(-2.0f) == 0xC000);
  CHECK(nn::float_to_f16(65504.0f) == 0x7BFF);
  CHECK(nn::float_to_f16(65520.0f) == 0x7C00);                          // the midpoint to 65536 rounds to inf
  CHECK(nn::float_to_f16(std::ldexp(1.0f, -24)) == 0x0001);             // the smallest subnormal
  CHECK(nn::float_to_f16(std::ldexp(1.0f, -25)) == 0x0000);             // half of it: ties to even, zero
  CHECK(nn::float_to_f16(1.0f + std::ldexp(1.0f, -11)) == 0x3C00);      // tie, even stays
  CHECK(nn::float_to_f16(1.0f + 3 * std::ldexp(1.0f, -11)) == 0x3C02);  // tie, odd rounds up
  CHECK(nn::float_to_f16(INFINITY) == 0x7C00);
  CHECK(std::isnan(nn::f16_to_float(nn::float_to_f16(NAN))));
  CHECK(nn::f16_to_float(0x3555) == doctest::Approx(0.333251953125).epsilon(1e-12));
  int bad = 0;
  for (uint32_t h = 0; h < 0x10000; ++h) {
    const float f = nn::f16_to_float(uint16_t(h));
    if (std::isnan(f)) continue;
    if (nn::float_to_f16(f) != h) ++bad;
  }
  CHECK(bad == 0);
  CHECK(nn::float_to_bf16(1.0f) == 0x3F80);
  CHECK(nn::float_to_bf16(1.0f + std::ldexp(1.0f, -8)) == 0x3F80);      // tie, even stays
  CHECK(nn::float_to_bf16(1.0f + 3 * std::ldexp(1.0f, -8)) == 0x3F82);  // tie, odd rounds up
  CHECK(nn::bf16_to_float(0xC040) == -3.0f);
  CHECK(std::isnan(nn::bf16_to_float(nn::float_to_bf16(NAN))));
}

TEST_CASE("packed linear: F32/F16/BF16 in registers against the F32 reference, tails, strides, ReLU") {
  train::Rng r(21);
  struct Dims {
    int N, C, OC;
  };
  for (const auto set : kSets) {
    nn::limit_kernels(set);
    const std::string kernels = set_name();
    CAPTURE(kernels);
    for (const Dims s : {Dims{1, 64, 192}, Dims{8, 64, 400}, Dims{3, 400, 64}, Dims{13, 77, 65},
                         Dims{6, 1, 1}, Dims{5, 3, 17}, Dims{2, 1728, 64}, Dims{7, 64, 40}}) {
      CAPTURE(s.N);
      CAPTURE(s.C);
      CAPTURE(s.OC);
      const int ldx = s.C + 3, ldo = s.OC + 5;  // strides wider than the rows
      const Vec w = test::randv<float>(size_t(s.OC) * s.C, r), b = test::randv<float>(size_t(s.OC), r),
                x = test::randv<float>(size_t(s.N) * ldx, r);
      for (const auto type : {nn::WeightType::f32, nn::WeightType::f16, nn::WeightType::bf16}) {
        CAPTURE(nn::weight_type_name(type));
        for (const bool relu : {false, true}) {
          const nn::PackedLinear p = nn::pack_linear(w.data(), relu ? nullptr : b.data(), s.OC, s.C, type);
          Vec out(size_t(s.N) * ldo, 7.0f);
          nn::packed_linear_forward(out.data(), ldo, x.data(), ldx, s.N, p, relu);
          // Against the stored (rounded) weights: only the summation order differs. Against the F32
          // weights: F16 keeps 11 significant bits, BF16 8, so the error grows with sqrt(C).
          double worst_stored = 0, worst_f32 = 0, scale = 0;
          for (int n = 0; n < s.N; ++n)
            for (int o = 0; o < ldo; ++o) {
              const float got = out[size_t(n) * ldo + o];
              if (o >= s.OC) {
                CHECK(got == 7.0f);  // beyond OC: untouched
                continue;
              }
              double ws = relu ? 0.0 : b[size_t(o)], wf = ws;
              for (int c = 0; c < s.C; ++c) {
                const double xc = x[size_t(n) * ldx + c], wc = w[size_t(o) * s.C + c];
                ws += xc * rounded(float(wc), type);
                wf += xc * wc;
              }
              if (relu) ws = std::max(ws, 0.0), wf = std::max(wf, 0.0);
              worst_stored = std::max(worst_stored, std::abs(ws - got));
              worst_f32 = std::max(worst_f32, std::abs(wf - got));
              scale = std::max(scale, std::abs(wf));
            }
          const double sq = std::sqrt(double(s.C));
          CHECK(worst_stored < 2e-6 * sq + 1e-6);
          const double tol = type == nn::WeightType::f32   ? 2e-6 * sq + 1e-6
                             : type == nn::WeightType::f16 ? 1e-3 * sq
                                                           : 8e-3 * sq;
          CHECK(worst_f32 < tol);
          CHECK(scale > 0.0);
        }
      }
    }
  }
  nn::limit_kernels(nn::KernelSet::best);
}

TEST_CASE(
    "attention head over blocked keys equals the row-layout head (any length, head sizes 8 to 64, masks)") {
  train::Rng r(5);
  for (const auto set : kSets) {
    nn::limit_kernels(set);
    const std::string kernels = set_name();
    CAPTURE(kernels);
    for (const int dh : {8, 16, 24, 64})
      for (const int M : {1, 2, 15, 16, 17, 63, 64, 65, 124, 130}) {
        CAPTURE(dh);
        CAPTURE(M);
        const int blocks = (M + 15) / 16, ldb = 16 * dh + 32, ldv = dh + 5;  // strides wider than a head
        const Vec q = test::randv<float>(size_t(dh), r, 2.0), k = test::randv<float>(size_t(M) * dh, r, 2.0),
                  v = test::randv<float>(size_t(M) * dh, r);
        Vec kb(size_t(blocks) * ldb, NAN), vs(size_t(M) * ldv, NAN);  // NaN where nothing may be read
        for (int j = 0; j < M; ++j)
          for (int e = 0; e < dh; ++e) {
            kb[size_t(j / 16) * ldb + size_t(e) * 16 + j % 16] = k[size_t(j) * dh + e];
            vs[size_t(j) * ldv + e] = v[size_t(j) * dh + e];
          }
        const float scale = 1.0f / std::sqrt(float(dh));
        // No mask, a word mask, and a mask that hides every key.
        Vec some = Vec(size_t(M)), none = Vec(size_t(M), 0.f);
        for (int j = 0; j < M; ++j) some[size_t(j)] = (j % 3 == 1 || j == M - 1) ? 1.f : 0.f;
        for (const Vec* mask : std::initializer_list<const Vec*>{nullptr, &some, &none}) {
          const float* km = mask ? mask->data() : nullptr;
          Vec want = Vec(size_t(dh)), got = Vec(size_t(dh), 9.f), att = Vec(size_t(M) + 16), att2 = att;
          const bool a1 = nn::attend_head(want.data(), att.data(), q.data(), k.data(), dh, v.data(), dh, M,
                                          dh, scale, km);
          const bool a2 = nn::attend_head_blocked(got.data(), att2.data(), q.data(), kb.data(), ldb,
                                                  vs.data(), ldv, M, dh, scale, km);
          CHECK(a1 == (mask != &none));
          CHECK(a2 == a1);
          double worst = 0, wa = 0;
          for (int e = 0; e < dh; ++e)
            worst = std::max(worst, double(std::abs(want[size_t(e)] - got[size_t(e)])));
          for (int j = 0; j < M; ++j) {
            wa = std::max(wa, double(std::abs(att[size_t(j)] - att2[size_t(j)])));
            if (km && km[j] < 0.5f) CHECK(att2[size_t(j)] == 0.f);  // hidden keys: exactly no weight
          }
          CHECK(worst < 1e-5);
          CHECK(wa < 1e-6);
        }
      }
  }
  nn::limit_kernels(nn::KernelSet::best);
}

TEST_CASE("all heads of a query at once equal the heads one by one (4 heads of 16, 2 of 8, masks)") {
  train::Rng r(9);
  for (const auto set : kSets) {
    nn::limit_kernels(set);
    const std::string kernels = set_name();
    CAPTURE(kernels);
    for (const auto& [d, H] : {std::pair{64, 4}, std::pair{16, 2}})
      for (const int M : {1, 7, 16, 33, 124}) {
        CAPTURE(d);
        CAPTURE(M);
        const int dh = d / H, blocks = (M + 15) / 16, ldb = 16 * d + 16, ldv = d + 3;
        const Vec q = test::randv<float>(size_t(d), r, 2.0),
                  kb = test::randv<float>(size_t(blocks) * ldb, r, 2.0),
                  v = test::randv<float>(size_t(M) * ldv, r);
        Vec some = Vec(size_t(M)), none = Vec(size_t(M), 0.f);
        for (int j = 0; j < M; ++j) some[size_t(j)] = (j % 4 == 2 || j == 0) ? 1.f : 0.f;
        for (const Vec* mask : std::initializer_list<const Vec*>{nullptr, &some, &none}) {
          const float* km = mask ? mask->data() : nullptr;
          const float scale = 1.0f / std::sqrt(float(dh));
          Vec one = Vec(size_t(d), 5.f), all = Vec(size_t(d), 7.f), att = Vec(size_t(M) + 16),
              atts = Vec(size_t(H) * M + 16);
          bool any1 = false;
          for (int h = 0; h < H; ++h)
            any1 = nn::attend_head_blocked(one.data() + h * dh, att.data(), q.data() + h * dh,
                                           kb.data() + h * dh * 16, ldb, v.data() + h * dh, ldv, M, dh, scale,
                                           km);
          const bool any = nn::attend_heads_blocked(all.data(), atts.data(), q.data(), kb.data(), ldb,
                                                    v.data(), ldv, M, d, H, scale, km);
          CHECK(any == any1);
          CHECK(any == (mask != &none));
          CHECK(all == one);  // the same operations in the same order: equal, not close
        }
      }
  }
  nn::limit_kernels(nn::KernelSet::best);
}
