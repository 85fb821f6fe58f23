// MinMaxEnvelope (upperface/base/envelope.hpp) on a recorded track: the MFA recording's waveform
// and its F0 (unvoiced frames missing), each column's and range's min/max against a brute-force
// scan of the same samples, at the zoom levels the viewer draws.
#include <doctest/doctest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "shared_data.hpp"
#include "upperface/base/envelope.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

using namespace upperface;

namespace {

const char* kMfaWav = "data/speech/mfa/acoustic_corpus.wav";

MinMax brute(const std::vector<float>& v, long i0, long i1) {
  MinMax r;
  for (long i = std::max(0L, i0); i < std::min(long(v.size()), i1); ++i)
    if (!std::isnan(v[size_t(i)])) {
      r.min = std::min(r.min, v[size_t(i)]);
      r.max = std::max(r.max, v[size_t(i)]);
    }
  return r;
}

// Every column of a view of `columns` pixels starting at sample `first`, `per_column` samples
// each, against the brute-force scan; returns how many columns held samples.
long check_columns(const std::vector<float>& v, const MinMaxEnvelope& env, double first, double per_column,
                   int columns) {
  const auto cols = env.columns(first, per_column, columns);
  REQUIRE(cols.size() == size_t(columns));
  long filled = 0;
  for (int c = 0; c < columns; ++c) {
    const long i0 = long(std::floor(first + c * per_column));
    const long i1 = long(std::floor(first + (c + 1) * per_column)) + 1;  // its last sample included
    const MinMax want = brute(v, i0, i1);
    const MinMax& got = cols[size_t(c)];
    CAPTURE(c);
    CAPTURE(i0);
    CAPTURE(i1);
    REQUIRE(got.empty() == want.empty());
    if (want.empty()) continue;
    ++filled;
    REQUIRE(got.min == want.min);  // a selection of the samples: exact
    REQUIRE(got.max == want.max);
  }
  return filled;
}

}  // namespace

TEST_CASE("envelope: every pixel column of the recorded waveform and F0 equals the brute-force min and max") {
  REQUIRE_SHARED(kMfaWav);
  const Audio audio = read_audio(test::shared(kMfaWav));
  const std::vector<float>& wave = audio.samples;
  REQUIRE(wave.size() > 400000);
  const F0Track f0 = track_f0(audio);
  std::vector<float> hz(f0.size());
  long voiced = 0;
  for (size_t i = 0; i < f0.size(); ++i) {
    hz[i] = f0.voiced[i] ? f0.f0_hz[i] : std::numeric_limits<float>::quiet_NaN();
    voiced += f0.voiced[i];
  }
  REQUIRE(voiced > 1000);
  REQUIRE(voiced < long(f0.size()));  // pauses: columns without a voiced frame exist

  const MinMaxEnvelope wenv(wave.data(), wave.size()), fenv(hz.data(), hz.size());
  const int W = 1180;  // the timeline's axis at 1280x800
  SUBCASE("waveform") {
    // The whole recording, then zoomed in down to under a sample per column, at odd offsets.
    for (double per : {double(wave.size()) / W, 4097.3, 517.25, 37.9, 33.0, 3.3, 1.0, 0.7}) {
      CAPTURE(per);
      for (double first : {0.0, 12345.6, double(wave.size()) - per * W / 2, -40.5}) {
        CAPTURE(first);
        CHECK(check_columns(wave, wenv, first, per, W) > 0);
      }
    }
    const MinMax all = wenv.all();
    CHECK(all.min == brute(wave, 0, long(wave.size())).min);
    CHECK(all.max == brute(wave, 0, long(wave.size())).max);
  }
  SUBCASE("F0, unvoiced frames missing") {
    long empty_cols = 0;
    for (double per : {double(hz.size()) / W, 11.1, 4.0, 1.5, 1.0, 0.3}) {
      CAPTURE(per);
      for (double first : {0.0, 77.7, -3.0}) {
        CAPTURE(first);
        const long filled = check_columns(hz, fenv, first, per, W);
        CHECK(filled > 0);
        empty_cols += long(W) - filled;
      }
    }
    CHECK(empty_cols > 0);  // the pauses were seen as columns without F0
  }
  SUBCASE("random ranges, block-aligned and not") {
    Rng rng(7);
    for (int k = 0; k < 3000; ++k) {
      const long i0 = long(rng.uniform() * double(wave.size()));
      const long len = long(std::pow(2.0, rng.uniform() * 20.0));
      const long i1 = k % 5 == 0 ? (i0 + len) / 32 * 32 : i0 + len;
      const MinMax want = brute(wave, i0, i1), got = wenv.range(i0, i1);
      CAPTURE(i0);
      CAPTURE(i1);
      REQUIRE(got.empty() == want.empty());
      if (!want.empty()) {
        REQUIRE(got.min == want.min);
        REQUIRE(got.max == want.max);
      }
    }
  }
}

TEST_CASE("envelope: short, empty and strided series") {
  const std::vector<float> none;
  const MinMaxEnvelope e0(none.data(), 0);
  CHECK(e0.all().empty());
  CHECK(e0.columns(0, 1, 3).size() == 3);
  // A column of a row-major 3-wide matrix (as a curve channel is stored).
  std::vector<float> m;
  for (int i = 0; i < 100; ++i) m.insert(m.end(), {float(i), float(-i), 5.0f});
  const MinMaxEnvelope e1(m.data() + 1, 100, 3);
  CHECK(e1.range(10, 20).min == -19.0f);
  CHECK(e1.range(10, 20).max == -10.0f);
  CHECK(e1.all().min == -99.0f);
  CHECK(e1.range(100, 200).empty());
  const std::vector<float> nan(70, std::numeric_limits<float>::quiet_NaN());
  CHECK(MinMaxEnvelope(nan.data(), nan.size()).all().empty());
}
