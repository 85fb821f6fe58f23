// Normalisation and quantisation per MODEL.md, with hand-computed values and the edge cases.
#include <doctest/doctest.h>

#include <cmath>
#include <limits>

#include "upperface/base/normalise.hpp"

using namespace upperface;

TEST_CASE("F0, AU and rotation normalisation match MODEL.md") {
  CHECK(normalise_f0(50) == 0.0);
  CHECK(normalise_f0(300) == doctest::Approx(0.5));
  CHECK(normalise_f0(550) == 1.0);
  CHECK(normalise_f0(20) == 0.0);   // clipped
  CHECK(normalise_f0(900) == 1.0);  // clipped
  CHECK(normalise_f0(0) == 0.0);    // raw unvoiced value clips to the floor
  CHECK(normalise(Channel::AU01, 2.5) == doctest::Approx(0.5));
  CHECK(normalise(Channel::AU07, -0.3) == 0.0);
  CHECK(normalise(Channel::AU04, 7.0) == 1.0);
  CHECK(normalise(Channel::AU04, 2.0, 99.0) == doctest::Approx(0.4));  // centre ignored for AUs
  CHECK(normalise(Channel::RX, 0.1, 0.1) == doctest::Approx(0.5));
  CHECK(normalise(Channel::RY, 0.35, 0.1) == doctest::Approx(0.75));
  CHECK(normalise(Channel::RZ, -0.9, 0.0) == 0.0);
  CHECK(normalise(Channel::RZ, 0.6, 0.0) == 1.0);
  CHECK(normalise(Channel::RZ, 0.5, 0.0) == 1.0);
  CHECK(normalise(Channel::AU01, std::numeric_limits<double>::infinity()) == 1.0);
  CHECK(normalise(Channel::RX, -std::numeric_limits<double>::infinity()) == 0.0);
  NormParams p;
  p.rot_range_rad = 0.25;
  CHECK(normalise(Channel::RX, 0.125, 0.0, p) == doctest::Approx(0.75));
}

TEST_CASE("denormalise inverts normalise inside the range") {
  for (double au : {0.0, 0.7, 2.5, 5.0})
    CHECK(denormalise(Channel::AU02, normalise(Channel::AU02, au)) == doctest::Approx(au));
  for (double r : {-0.4, 0.0, 0.23, 0.55})
    CHECK(denormalise(Channel::RY, normalise(Channel::RY, r, 0.1), 0.1) == doctest::Approx(r));
  CHECK(denormalise(Channel::RX, 0.0, 0.2) == doctest::Approx(-0.3));
  CHECK(denormalise(Channel::RX, 1.0, 0.2) == doctest::Approx(0.7));
}

TEST_CASE("quantise is min(V-1, floor(x V)), dequantise is (k + 0.5) / V") {
  CHECK(quantise(0.0, 64) == 0);
  CHECK(quantise(1.0 / 64, 64) == 1);
  CHECK(quantise(0.999, 64) == 63);
  CHECK(quantise(1.0, 64) == 63);  // x = 1 is the last bin, never BOS
  CHECK(quantise(0.5, 64) == 32);
  CHECK(quantise(0.4999, 64) == 31);
  CHECK(quantise(-0.2, 64) == 0);
  CHECK(quantise(3.0, 64) == 63);
  CHECK(quantise(-0.0, 16) == 0);
  CHECK(quantise(std::numeric_limits<double>::infinity(), 16) == 15);
  CHECK(dequantise(0, 64) == doctest::Approx(0.5 / 64));
  CHECK(dequantise(63, 64) == doctest::Approx(63.5 / 64));
  CHECK(dequantise(7, 16) == doctest::Approx(7.5 / 16));
  for (int k = 0; k < 64; ++k) CHECK(quantise(dequantise(k, 64), 64) == k);
}

TEST_CASE("NaN, BOS and bad bins are refused with a clear message") {
  const double nan = std::nan("");
  CHECK_THROWS_WITH_AS(normalise(Channel::AU05, nan), "AU05 value is NaN", Error);
  CHECK_THROWS_WITH_AS(normalise(Channel::RY, 0.1, nan), "RY centre is NaN", Error);
  CHECK_THROWS_WITH_AS(normalise_f0(nan), "F0 is NaN", Error);
  CHECK_THROWS_AS(denormalise(Channel::RX, nan), Error);
  CHECK_THROWS_WITH_AS(quantise(nan, 64), "quantise: value is NaN", Error);
  CHECK_THROWS_WITH_AS(dequantise(64, 64), doctest::Contains("token 64 is not a value token"), Error);
  CHECK_THROWS_AS(dequantise(-1, 64), Error);
  CHECK_THROWS_AS(quantise(0.5, 0), Error);
}
