// espeak-ng synthesis: word timings agree with the audio, voices and parameters take effect.
#include <doctest/doctest.h>

#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/speech/synth.hpp"

using namespace upperface;

namespace {
double rms(const Audio& a, double t0, double t1) {
  long i0 = std::max(0L, long(t0 * a.sample_rate)),
       i1 = std::min(long(a.samples.size()), long(t1 * a.sample_rate));
  double s = 0;
  for (long i = i0; i < i1; ++i) s += double(a.samples[size_t(i)]) * a.samples[size_t(i)];
  return i1 > i0 ? std::sqrt(s / double(i1 - i0)) : 0.0;
}
}  // namespace

TEST_CASE("word timings agree with the audio: loud inside words, silent in the gaps") {
  const std::string text = "Author of the danger trail, Philip Steels, etc. I do not know.";
  auto sp = synthesize(text, Voice::parse("en-us+m3"));
  CHECK(sp.audio.sample_rate == 22050);
  const std::vector<std::string> expect = {"Author", "of",  "the", "danger", "trail", "Philip",
                                           "Steels", "etc", "I",   "do",     "not",   "know"};
  REQUIRE(sp.words.size() == expect.size());
  int gaps = 0;
  for (size_t i = 0; i < expect.size(); ++i) {
    const auto& w = sp.words[i];
    CAPTURE(w.label);
    CHECK(w.label == expect[i]);
    CHECK(w.end_s > w.start_s);
    CHECK(w.end_s <= sp.audio.duration_s());
    CHECK(rms(sp.audio, w.start_s, w.end_s) > 0.02);  // speech, not silence
    if (i + 1 < expect.size()) {
      const auto& next = sp.words[i + 1];
      CHECK(next.start_s >= w.end_s);
      if (next.start_s - w.end_s > 1e-9) {
        ++gaps;
        CHECK(next.start_s - w.end_s >= 0.05);
        CHECK(rms(sp.audio, w.end_s, next.start_s) < 2e-3);
      }
    }
  }
  // The pauses are where the punctuation is: after "trail," "Steels," "etc." and nowhere else
  // between the words of one phrase.
  CHECK(gaps >= 3);
  CHECK(sp.words[4].end_s < sp.words[5].start_s);   // trail, | Philip
  CHECK(sp.words[6].end_s < sp.words[7].start_s);   // Steels, | etc
  CHECK(sp.words[7].end_s < sp.words[8].start_s);   // etc. | I
  CHECK(sp.words[1].end_s == sp.words[2].start_s);  // of the
  // The leading and trailing silences are silent and outside every word.
  CHECK(sp.words.front().start_s >= 0.29);
  CHECK(rms(sp.audio, 0, 0.29) < 1e-6);
  CHECK(rms(sp.audio, sp.words.back().end_s, sp.audio.duration_s()) < 2e-3);
}

TEST_CASE("a number spoken as several words stays one written word, a dash is no word") {
  auto sp = synthesize("In 1996 - they left.", Voice::parse("en-gb"));
  REQUIRE(sp.words.size() == 4);
  CHECK(sp.words[1].label == "1996");
  CHECK(sp.words[1].duration_s() > 0.5);  // "nineteen ninety-six"
}

TEST_CASE("voice, rate and pitch change the speech") {
  auto base = synthesize("This is a test of the voice.", Voice::parse("en-us"));
  Voice fast = Voice::parse("en-us");
  fast.rate = 350;
  auto quick = synthesize("This is a test of the voice.", fast);
  CHECK(quick.words.back().end_s - quick.words.front().start_s <
        0.7 * (base.words.back().end_s - base.words.front().start_s));
  auto female = synthesize("This is a test of the voice.", Voice::parse("en-us+f2"));
  CHECK(female.audio.samples != base.audio.samples);
  auto scot = synthesize("This is a test of the voice.", Voice::parse("en-gb-scotland+f2"));
  CHECK(scot.voice.spec() == "en-gb-scotland+f2");
  CHECK(scot.audio.samples != female.audio.samples);
  CHECK(Voice::parse("en-sc+m3").language == "en-gb-scotland");
}

TEST_CASE("bad voices and empty text are clear errors") {
  CHECK_THROWS_WITH_AS(Voice::parse("xx-yy"), doctest::Contains("unknown voice language 'xx-yy'"), Error);
  CHECK_THROWS_WITH_AS(Voice::parse("en-us+nosuch"), doctest::Contains("unknown voice variant 'nosuch'"),
                       Error);
  CHECK_THROWS_WITH_AS(synthesize(" -- ... ", Voice{}), doctest::Contains("no word"), Error);
  Voice v;
  v.rate = 10;
  CHECK_THROWS_WITH_AS(synthesize("hello", v), doctest::Contains("rate"), Error);
}

TEST_CASE("isolated synthesis gives the same samples whatever was synthesised before") {
  SynthOptions iso;
  iso.isolated = true;
  const std::string a = "Author of the danger trail, Philip Steels, etc.";
  const auto first = synthesize(a, Voice::parse("en-us+m3"), iso);
  const auto other = synthesize("For the twentieth time that evening the two men shook hands.",
                                Voice::parse("en-gb+f2"), iso);
  const auto again = synthesize(a, Voice::parse("en-us+m3"), iso);
  CHECK(first.audio.samples == again.audio.samples);
  REQUIRE(first.words.size() == again.words.size());
  for (size_t i = 0; i < first.words.size(); ++i) {
    CHECK(first.words[i].start_s == again.words[i].start_s);
    CHECK(first.words[i].end_s == again.words[i].end_s);
  }
  CHECK(other.audio.samples != first.audio.samples);
  CHECK(first.words.size() == 8);
  // A failure inside the child process comes back as the same error.
  Voice bad;
  bad.language = "xx-nosuch";
  CHECK_THROWS_WITH_AS(synthesize("hello", bad, iso), doctest::Contains("cannot select voice 'xx-nosuch'"),
                       Error);
}
