// The rule-based visual-prosody generator: each rule, the word/F0 split for ablations, determinism.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

using namespace upperface;

namespace {
// F0 built by hand (independent of the generator): a declining voiced stretch with optional
// Gaussian peaks of `st` semitones (sigma 40 ms), 5 ms hop.
struct Peak {
  double t, st;
};
F0Track make_f0(double dur, double v0, double v1, double f_start, double f_end,
                std::vector<Peak> peaks = {}) {
  F0Track f;
  f.hop_s = 0.005;
  for (long i = 0; i * f.hop_s < dur; ++i) {
    double t = double(i) * f.hop_s;
    bool voiced = t >= v0 && t <= v1;
    double hz = f_start + (f_end - f_start) * std::clamp((t - v0) / std::max(1e-9, v1 - v0), 0.0, 1.0);
    for (auto p : peaks) hz *= std::pow(2.0, p.st * std::exp(-0.5 * std::pow((t - p.t) / 0.04, 2)) / 12.0);
    f.f0_hz.push_back(voiced ? float(hz) : 0.0f);
    f.voiced.push_back(voiced ? 1 : 0);
  }
  return f;
}
SpeakerStyle exact_speaker() {
  SpeakerStyle s;  // the documented defaults; every gesture happens (no random gating)
  s.brow_prob = 1;
  s.nod_prob = 1;
  return s;
}
ProsodyGenOptions quiet() {
  ProsodyGenOptions o;
  o.noise = false;
  return o;
}
double at_time(const Curves& c, Channel ch, double t) { return c.at(std::lround(t * c.fps), ch); }
double max_dev(const Curves& c, Channel ch, const SpeakerStyle& s) {
  double m = 0;
  for (long k = 0; k < c.frames(); ++k) m = std::max(m, std::abs(double(c.at(k, ch)) - s.rest[index(ch)]));
  return m;
}
long count_rule(const ProsodyGen& g, const std::string& rule) {
  return std::count_if(g.events.begin(), g.events.end(),
                       [&](const GestureEvent& e) { return e.rule == rule; });
}
const std::vector<Interval> kDanger = {{0.5, 0.6, "the"}, {0.6, 1.1, "danger"}, {1.1, 1.5, "trail"}};
}  // namespace

TEST_CASE("an accented content word raises the brows, onset 100-200 ms before the F0 peak") {
  const double peak_t = 0.80;
  auto f0 = make_f0(2.0, 0.45, 1.55, 130, 110, {{peak_t, 5.0}});
  auto s = exact_speaker();
  auto g = generate_visual_prosody(kDanger, f0, s, 1, quiet());
  const auto& c = g.curves;
  CHECK(c.fps == 24.0);
  CHECK(c.synthetic);
  CHECK(c.source.rfind("synthetic:upperface-rules-v1", 0) == 0);
  long k_on = -1;
  for (long k = 0; k < c.frames() && k_on < 0; ++k)
    if (c.at(k, Channel::AU01) > s.rest[0] + 0.01) k_on = k;
  REQUIRE(k_on >= 0);
  const double t_on = double(k_on) / c.fps;  // the first frame after the true onset
  CHECK(peak_t - t_on >= 0.10 - 1.0 / 24);
  CHECK(peak_t - t_on < 0.20);
  // The raise is strong at the peak (an "active" AU, > 2.5 of 5) and AU02 goes with it.
  CHECK(at_time(c, Channel::AU01, peak_t) > 2.5);
  CHECK(at_time(c, Channel::AU02, peak_t + 0.02) > s.rest[1] + 1.0);
  REQUIRE(count_rule(g, "accent-brow") == 2);  // AU01 and AU02, on "danger" only
  for (const auto& e : g.events)
    if (e.rule == "accent-brow") {
      CHECK(e.word == "danger");
      CHECK(e.f0_peak_s == doctest::Approx(peak_t).epsilon(0.02));
    }
  // Back to rest a second later.
  CHECK(at_time(c, Channel::AU01, 1.9) == doctest::Approx(s.rest[0]));
}

TEST_CASE("no brow raise for an F0 peak on a function word, or a content word without a peak") {
  auto s = exact_speaker();
  auto on_the =
      generate_visual_prosody(kDanger, make_f0(2.0, 0.45, 1.55, 130, 110, {{0.55, 5.0}}), s, 1, quiet());
  CHECK(count_rule(on_the, "accent-brow") == 0);
  auto flat = generate_visual_prosody(kDanger, make_f0(2.0, 0.45, 1.55, 130, 130), s, 1, quiet());
  CHECK(count_rule(flat, "accent-brow") == 0);
  CHECK(max_dev(flat.curves, Channel::AU01, s) == doctest::Approx(0.0));
}

TEST_CASE("a negation lowers the brows and shakes the head, a hesitation only lowers the brows") {
  auto s = exact_speaker();
  std::vector<Interval> w = {{0.3, 0.4, "I"}, {0.4, 0.55, "do"}, {0.55, 0.8, "not"}, {0.8, 1.1, "know"}};
  auto g = generate_visual_prosody(w, F0Track{}, s, 3, quiet());
  const auto& c = g.curves;
  CHECK(at_time(c, Channel::AU04, 0.7) > s.rest[2] + 0.8 * s.frown);
  CHECK(at_time(c, Channel::AU04, 0.2) == doctest::Approx(s.rest[2]));
  // RY oscillates around its rest: several sign changes and a swing near the style's amplitude.
  int changes = 0;
  double prev = 0, swing = 0;
  for (long k = 0; k < c.frames(); ++k) {
    double d = c.at(k, Channel::RY) - s.rest[7];
    swing = std::max(swing, std::abs(d));
    if (std::abs(d) > 0.005) {
      if (prev != 0 && (d > 0) != (prev > 0)) ++changes;
      prev = d;
    }
  }
  CHECK(changes >= 3);
  CHECK(swing > 0.6 * s.shake_rad);
  CHECK(count_rule(g, "negation-shake") == 1);

  auto h = generate_visual_prosody({{0.3, 0.6, "uh"}, {0.6, 0.9, "well"}}, F0Track{}, s, 3, quiet());
  CHECK(count_rule(h, "hesitation-frown") == 1);
  CHECK(at_time(h.curves, Channel::AU04, 0.5) > s.rest[2] + 0.8 * s.frown);
  CHECK(max_dev(h.curves, Channel::RY, s) == doctest::Approx(0.0));
}

TEST_CASE("positive words raise the cheeks, negative or effortful words tighten the lids") {
  auto s = exact_speaker();
  auto pos =
      generate_visual_prosody({{0.3, 0.8, "wonderful"}, {0.8, 1.2, "morning"}}, F0Track{}, s, 1, quiet());
  CHECK(at_time(pos.curves, Channel::AU06, 0.6) > s.rest[4] + 0.8 * s.cheek_raise);
  CHECK(max_dev(pos.curves, Channel::AU07, s) == doctest::Approx(0.0));
  auto neg =
      generate_visual_prosody({{0.3, 0.8, "terrible"}, {0.8, 1.2, "morning"}}, F0Track{}, s, 1, quiet());
  CHECK(at_time(neg.curves, Channel::AU07, 0.6) > s.rest[5] + 0.8 * s.lid_tighten);
  CHECK(max_dev(neg.curves, Channel::AU06, s) == doctest::Approx(0.0));
  auto neutral =
      generate_visual_prosody({{0.3, 0.8, "yellow"}, {0.8, 1.2, "table"}}, F0Track{}, s, 1, quiet());
  CHECK(max_dev(neutral.curves, Channel::AU06, s) == doctest::Approx(0.0));
  CHECK(max_dev(neutral.curves, Channel::AU07, s) == doctest::Approx(0.0));
}

TEST_CASE("stressed content words nod, IPU ends tilt the head") {
  auto s = exact_speaker();
  // Two IPUs (a 0.6 s pause between them).
  std::vector<Interval> w = {{0.3, 0.5, "the"},
                             {0.5, 1.0, "captain"},
                             {1.0, 1.4, "sailed"},
                             {2.0, 2.5, "northward"},
                             {2.5, 2.9, "alone"}};
  auto g = generate_visual_prosody(w, F0Track{}, s, 1, quiet());
  CHECK(count_rule(g, "ipu-end-tilt") == 2);
  CHECK(count_rule(g, "stress-nod") >= 2);
  // A nod is a downward (positive) RX bump inside "captain".
  CHECK(at_time(g.curves, Channel::RX, 0.5 + 0.3 * 0.5) > s.rest[6] + 0.8 * s.nod_rad);
  // The tilt peaks at the first IPU's end, and alternates side for the second one.
  CHECK(std::abs(at_time(g.curves, Channel::RZ, 1.45) - s.rest[8]) > 0.8 * s.tilt_rad);
  CHECK((at_time(g.curves, Channel::RZ, 1.45) - s.rest[8]) *
            (at_time(g.curves, Channel::RZ, 2.95) - s.rest[8]) <
        0);
}

TEST_CASE("F0-only rules: emphasis opens the lids and the head follows the register") {
  auto s = exact_speaker();
  // No words at all: a declining voiced stretch with one strong peak.
  auto f0 = make_f0(3.5, 0.2, 3.2, 200, 120, {{1.0, 6.0}});
  auto g = generate_visual_prosody({}, f0, s, 1, quiet());
  CHECK(count_rule(g, "emphasis-lid") == 1);
  CHECK(at_time(g.curves, Channel::AU05, 1.0) > s.rest[3] + 0.6 * s.lid_raise);
  // Declination: the head is lower (larger RX) late in the phrase than early.
  CHECK(at_time(g.curves, Channel::RX, 2.9) - at_time(g.curves, Channel::RX, 0.5) > 0.02);
  // Nothing that needs words moves.
  for (Channel ch :
       {Channel::AU01, Channel::AU02, Channel::AU04, Channel::AU06, Channel::AU07, Channel::RY, Channel::RZ})
    CHECK(max_dev(g.curves, ch, s) == doctest::Approx(0.0));
}

TEST_CASE("words-only rules move without F0, the F0 rules then stay at rest") {
  auto s = exact_speaker();
  std::vector<Interval> w = {{0.3, 0.6, "never"}, {0.6, 1.2, "wonderful"}, {1.2, 1.7, "terrible"}};
  auto g = generate_visual_prosody(w, F0Track{}, s, 1, quiet());
  for (Channel ch : {Channel::AU04, Channel::AU06, Channel::AU07, Channel::RX, Channel::RY, Channel::RZ})
    CHECK(max_dev(g.curves, ch, s) > 0.01);
  for (Channel ch : {Channel::AU01, Channel::AU02, Channel::AU05})
    CHECK(max_dev(g.curves, ch, s) == doctest::Approx(0.0));
  for (const auto& e : g.events) CHECK(e.input == RuleInput::words);
}

TEST_CASE("no words and no voice: near rest, even with noise") {
  F0Track silent;
  silent.f0_hz.assign(600, 0.0f);  // 3 s unvoiced
  silent.voiced.assign(600, 0);
  auto s = make_speaker("expressive", 5);
  auto exact = generate_visual_prosody({}, silent, s, 9, quiet());
  CHECK(exact.curves.frames() == 72);
  CHECK(exact.events.empty());
  for (int c = 0; c < kNumChannels; ++c)
    CHECK(max_dev(exact.curves, channel_at(c), s) == doctest::Approx(0.0));
  auto noisy = generate_visual_prosody({}, silent, s, 9);
  CHECK(noisy.events.empty());
  for (int c = 0; c < kNumAUs; ++c) {
    CHECK(max_dev(noisy.curves, channel_at(c), s) < 6 * s.au_noise);
    CHECK(max_dev(noisy.curves, channel_at(c), s) > 0);  // the noise is there
  }
  for (int c = kNumAUs; c < kNumChannels; ++c) CHECK(max_dev(noisy.curves, channel_at(c), s) < 0.08);
}

TEST_CASE("a seed reproduces exactly, seeds and speakers differ") {
  auto f0 = make_f0(2.0, 0.45, 1.55, 130, 110, {{0.8, 5.0}});
  auto s = make_speaker("neutral", 2);
  auto a = generate_visual_prosody(kDanger, f0, s, 11);
  auto b = generate_visual_prosody(kDanger, f0, s, 11);
  CHECK(a.curves.values == b.curves.values);
  CHECK(a.curves.values != generate_visual_prosody(kDanger, f0, s, 12).curves.values);
  CHECK(a.curves.values !=
        generate_visual_prosody(kDanger, f0, make_speaker("neutral", 3), 11).curves.values);
  CHECK(make_speaker("neutral", 2).brow_raise == make_speaker("neutral", 2).brow_raise);
}

TEST_CASE("speaker styles: named, jittered per seed, brow latency within 100-200 ms") {
  CHECK(speaker_styles().size() == 5);
  for (const auto& name : speaker_styles())
    for (uint64_t seed = 0; seed < 20; ++seed) {
      auto s = make_speaker(name, seed);
      CHECK(s.brow_lead_s >= 0.10);
      CHECK(s.brow_lead_s <= 0.20);
    }
  CHECK(make_speaker("expressive", 1).brow_raise > make_speaker("reserved", 1).brow_raise);
  CHECK(make_speaker("neutral", 1).brow_raise != make_speaker("neutral", 2).brow_raise);
  CHECK_THROWS_WITH_AS(make_speaker("grumpy", 1), doctest::Contains("unknown speaker style 'grumpy'"), Error);
}

TEST_CASE("word classes") {
  CHECK(is_content_word("Danger,"));
  CHECK_FALSE(is_content_word("the"));
  CHECK_FALSE(is_content_word(","));
  CHECK(word_in_class("Don\u2019t", WordClass::negation));
  CHECK(word_in_class("couldn't", WordClass::negation));
  CHECK(word_in_class("Um", WordClass::hesitation));
  CHECK(word_in_class("HAPPY!", WordClass::positive));
  CHECK(word_in_class("pain", WordClass::negative));
}

TEST_CASE("bad inputs are errors") {
  auto s = exact_speaker();
  CHECK_THROWS_WITH_AS(generate_visual_prosody({{1.0, 1.2, "b"}, {0.5, 0.7, "a"}}, F0Track{}, s, 1),
                       doctest::Contains("not in time order"), Error);
  CHECK_THROWS_WITH_AS(generate_visual_prosody({{1.0, 0.5, "b"}}, F0Track{}, s, 1),
                       doctest::Contains("bad interval"), Error);
  F0Track bad;
  bad.f0_hz = {100, 100};
  bad.voiced = {1};
  CHECK_THROWS_WITH_AS(generate_visual_prosody({}, bad, s, 1), doctest::Contains("voicing flags"), Error);
}

TEST_CASE("real speech (MFA): accents raise the brows, hesitations frown, values in range") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  auto s = make_speaker("neutral", 1);
  for (const char* name : {"acoustic_corpus", "cold_corpus"}) {
    CAPTURE(name);
    const std::string base = std::string("data/speech/mfa/") + name;
    auto audio = read_audio(test::shared(base + ".wav"));
    auto words = read_words(test::shared(base + ".TextGrid"), "words");
    auto f0 = track_f0(audio);
    ProsodyGenOptions o;
    o.duration_s = audio.duration_s();
    auto g = generate_visual_prosody(words.items, f0, s, 1, o);
    CHECK(g.curves.frames() == long(std::ceil(audio.duration_s() * 24 - 1e-9)));
    long hes = 0, frowns = 0, brows = 0;
    for (const auto& w : words.items) hes += w.label == "uh" || w.label == "um";
    std::vector<double> peaks;
    for (const auto& e : g.events) {
      frowns += e.rule == "hesitation-frown";
      if (e.rule == "accent-brow" && e.channel == Channel::AU01) {
        ++brows;
        CHECK(e.f0_peak_s - e.onset_s >= 0.10 - 1e-9);
        CHECK(e.f0_peak_s - e.onset_s <= 0.20 + 1e-9);
        CHECK(std::find(peaks.begin(), peaks.end(), e.f0_peak_s) == peaks.end());  // one word per peak
        peaks.push_back(e.f0_peak_s);
      }
    }
    CHECK(frowns == hes);
    // acoustic_corpus is clearly voiced; the cold voice of cold_corpus is mostly creak, which the
    // F0 tracker leaves unvoiced, so few accents are found there.
    if (std::string(name) == "acoustic_corpus") {
      CHECK(hes >= 1);
      CHECK(brows >= 8);
    } else {
      CHECK(hes >= 5);
    }
    for (long k = 0; k < g.curves.frames(); ++k)
      for (int c = 0; c < kNumChannels; ++c) {
        float v = g.curves.values(k, c);
        CHECK(std::isfinite(v));
        if (is_au(channel_at(c)))
          CHECK((v >= 0 && v <= 5));
        else
          CHECK(std::abs(v) < 0.6);
      }
  }
}
