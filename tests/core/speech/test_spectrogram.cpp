// Spectrogram and intensity against Praat (an independent implementation, run here on the MFA
// recording), the tile cache, and the shading; synthetic tones for what Praat cannot tell apart.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/spectrogram.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

const char* kMfaWav = "data/speech/mfa/acoustic_corpus.wav";

Audio tone(double hz, double seconds, int rate = 16000, double amplitude = 0.5) {
  Audio a;
  a.sample_rate = rate;
  a.samples.resize(size_t(seconds * rate));
  for (size_t i = 0; i < a.samples.size(); ++i)
    a.samples[i] = float(amplitude * std::sin(2 * M_PI * hz * double(i) / rate));
  return a;
}

std::vector<std::vector<double>> read_rows(const std::string& text) {
  std::vector<std::vector<double>> rows;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::vector<double> r;
    for (double v; ls >> v;) r.push_back(v);
    if (!r.empty()) rows.push_back(r);
  }
  return rows;
}

// Runs a Praat script on the MFA recording; fails (not skips) when praat is missing: setup.sh
// installs it.
std::string praat(const fs::path& dir, const std::string& body) {
  REQUIRE_MESSAGE(test::run("command -v praat").code == 0, "praat is not installed (setup.sh installs it)");
  std::ofstream(dir / "ref.praat") << "form Ref\n  sentence file\nendform\ns = Read from file: file$\n"
                                   << body;
  auto r = test::run("praat --run '" + (dir / "ref.praat").string() + "' '" + test::shared(kMfaWav).string() +
                     "'");
  REQUIRE_MESSAGE(r.code == 0, r.err);
  return r.out;
}

}  // namespace

TEST_CASE("intensity: Praat's To Intensity (100 Hz, subtract mean) on the MFA recording, frame by frame") {
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("intensity_praat");
  const auto rows = read_rows(praat(dir,
                                    "i = To Intensity: 100, 0, \"yes\"\nn = Get number of frames\n"
                                    "for k to n\n  t = Get time from frame number: k\n"
                                    "  v = Get value in frame: k\n  appendInfoLine: t, \" \", v\nendfor\n"));
  const Audio a = read_audio(test::shared(kMfaWav));
  const IntensityTrack in = compute_intensity(a);
  REQUIRE(in.db.size() == rows.size());
  double worst = 0;
  for (size_t k = 0; k < rows.size(); ++k) {
    CHECK(std::abs(in.time_s(k) - rows[k][0]) < 1e-9);
    if (rows[k][1] > 0) worst = std::max(worst, std::abs(double(in.db[k]) - rows[k][1]));
  }
  MESSAGE("largest intensity difference from Praat: " << worst << " dB over " << rows.size() << " frames");
  CHECK(worst < 0.1);
  CHECK(in.at(in.time_s(10)) == doctest::Approx(in.db[10]));
  CHECK_THROWS_AS(compute_intensity(tone(100, 0.03)), Error);  // shorter than the 64 ms window
}

TEST_CASE("spectrogram: wide- and narrow-band against Praat's To Spectrogram on the MFA recording") {
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("spectrogram_praat");
  const Audio a = read_audio(test::shared(kMfaWav));
  for (const SpectrogramOptions& opt : {kWideBand, kNarrowBand}) {
    CAPTURE(opt.window_s);
    // Praat's values at 120 of its own frame times, at its bins' centres on a 125 Hz grid.
    std::ostringstream body;
    body << "sp = To Spectrogram: " << opt.window_s << ", 5000, 0.002, 20, \"Gaussian\"\n"
         << "for k to 120\n  t = Get time from frame number: 100 + k * 100\n  for j to 39\n    f = j * 125\n"
         << "    p = Get power at: t, f\n    if p > 0\n      appendInfoLine: t, \" \", f, \" \", "
            "10 * log10(p / 4e-10)\n    endif\n  endfor\nendfor\n";
    const auto rows = read_rows(praat(dir, body.str()));
    REQUIRE(rows.size() > 4000);
    SpectrogramAnalyzer an(a, opt);
    CHECK(an.bins() == 320);  // Praat: 5000 Hz / 15.625 Hz (20 Hz rounded down to whole FFT bins)
    CHECK(an.bin_hz() == 15.625);
    CHECK(an.bin_centre_hz(8) == 125.0);
    std::vector<float> col(size_t(an.bins()));
    std::vector<double> diff, ours, theirs;
    double last_t = -1;
    for (const auto& r : rows) {
      if (r[0] != last_t) an.column(r[0], col.data());
      last_t = r[0];
      const double v = col[size_t(std::lround(r[1] / an.bin_hz()))];
      if (r[2] < 0) continue;  // below Praat's floor of interest
      diff.push_back(std::abs(v - r[2]));
      ours.push_back(v);
      theirs.push_back(r[2]);
    }
    std::sort(diff.begin(), diff.end());
    const double median = diff[diff.size() / 2], p90 = diff[diff.size() * 9 / 10];
    double mo = 0, mt = 0;
    for (size_t i = 0; i < ours.size(); ++i) mo += ours[i], mt += theirs[i];
    mo /= double(ours.size());
    mt /= double(ours.size());
    double sxy = 0, sxx = 0, syy = 0;
    for (size_t i = 0; i < ours.size(); ++i) {
      sxy += (ours[i] - mo) * (theirs[i] - mt);
      sxx += (ours[i] - mo) * (ours[i] - mo);
      syy += (theirs[i] - mt) * (theirs[i] - mt);
    }
    const double pcc = sxy / std::sqrt(sxx * syy);
    MESSAGE("window " << opt.window_s << " s: |ours - Praat| median " << median << " dB, 90th percentile "
                      << p90 << " dB, PCC " << pcc << ", mean " << mo << " vs " << mt << " dB over "
                      << ours.size() << " points");
    CHECK(median < 0.001);
    CHECK(p90 < 0.001);
    CHECK(pcc > 0.9999);
    CHECK(std::abs(mo - mt) < 0.01);
  }
}

TEST_CASE("spectrogram: a tone peaks at its frequency, narrow-band resolves two close tones, wide-band not") {
  Audio a = tone(1000, 1.0);
  SpectrogramAnalyzer wide(a, kWideBand);
  std::vector<float> col(size_t(wide.bins()));
  wide.column(0.5, col.data());
  const long peak = std::max_element(col.begin(), col.end()) - col.begin();
  CHECK(wide.bin_centre_hz(int(peak)) == doctest::Approx(1000).epsilon(0.02));
  // A sine of amplitude A: the one-sided bins hold its power A^2 / 2 (Parseval), at fs / 2 per
  // unit of Praat's density summed over bins of bin_hz.
  double total = 0;
  for (float db : col) total += std::pow(10.0, db / 10.0) * 4e-10 * wide.bin_hz() * 2.0 / 16000.0;
  CHECK(total == doctest::Approx(0.125).epsilon(0.05));

  // 1000 + 1125 Hz, power averaged over 8 frames (so the beating's phase drops out): 30 ms
  // (narrow-band) shows a dip between them; 5 ms (wide-band) one hump.
  Audio two = tone(1000, 1.0);
  const Audio b = tone(1125, 1.0);
  for (size_t i = 0; i < two.samples.size(); ++i) two.samples[i] += b.samples[i];
  auto dip = [&](const SpectrogramOptions& o) {
    SpectrogramAnalyzer an(two, o);
    std::vector<float> c(size_t(an.bins()));
    an.column_mean(0.5, 0.8, 8, c.data());
    auto at = [&](double hz) { return c[size_t(std::lround(hz / an.bin_hz()))]; };
    return std::min(at(1000), at(1125)) - at(1062.5);
  };
  CHECK(dip(kNarrowBand) > 10.0f);
  CHECK(dip(kWideBand) < 1.0f);

  // Silence and times outside the recording are the floor.
  wide.column(-1.0, col.data());
  CHECK(*std::max_element(col.begin(), col.end()) == kSpectrogramFloorDb);
  CHECK_THROWS_AS(SpectrogramAnalyzer(Audio{}, kWideBand), Error);
  CHECK_THROWS_AS(SpectrogramAnalyzer(a, SpectrogramOptions{0.0001, 5000, 20}), Error);
  // Above the Nyquist frequency there are no bins.
  SpectrogramAnalyzer low(tone(500, 0.5, 8000), kWideBand);
  CHECK(low.max_hz() == doctest::Approx(4000));
}

TEST_CASE("spectrogram tiles: levels, ranges, the cache, and columns equal to the analyser's") {
  CHECK(spectrogram_level_dt(0) == doctest::Approx(0.001));
  CHECK(spectrogram_level_dt(3) == doctest::Approx(0.008));
  CHECK(spectrogram_level_for(0.0001) == 0);
  CHECK(spectrogram_level_for(0.009) == 3);
  CHECK(spectrogram_level_for(0.016) == 4);
  const Audio a = tone(700, 3.0);
  SpectrogramTiles tiles(a, kWideBand, 4);
  // Level 2: 4 ms columns, tiles of 1.024 s: [0, 2.9] needs tiles 0..2.
  CHECK(tiles.tile_range(2, 0.0, 2.9) == std::pair<long, long>{0, 2});
  CHECK(tiles.tile_range(2, -5.0, 99.0) == std::pair<long, long>{0, 2});
  CHECK(tiles.peek(2, 1) == nullptr);
  auto t = tiles.get(2, 1);
  REQUIRE(t);
  CHECK(t->t0 == doctest::Approx(1.024));
  CHECK(t->dt == doctest::Approx(0.004));
  CHECK(tiles.peek(2, 1) == t);
  CHECK(tiles.get(2, 1) == t);  // cached: not computed again
  CHECK(tiles.computed() == 1);
  // Level 2's 4 ms columns are single 5 ms frames: the analyser's own column at that time.
  SpectrogramAnalyzer an(a, kWideBand);
  std::vector<float> col(size_t(an.bins()));
  an.column(t->t0 + 10.5 * t->dt, col.data());
  for (int b = 0; b < an.bins(); b += 25)
    CHECK(t->at(10, b) == doctest::Approx(col[size_t(b)]).epsilon(1e-5));
  // Least recently used tiles leave the cache beyond its size.
  for (long i = 0; i < 3; ++i) tiles.get(0, i);
  tiles.get(1, 0);
  CHECK(tiles.cached() == 4);
  CHECK(tiles.peek(2, 1) == nullptr);
  CHECK(t->db.size() == size_t(kSpectrogramTileColumns) * size_t(tiles.bins()));  // still held by us
}

TEST_CASE("spectrogram shading: Praat's grey scale with dynamic range and pre-emphasis") {
  SpectrogramShading s{70.0f, 50.0f, 6.0f};
  CHECK(s.darkness(70.0f, 1000.0) == doctest::Approx(1.0f));
  CHECK(s.darkness(20.0f, 1000.0) == doctest::Approx(0.0f));
  CHECK(s.darkness(45.0f, 1000.0) == doctest::Approx(0.5f));
  CHECK(s.darkness(39.0f, 2000.0) == doctest::Approx(0.5f));  // +6 dB one octave up
  CHECK(s.darkness(10.0f, 1000.0) == 0.0f);                   // below the dynamic range: white
  CHECK(s.darkness(90.0f, 1000.0) == 1.0f);
  const Audio a = tone(1000, 1.0);
  SpectrogramAnalyzer an(a, kWideBand);
  std::vector<float> col(size_t(an.bins()));
  an.column(0.5, col.data());
  float best = -1e9f;
  for (int b = 1; b < an.bins(); ++b)
    best = std::max(best, col[size_t(b)] + 6.0f * float(std::log2(an.bin_centre_hz(b) / 1000.0)));
  // 50 probes over 1 s of a steady tone: every probe gives the same column.
  CHECK(spectrogram_max_db(an, 1.0, 6.0f, 50) == doctest::Approx(best).epsilon(0.001));
}
