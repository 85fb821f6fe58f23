// Inference kernels against double-precision references on random data: residual + LayerNorm in
// registers, and the frames' attention through the GEMM (causal, masked, no visible key).
#include <doctest/doctest.h>

#include <cmath>
#include <vector>

#include "core/grad_check.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/nn/infer.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layernorm.hpp"

using namespace upperface;
using Vec = std::vector<float>;

TEST_CASE("add_layernorm equals LN(x + o) in double, every kernel path and width") {
  train::Rng r(3);
  for (const auto set : {nn::KernelSet::best, nn::KernelSet::avx2, nn::KernelSet::portable}) {
    nn::limit_kernels(set);
    for (const int C : {32, 64, 128, 256, 48}) {
      CAPTURE(C);
      const int N = 7;
      Vec x = test::randv<float>(size_t(N) * C, r, 3.0);
      const Vec o = test::randv<float>(size_t(N) * C, r, 1.0), g = test::randv<float>(size_t(C), r, 1.5),
                b = test::randv<float>(size_t(C), r, 0.5);
      for (auto& v : x) v += 5.f;  // an offset the mean must remove
      Vec xs = x;
      nn::add_layernorm(x.data(), o.data(), g.data(), b.data(), N, C);
      double worst = 0;
      for (int n = 0; n < N; ++n) {
        double m = 0, v = 0;
        for (int i = 0; i < C; ++i) m += double(xs[size_t(n * C + i)]) + o[size_t(n * C + i)];
        m /= C;
        for (int i = 0; i < C; ++i) {
          const double dlt = double(xs[size_t(n * C + i)]) + o[size_t(n * C + i)] - m;
          v += dlt * dlt;
        }
        v /= C;
        for (int i = 0; i < C; ++i) {
          const double y = (double(xs[size_t(n * C + i)]) + o[size_t(n * C + i)] - m) /
                               std::sqrt(v + nn::kLayerNormEps) * g[size_t(i)] +
                           b[size_t(i)];
          worst = std::max(worst, std::abs(y - x[size_t(n * C + i)]));
        }
      }
      CHECK(worst < 2e-5);
    }
  }
  nn::limit_kernels(nn::KernelSet::best);
}

TEST_CASE("attention_frames equals the double reference: causal, masked keys, a query with no key") {
  train::Rng r(17);
  if (!nn::kernels_use_avx512()) {
    Vec out(64), q(64), k(64), v(64), s;
    CHECK_FALSE(nn::attention_frames(out.data(), 64, q.data(), 64, k.data(), 64, v.data(), 64, 1, 1, 64, 4,
                                     1.f, true, nullptr, s));
    return;
  }
  for (const auto& [d, H] : {std::pair{64, 4}, std::pair{32, 4}})
    for (const auto& [N, M, causal] : {std::tuple{124, 124, true}, std::tuple{17, 17, true},
                                       std::tuple{50, 16, false}, std::tuple{5, 33, false}})
      for (const bool masked : {false, true}) {
        CAPTURE(d);
        CAPTURE(N);
        CAPTURE(M);
        CAPTURE(masked);
        const int dh = d / H, ldq = 3 * d + 1, ldk = 2 * d + 3, ldo = d + 5;
        const Vec q = test::randv<float>(size_t(N) * ldq, r, 2.0),
                  k = test::randv<float>(size_t(M) * ldk, r, 2.0),
                  v = test::randv<float>(size_t(M) * ldk, r, 1.0);
        Vec mask(size_t(M), 1.f);
        if (masked)
          for (int j = 0; j < M; ++j) mask[size_t(j)] = (j % 3 == 1 || j == 0) ? 0.f : 1.f;  // key 0 hidden
        const float scale = 1.0f / std::sqrt(float(dh));
        Vec out(size_t(N) * ldo, 9.f), scratch;
        REQUIRE(nn::attention_frames(out.data(), ldo, q.data(), ldq, k.data(), ldk, v.data() + 1, ldk, N, M,
                                     d, H, scale, causal, masked ? mask.data() : nullptr, scratch));
        double worst = 0;
        for (int i = 0; i < N; ++i)
          for (int h = 0; h < H; ++h) {
            const int vis = causal ? std::min(M, i + 1) : M;
            std::vector<double> p(static_cast<size_t>(vis), 0.0);
            double mx = -1e300, sum = 0;
            for (int j = 0; j < vis; ++j) {
              if (mask[size_t(j)] < 0.5f) continue;
              double dot = 0;
              for (int e = 0; e < dh; ++e)
                dot += double(q[size_t(i * ldq + h * dh + e)]) * k[size_t(j * ldk + h * dh + e)];
              p[size_t(j)] = dot * scale;
              mx = std::max(mx, p[size_t(j)]);
            }
            for (int j = 0; j < vis; ++j)
              if (mask[size_t(j)] >= 0.5f) sum += p[size_t(j)] = std::exp(p[size_t(j)] - mx);
            for (int e = 0; e < dh; ++e) {
              double o = 0;
              for (int j = 0; j < vis; ++j)
                if (mask[size_t(j)] >= 0.5f) o += p[size_t(j)] / sum * v[size_t(1 + j * ldk + h * dh + e)];
              worst = std::max(worst, std::abs(o - out[size_t(i * ldo + h * dh + e)]));
            }
          }
        CHECK(worst < 2e-5);
        if (masked && causal) {  // query 0 sees only key 0, which is hidden: zeros
          for (int e = 0; e < d; ++e) CHECK(out[size_t(e)] == 0.f);
        }
        CHECK(out[size_t(d)] == 9.f);  // columns past d untouched
      }
}
