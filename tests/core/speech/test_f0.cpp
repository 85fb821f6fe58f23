// F0 tracker on synthetic signals (tones, a glide, silence, noise; labelled synthetic) and on real
// FDA-UE speech against its laryngograph reference; the model's interpolation rule; scoring.
#include <doctest/doctest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <numbers>
#include <random>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

using namespace upperface;

namespace {

// Synthetic voiced sound: harmonics 1..5 with falling amplitudes and a frequency track f(t).
Audio harmonic(int rate, double seconds, double (*freq)(double), double amp = 0.3) {
  Audio a;
  a.sample_rate = rate;
  const long n = long(seconds * rate);
  double phase = 0;
  for (long i = 0; i < n; ++i) {
    phase += 2 * std::numbers::pi * freq(double(i) / rate) / rate;
    double s = 0;
    for (int h = 1; h <= 5; ++h) s += std::sin(h * phase) / h;
    a.samples.push_back(float(amp * s));
  }
  return a;
}

double voiced_fraction(const F0Track& t, size_t from, size_t to) {
  long v = 0;
  for (size_t i = from; i < to; ++i) v += t.voiced[i];
  return double(v) / double(to - from);
}

F0Track make_track(std::vector<float> hz) {
  F0Track t;
  t.f0_hz = hz;
  for (float v : hz) t.voiced.push_back(v > 0 ? 1 : 0);
  return t;
}

}  // namespace

TEST_CASE("synthetic pure tones are voiced at their frequency, at any input rate") {
  for (int rate : {8000, 16000, 44100}) {
    for (double hz : {80.0, 200.0, 440.0}) {
      CAPTURE(rate);
      CAPTURE(hz);
      Audio a;
      a.sample_rate = rate;
      for (int i = 0; i < rate; ++i)
        a.samples.push_back(float(0.5 * std::sin(2 * std::numbers::pi * hz * i / rate)));
      const F0Track t = track_f0(a);
      REQUIRE(t.size() == 201);  // 1 s at 5 ms: frames at 0, 0.005, ..., 1.0
      CHECK(t.hop_s == 0.005);
      CHECK(voiced_fraction(t, 10, 190) == 1.0);
      double worst = 0;
      for (size_t i = 10; i < 190; ++i) worst = std::max(worst, std::abs(t.f0_hz[i] / hz - 1));
      CHECK(worst < 0.01);
    }
  }
}

TEST_CASE("a synthetic harmonic glide 100 -> 400 Hz is followed within 2 %") {
  auto glide = [](double t) { return 100.0 * std::pow(4.0, t / 2.0); };  // two octaves in 2 s
  const F0Track t = track_f0(harmonic(16000, 2.0, glide));
  REQUIRE(t.size() == 401);
  CHECK(voiced_fraction(t, 10, 390) == 1.0);
  double worst = 0;
  for (size_t i = 10; i < 390; ++i) worst = std::max(worst, std::abs(t.f0_hz[i] / glide(t.time_s(i)) - 1));
  CHECK(worst < 0.02);
}

TEST_CASE("silence and isolated clicks are unvoiced, synthetic white noise mostly unvoiced") {
  Audio silence;
  silence.sample_rate = 16000;
  silence.samples.assign(16000, 0.0f);
  const F0Track s = track_f0(silence);
  CHECK(voiced_fraction(s, 0, s.size()) == 0.0);
  for (float v : s.f0_hz) CHECK(v == 0.0f);

  Audio noise;
  noise.sample_rate = 16000;
  std::mt19937 rng(7);
  std::normal_distribution<float> g(0.0f, 0.2f);
  for (int i = 0; i < 32000; ++i) noise.samples.push_back(std::clamp(g(rng), -1.0f, 1.0f));
  const F0Track n = track_f0(noise);
  CHECK(voiced_fraction(n, 0, n.size()) < 0.05);

  // Isolated clicks (3 per second, far below any F0) in silence are not pitch.
  Audio clicks = silence;
  for (size_t i = 1000; i < clicks.samples.size(); i += 5333) clicks.samples[i] = 0.9f;
  const F0Track c = track_f0(clicks);
  CHECK(voiced_fraction(c, 0, c.size()) == 0.0);

  // A tone between two silences: voiced in the middle only, unvoiced well inside the silences.
  auto tone = [](double) { return 150.0; };
  Audio mix = silence;
  const Audio mid = harmonic(16000, 0.5, tone);
  mix.samples.insert(mix.samples.end(), mid.samples.begin(), mid.samples.end());
  mix.samples.insert(mix.samples.end(), silence.samples.begin(), silence.samples.end());
  const F0Track m = track_f0(mix);
  CHECK(voiced_fraction(m, 0, 190) == 0.0);    // 0 .. 0.95 s
  CHECK(voiced_fraction(m, 210, 290) == 1.0);  // 1.05 .. 1.45 s
  CHECK(voiced_fraction(m, 310, m.size()) == 0.0);
}

TEST_CASE("track_f0 rejects empty audio and stops when asked") {
  CHECK_THROWS_AS(track_f0(Audio{}), Error);
  Audio a;
  a.sample_rate = 16000;
  a.samples.assign(16000, 0.1f);
  F0Options o;
  o.min_hz = 300;
  o.max_hz = 200;
  CHECK_THROWS_AS(track_f0(a, o), Error);
  Audio tiny;  // shorter than one frame: one (unvoiced) frame, no crash
  tiny.sample_rate = 44100;
  tiny.samples.assign(7, 0.2f);
  const F0Track t = track_f0(tiny);
  CHECK(t.size() == 1);
  CHECK(t.voiced[0] == 0);
  Audio low_rate;  // 2 kHz cannot carry a 550 Hz F0 search
  low_rate.sample_rate = 2000;
  low_rate.samples.assign(2000, 0.1f);
  CHECK_THROWS_AS(track_f0(low_rate), Error);
  std::atomic<bool> stop{true};
  CHECK_THROWS_AS(track_f0(a, {}, Progress{{}, &stop}), Interrupted);
}

TEST_CASE("interpolate_f0: linear across gaps, edges held, clipped to [50, 550], normalise_f0") {
  const auto hz = interpolate_f0(make_track({0, 0, 100, 0, 0, 200, 0}));
  const std::vector<float> want{100, 100, 100, 100 + 100.0f / 3, 100 + 200.0f / 3, 200, 200};
  REQUIRE(hz.size() == want.size());
  for (size_t i = 0; i < want.size(); ++i) CHECK(hz[i] == doctest::Approx(want[i]));

  const auto clipped = interpolate_f0(make_track({0, 30, 0, 600, 0}));
  CHECK(clipped == std::vector<float>{50, 50, 300, 550, 550});
  CHECK(interpolate_f0(make_track({0, 0, 0})) == std::vector<float>{50, 50, 50});

  const auto x = normalise_f0(std::vector<float>{50, 300, 550, 0, 700});
  CHECK(x[0] == doctest::Approx(0.0));
  CHECK(x[1] == doctest::Approx(0.5));
  CHECK(x[2] == doctest::Approx(1.0));
  CHECK(x[3] == 0.0f);  // out of range: clipped
  CHECK(x[4] == 1.0f);
}

TEST_CASE("compare_f0 counts gross errors and voicing disagreements at the reference times") {
  F0Track est = make_track(std::vector<float>(10, 0));
  est.f0_hz = {100, 0, 0, 100, 0, 0, 130, 0, 0, 100};  // hop 5 ms
  est.voiced = {1, 0, 0, 1, 0, 0, 1, 0, 0, 1};
  // Reference every 15 ms = every 3rd frame: 100 (ok), 100 (ok), 100 (130: gross), 0 (false alarm), 90
  // (missed).
  const F0Errors e = compare_f0(est, {100, 100, 100, 0, 90}, 0.015);
  CHECK(e.frames == 5);
  CHECK(e.both_voiced == 3);
  CHECK(e.gross == 1);
  CHECK(e.voicing_wrong == 2);
  CHECK(e.gpe_pct() == doctest::Approx(100.0 / 3));
  CHECK(e.vde_pct() == doctest::Approx(40.0));
}

TEST_CASE("read_f0_reference reads one value per line and rejects bad lines with their number") {
  const auto dir = test::scratch("f0_ref");
  std::ofstream(dir / "ok.f0ref") << "0\n129.776\r\n\n0\n";
  CHECK(read_f0_reference(dir / "ok.f0ref") == std::vector<float>{0, 129.776f, 0});
  std::ofstream(dir / "bad.f0ref") << "0\n12x\n";
  CHECK_THROWS_WITH_AS(read_f0_reference(dir / "bad.f0ref"), doctest::Contains("line 2"), FileError);
  std::ofstream(dir / "neg.f0ref") << "-5\n";
  CHECK_THROWS_AS(read_f0_reference(dir / "neg.f0ref"), FileError);
  std::ofstream(dir / "empty.f0ref").close();
  CHECK_THROWS_WITH_AS(read_f0_reference(dir / "empty.f0ref"), doctest::Contains("empty"), FileError);
  CHECK_THROWS_WITH_AS(read_f0_reference(dir / "none.f0ref"), doctest::Contains("no such file"), FileError);
}

// Real speech: six FDA-UE utterances (three male, three female) against the laryngograph.
// Thresholds are looser than the benchmark targets (GPE 2 %, VDE 8 % over all 50 files).
TEST_CASE("on real FDA-UE speech the tracker meets GPE <= 3 % and VDE <= 9 %") {
  REQUIRE_SHARED("data/pitch/fda_ue/rl003.wav");
  F0Errors all;
  for (const char* name : {"rl003", "rl011", "rl031", "sb003", "sb021", "sb031"}) {
    CAPTURE(name);
    const auto base = test::shared(std::string("data/pitch/fda_ue/") + name);
    const Audio a = read_audio(base.string() + ".wav");
    const auto ref = read_f0_reference(base.string() + ".f0ref");
    const F0Track t = track_f0(a);
    CHECK(t.size() == size_t(std::floor(a.duration_s() / 0.005 + 1e-9)) + 1);
    const F0Errors e = compare_f0(t, ref, 0.015);
    CHECK(e.vde_pct() < 15.0);  // no single file far off
    all += e;
  }
  MESSAGE("6 FDA-UE files: GPE " << all.gpe_pct() << " %, VDE " << all.vde_pct() << " %");
  CHECK(all.both_voiced > 300);
  CHECK(all.gpe_pct() <= 3.0);
  CHECK(all.vde_pct() <= 9.0);
}
