// F16 self-attention caches: the store rounds as float_to_f16, and attention over F16 keys and values
// equals a double-precision reference over the same widened values; machines without the kernels
// say so and refuse the call.
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <vector>

#include "core/grad_check.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/kv_cache.hpp"
#include "upperface/nn/packed.hpp"

using namespace upperface;
using Vec = std::vector<float>;

TEST_CASE("F16 KV cache: stores round to nearest F16, attention equals the double reference") {
  train::Rng r(21);
  if (!nn::kernels_use_avx512()) {
    MESSAGE("no AVX-512 on this machine: the F16 cache kernels are not offered");
    CHECK_FALSE(nn::kv_f16_supported(64, 4));
    return;
  }
  CHECK(nn::kv_f16_supported(64, 4));
  CHECK(nn::kv_f16_supported(16, 1));
  CHECK_FALSE(nn::kv_f16_supported(64, 8));  // heads of 8
  CHECK_FALSE(nn::kv_f16_supported(48, 4));
  for (const auto& [d, H] : {std::pair{64, 4}, std::pair{32, 2}, std::pair{128, 8}})
    for (const int M : {1, 2, 15, 16, 17, 63, 124, 128}) {
      CAPTURE(d);
      CAPTURE(M);
      const int dh = d / H, T16 = (M + 15) / 16 * 16;
      const long ldb = 16L * d;
      std::vector<uint16_t> K(size_t(T16) * d, 0x7E00), V(size_t(T16) * d, 0x7E00);  // NaN where unwritten
      Vec kf(size_t(M) * d), vf(size_t(M) * d);
      for (int j = 0; j < M; ++j) {
        const Vec k = test::randv<float>(size_t(d), r, 3.0), v = test::randv<float>(size_t(d), r, 2.0);
        nn::kv_store_f16(K.data() + (j / 16) * ldb + j % 16, V.data() + long(j) * d, k.data(), v.data(), d);
        for (int e = 0; e < d; ++e) {
          const uint16_t kh = K[size_t((j / 16) * ldb + e * 16 + j % 16)], vh = V[size_t(long(j) * d + e)];
          CHECK(kh == nn::float_to_f16(k[size_t(e)]));
          CHECK(vh == nn::float_to_f16(v[size_t(e)]));
          kf[size_t(j) * d + e] = nn::f16_to_float(kh);
          vf[size_t(j) * d + e] = nn::f16_to_float(vh);
        }
      }
      const Vec q = test::randv<float>(size_t(d), r, 2.0);
      const float scale = 1.0f / std::sqrt(float(dh));
      Vec out(size_t(d), 9.f), att(size_t(H) * M + 16);
      nn::attend_heads_f16(out.data(), att.data(), q.data(), K.data(), ldb, V.data(), d, M, d, H, scale);
      double worst = 0, worst_p = 0;
      for (int h = 0; h < H; ++h) {
        std::vector<double> s(static_cast<size_t>(M));
        double mx = -1e300, sum = 0;
        for (int j = 0; j < M; ++j) {
          double dot = 0;
          for (int e = 0; e < dh; ++e) dot += double(q[size_t(h * dh + e)]) * kf[size_t(j) * d + h * dh + e];
          s[size_t(j)] = dot * scale;
          mx = std::max(mx, s[size_t(j)]);
        }
        for (auto& x : s) sum += x = std::exp(x - mx);
        for (int j = 0; j < M; ++j)
          worst_p = std::max(worst_p, std::abs(s[size_t(j)] / sum - att[size_t(h) * M + j]));
        for (int e = 0; e < dh; ++e) {
          double o = 0;
          for (int j = 0; j < M; ++j) o += s[size_t(j)] / sum * vf[size_t(j) * d + h * dh + e];
          worst = std::max(worst, std::abs(o - out[size_t(h * dh + e)]));
        }
      }
      CHECK(worst_p < 1e-6);
      CHECK(worst < 1e-5);
    }
}

TEST_CASE("F16 KV cache: refused where the kernels are not run") {
  nn::limit_kernels(nn::KernelSet::avx2);
  CHECK_FALSE(nn::kv_f16_supported(64, 4));
  std::vector<uint16_t> K(16 * 64), V(64);
  Vec q(64), out(64), att(64);
  CHECK_THROWS_AS(nn::attend_heads_f16(out.data(), att.data(), q.data(), K.data(), 16 * 64, V.data(), 64, 1,
                                       64, 4, 0.25f),
                  Error);
  nn::limit_kernels(nn::KernelSet::best);
}

TEST_CASE("F16 KV cache: several queries at once give bit for bit each query alone") {
  if (!nn::kernels_use_avx512()) {
    MESSAGE("no AVX-512 on this machine: the F16 cache kernels are not offered");
    return;
  }
  train::Rng r(8);
  for (const auto& [d, H] : {std::pair{64, 4}, std::pair{32, 2}, std::pair{128, 8}})
    for (const int M0 : {1, 2, 15, 16, 17, 63, 100})
      for (const int R : {1, 2, 3, 4, 7}) {
        CAPTURE(d);
        CAPTURE(M0);
        CAPTURE(R);
        const int Mx = M0 + R - 1, T16 = (Mx + 15) / 16 * 16 + 16;
        const long ldb = 16L * d;
        std::vector<uint16_t> K(size_t(T16) * d, 0x7E00), V(size_t(T16) * d, 0x7E00);  // NaN where unwritten
        for (int j = 0; j < Mx; ++j) {
          const Vec k = test::randv<float>(size_t(d), r, 3.0), v = test::randv<float>(size_t(d), r, 2.0);
          nn::kv_store_f16(K.data() + long(j / 16) * ldb + j % 16, V.data() + long(j) * d, k.data(), v.data(), d);
        }
        const int ldq = 3 * d, ldo = d + 5;
        const Vec q = test::randv<float>(size_t(R) * ldq, r, 1.0);
        Vec out(size_t(R) * ldo, 7.f), att(size_t(2 * H) * Mx + 16), one(static_cast<size_t>(d)), att1(size_t(H) * Mx + 16);
        nn::attend_rows_f16(out.data(), ldo, att.data(), q.data(), ldq, K.data(), ldb, V.data(), d, M0, R, d, H,
                            0.25f);
        int differ = 0;
        for (int i = 0; i < R; ++i) {
          nn::attend_heads_f16(one.data(), att1.data(), q.data() + long(i) * ldq, K.data(), ldb, V.data(), d,
                               M0 + i, d, H, 0.25f);
          for (int e = 0; e < d; ++e) differ += !(one[size_t(e)] == out[size_t(i) * ldo + e]);
          for (int e = d; e < ldo; ++e) CHECK(out[size_t(i) * ldo + e] == 7.f);  // beyond d: untouched
        }
        CHECK(differ == 0);
      }
  Vec q(64), out(64), att(64);
  std::vector<uint16_t> K(16 * 64), V(16 * 64);
  CHECK_THROWS_AS(nn::attend_rows_f16(out.data(), 64, att.data(), q.data(), 64, K.data(), 16 * 64, V.data(), 64, 0,
                                      1, 64, 4, 0.25f),
                  Error);
}
