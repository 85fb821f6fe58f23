// Evaluation metrics against values computed by hand (the arithmetic is written out beside each
// check), their undefined cases, and the median filter's zero-padded edges.
#include <doctest/doctest.h>

#include <cmath>
#include <vector>

#include "upperface/base/error.hpp"
#include "upperface/eval/metrics.hpp"

using namespace upperface;
using namespace upperface::metrics;

TEST_CASE("eval metrics: RMSE, PCC, AHR, NAHR, precision/recall/F1 of a small AU series") {
  // pred = 1 2 3 0, gt = 0 2 4 0 (AU intensity), threshold 0.5.
  const std::vector<double> pred{1, 2, 3, 0}, gt{0, 2, 4, 0};
  const auto m = compute(pred, gt, 0.5, 5.0, true);
  CHECK(m.frames == 4);
  // errors 1 0 -1 0: sse 2, rmse sqrt(2/4) = 0.70710678; normalised / 5 = 0.14142136
  CHECK(m.rmse_raw == doctest::Approx(0.70710678).epsilon(1e-7));
  CHECK(m.rmse_norm == doctest::Approx(0.14142136).epsilon(1e-7));
  // means 1.5, 1.5; dx = -.5 .5 1.5 -1.5, dy = -1.5 .5 2.5 -1.5
  // sum dx dy = .75 + .25 + 3.75 + 2.25 = 7; sum dx^2 = 5; sum dy^2 = 11; r = 7 / sqrt(55)
  CHECK(m.pcc == doctest::Approx(0.943879807).epsilon(1e-8));
  // active pred 1+2+3 = 6, active gt 2+4 = 6: AHR 100. Inactive pred frames 1, gt 2: NAHR 50.
  CHECK(m.ahr == doctest::Approx(100.0));
  CHECK(m.nahr == doctest::Approx(50.0));
  // frame 0 fp, 1 tp, 2 tp, 3 tn: precision 2/3, recall 1, F1 = 4 / (4 + 1) = 0.8
  CHECK(m.precision == doctest::Approx(2.0 / 3.0));
  CHECK(m.recall == doctest::Approx(1.0));
  CHECK(m.f1 == doctest::Approx(0.8));
}

TEST_CASE("eval metrics: AHR over 100 means too much activation, NAHR under 100 too little rest") {
  // pred 2 2 2 2 vs gt 1 0 0 0: AHR = 100 * 8 / 1 = 800; NAHR = 100 * 0 / 3 = 0.
  const auto m = compute(std::vector<double>{2, 2, 2, 2}, std::vector<double>{1, 0, 0, 0}, 0.5, 5.0, true);
  CHECK(m.ahr == doctest::Approx(800.0));
  CHECK(m.nahr == doctest::Approx(0.0));
  CHECK(std::isnan(m.pcc));  // constant prediction: correlation undefined
  CHECK(m.precision == doctest::Approx(0.25));
  CHECK(m.recall == doctest::Approx(1.0));
  // F1 = 2 tp / (2 tp + fp + fn) = 2 / (2 + 3) = 0.4
  CHECK(m.f1 == doctest::Approx(0.4));
  // rmse: errors 1 2 2 2 -> sqrt(13/4) = 1.80277564
  CHECK(m.rmse_raw == doctest::Approx(1.80277564));
}

TEST_CASE("eval metrics: undefined cases are NaN, not zero") {
  // No active ground-truth frame and no predicted activation: AHR, precision, recall, F1 undefined.
  const auto m =
      compute(std::vector<double>{0, 0.2, 0.1}, std::vector<double>{0.3, 0.3, 0.3}, 0.5, 5.0, true);
  CHECK(std::isnan(m.ahr));
  CHECK(std::isnan(m.precision));
  CHECK(std::isnan(m.recall));
  CHECK(std::isnan(m.f1));
  CHECK(std::isnan(m.pcc));  // constant ground truth
  CHECK(m.nahr == doctest::Approx(100.0));
  // Always active ground truth: NAHR undefined; every activation missed: recall and F1 0, defined.
  const auto a = compute(std::vector<double>{0, 0}, std::vector<double>{1, 2}, 0.5, 5.0, true);
  CHECK(std::isnan(a.nahr));
  CHECK(a.ahr == doctest::Approx(0.0));
  CHECK(a.f1 == doctest::Approx(0.0));
  CHECK(a.recall == doctest::Approx(0.0));
  // Zero frames: everything NaN.
  const auto z = compute(std::vector<double>{}, std::vector<double>{}, 0.5, 5.0, true);
  CHECK(z.frames == 0);
  CHECK(std::isnan(z.rmse_raw));
  CHECK(std::isnan(z.pcc));
  // Rotations carry no activation metrics.
  const auto r = compute(std::vector<double>{0.1, -0.1}, std::vector<double>{0.0, 0.1}, 0.5, 1.0, false);
  CHECK(std::isnan(r.ahr));
  CHECK(std::isnan(r.f1));
  // errors .1 -.2: sqrt((.01 + .04) / 2) = 0.158113883; PCC of two 2-point series with opposite
  // slopes is -1.
  CHECK(r.rmse_raw == doctest::Approx(0.158113883));
  CHECK(r.pcc == doctest::Approx(-1.0));
}

TEST_CASE("eval metrics: accumulators add up to the pooled series") {
  const std::vector<double> p1{1, 2, 3}, g1{0, 2, 2}, p2{0.2, 4}, g2{0.1, 3};
  Accumulator a, b, whole;
  a.add(p1, g1, 0.5);
  b.add(p2, g2, 0.5);
  a += b;
  const std::vector<double> p{1, 2, 3, 0.2, 4}, g{0, 2, 2, 0.1, 3};
  whole.add(p, g, 0.5);
  const auto x = finish(a, 5.0, true), y = finish(whole, 5.0, true);
  CHECK(x.frames == y.frames);
  CHECK(x.rmse_raw == doctest::Approx(y.rmse_raw));
  CHECK(x.pcc == doctest::Approx(y.pcc));
  CHECK(x.ahr == doctest::Approx(y.ahr));
  CHECK(x.nahr == doctest::Approx(y.nahr));
  CHECK(x.f1 == doctest::Approx(y.f1));
}

TEST_CASE("eval metrics: bad input is refused") {
  Accumulator a;
  CHECK_THROWS_AS(a.add(std::vector<double>{1, 2}, std::vector<double>{1}, 0.5), Error);
  CHECK_THROWS_AS(a.add(std::vector<double>{NAN}, std::vector<double>{1}, 0.5), Error);
  CHECK_THROWS_AS(median_filter(std::vector<double>{1, 2, 3}, 4), Error);
  CHECK_THROWS_AS(median_filter(std::vector<double>{1, 2, 3}, 0), Error);
}

TEST_CASE("eval metrics: median filter pads with zeros at both ends, as scipy.signal.medfilt") {
  // kernel 3 on 5 1 4 2 3: windows {0,5,1} {5,1,4} {1,4,2} {4,2,3} {2,3,0} -> 1 4 2 3 2
  CHECK(median_filter(std::vector<double>{5, 1, 4, 2, 3}, 3) == std::vector<double>{1, 4, 2, 3, 2});
  // kernel 7 on 1..8: windows {0,0,0,1,2,3,4} -> 1, {0,0,1,..,5} -> 2, {0,1,..,6} -> 3, {1..7} -> 4,
  // {2..8} -> 5, {3..8,0} -> 5, {4..8,0,0} -> 5, {5..8,0,0,0} -> 5
  CHECK(median_filter(std::vector<double>{1, 2, 3, 4, 5, 6, 7, 8}, 7) ==
        std::vector<double>{1, 2, 3, 4, 5, 5, 5, 5});
  // A single spike shorter than half the kernel disappears; kernel 1 is the identity.
  CHECK(median_filter(std::vector<double>{1, 1, 1, 9, 1, 1, 1}, 3) ==
        std::vector<double>{1, 1, 1, 1, 1, 1, 1});
  CHECK(median_filter(std::vector<double>{3, 1, 2}, 1) == std::vector<double>{3, 1, 2});
  CHECK(median_filter(std::vector<double>{}, 7).empty());
}
