// Optimisers against steps computed by hand, the warm-up schedule and gradient clipping.
#include <doctest/doctest.h>

#include <cmath>

#include "upperface/train/optim.hpp"

using namespace upperface::train;

TEST_CASE("warm-up schedule: linear rise to the peak at `warmup` / then step^-0.5") {
  // d = 64, warmup 4000: peak 64^-0.5 * 4000^-0.5 = 0.125 / 63.2456 = 0.0019764
  CHECK(warmup_lr(4000, 64, 4000) == doctest::Approx(0.125 / std::sqrt(4000.0)));
  CHECK(warmup_lr(1, 64, 4000) == doctest::Approx(0.125 * std::pow(4000.0, -1.5)));
  CHECK(warmup_lr(2000, 64, 4000) == doctest::Approx(0.5 * warmup_lr(4000, 64, 4000)));
  CHECK(warmup_lr(16000, 64, 4000) == doctest::Approx(0.5 * warmup_lr(4000, 64, 4000)));
  CHECK(warmup_lr(10, 64, 4000, 2.0) == doctest::Approx(2 * warmup_lr(10, 64, 4000)));
}

TEST_CASE("adam: two steps by hand (bias-corrected / beta2 0.98 / eps 1e-9)") {
  AdamConfig cfg;
  cfg.d_model = 1;
  cfg.warmup = 1;  // lr = step^-0.5
  Adam adam(2, cfg);
  std::vector<float> p = {1.0f, -2.0f};
  adam.step(p, {0.5f, -1.0f});
  // step 1: m_hat = g, v_hat = g^2, update = lr * sign(g) with lr = 1
  CHECK(p[0] == doctest::Approx(0.0).epsilon(1e-6));
  CHECK(p[1] == doctest::Approx(-1.0).epsilon(1e-6));
  adam.step(p, {0.1f, 0.0f});
  // step 2 (lr = 1/sqrt 2): m = 0.9*0.05 + 0.1*0.1 = 0.055 -> m_hat = 0.055/0.19;
  // v = 0.98*0.005 + 0.02*0.01 = 0.0051 -> v_hat = 0.0051/0.0396
  const double mh = 0.055 / 0.19, vh = 0.0051 / 0.0396;
  CHECK(p[0] == doctest::Approx(0.0 - mh / std::sqrt(vh) / std::sqrt(2.0)).epsilon(1e-5));
  const double mh1 = (0.9 * -0.1) / 0.19, vh1 = (0.98 * 0.02) / 0.0396;
  CHECK(p[1] == doctest::Approx(-1.0 - mh1 / std::sqrt(vh1) / std::sqrt(2.0)).epsilon(1e-5));
  CHECK(adam.steps() == 2);
}

TEST_CASE("rmsprop: one step by hand") {
  RmsProp opt(1, RmsPropConfig{0.01, 0.9, 1e-7});
  std::vector<float> p = {1.0f};
  opt.step(p, {2.0f});
  // v = 0.1 * 4 = 0.4; p = 1 - 0.01 * 2 / sqrt(0.4)
  CHECK(p[0] == doctest::Approx(1 - 0.02 / std::sqrt(0.4)).epsilon(1e-6));
}

TEST_CASE("optimiser state round-trips and refuses another type or size") {
  Adam a(3, AdamConfig{});
  std::vector<float> p = {1, 2, 3};
  a.step(p, {1, 1, 1});
  Adam b(3, AdamConfig{});
  b.set_state_json(a.state_json());
  for (auto& [name, buf] : b.buffers())
    for (auto& [n2, buf2] : a.buffers())
      if (name == n2) *buf = *buf2;
  auto p2 = p;
  a.step(p, {0.3f, -0.2f, 0.1f});
  b.step(p2, {0.3f, -0.2f, 0.1f});
  CHECK(p == p2);
  RmsProp r(3, RmsPropConfig{});
  CHECK_THROWS(r.set_state_json(a.state_json()));
  Adam c(4, AdamConfig{});
  CHECK_THROWS(c.set_state_json(a.state_json()));
}

TEST_CASE("global-norm clipping scales to the limit and reports the norm") {
  std::vector<float> g = {3, 4};
  CHECK(clip_global_norm(g, 1.0) == doctest::Approx(5.0));
  CHECK(g[0] == doctest::Approx(0.6));
  CHECK(g[1] == doctest::Approx(0.8));
  std::vector<float> h = {0.3f, 0.4f};
  clip_global_norm(h, 1.0);
  CHECK(h[0] == doctest::Approx(0.3));
}
