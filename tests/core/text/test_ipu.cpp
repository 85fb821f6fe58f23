// IPU segmentation per MODEL.md on crafted tiers and on the real MFA alignments (expected IPUs
// computed by an independent Python script over the TextGrid text, see the comments).
#include <doctest/doctest.h>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/text/ipu.hpp"

using namespace upperface;

namespace {
std::string joined(const Ipu& u) {
  std::string s;
  for (const auto& w : u.words) s += (s.empty() ? "" : " ") + w.label;
  return s;
}
Tier tier(std::vector<Interval> items) { return Tier{"words", false, std::move(items)}; }
}  // namespace

TEST_CASE("silence labels") {
  for (auto s : {"", " ", "sil", "SIL", "sp", "<sil>", "<SP>", "pau", "<p:>", "#", "_", "silence", " sil "})
    CHECK_MESSAGE(is_silence_label(s), s);
  for (auto s : {"spn", "<unk>", "a", ",", "uh", "silent"}) CHECK_FALSE_MESSAGE(is_silence_label(s), s);
}

TEST_CASE("frames an IPU needs") {
  CHECK(ipu_frames(124.0 / 24.0, 24.0) == 124);
  CHECK(ipu_frames(124.0 / 24.0 + 0.001, 24.0) == 125);
  CHECK(ipu_frames(1.0, 24.0) == 24);
  CHECK(ipu_frames(0.0, 24.0) == 1);
  CHECK(ipu_frames(0.01, 24.0) == 1);
}

TEST_CASE("long silences cut, short ones become \",\" words spanning them") {
  auto t = tier({{0.0, 0.5, ""},
                 {0.5, 0.8, "hello"},
                 {0.8, 1.0, "sil"},    // 0.2 s exactly: not longer than 0.2 -> ","
                 {1.0, 1.3, "there"},  // then a gap in the tier (no interval) of 0.1 s
                 {1.4, 1.6, "big"},
                 {1.6, 1.7, "sp"},
                 {1.7, 1.81, ""},  // sp + "" = 0.21 s: longer than 0.2 -> new IPU
                 {1.81, 2.0, "world"},
                 {2.0, 2.3, "again"},
                 {2.3, 3.0, ""}});
  auto ipus = segment_ipus(t);
  REQUIRE(ipus.size() == 2);
  CHECK(joined(ipus[0]) == "hello , there , big");
  CHECK(ipus[0].start_s == 0.5);
  CHECK(ipus[0].end_s == 1.6);
  CHECK(ipus[0].words[1].start_s == 0.8);
  CHECK(ipus[0].words[1].end_s == 1.0);
  CHECK(ipus[0].words[3].start_s == 1.3);
  CHECK(ipus[0].words[3].end_s == 1.4);
  CHECK(joined(ipus[1]) == "world again");
  CHECK(ipus[1].start_s == 1.81);
  CHECK(ipus[1].end_s == 2.3);
  // A larger threshold joins them with a "," spanning the whole silence.
  IpuOptions o;
  o.min_pause_s = 0.5;
  auto one = segment_ipus(t, o);
  REQUIRE(one.size() == 1);
  CHECK(joined(one[0]) == "hello , there , big , world again");
  CHECK(one[0].words[5].duration_s() == doctest::Approx(0.21));
  // No words at all: no IPU.
  CHECK(segment_ipus(tier({{0, 1, ""}, {1, 2, "sil"}})).empty());
}

TEST_CASE("over-long IPUs split at the longest pause, else at the middle word boundary") {
  // 10 frames max at 10 fps = 1 s. Words: a b , c d with pauses of 0.1 and 0.15 s.
  IpuOptions o;
  o.fps = 10;
  o.max_frames = 10;
  auto t = tier({{0.0, 0.4, "a"}, {0.5, 0.9, "b"}, {1.05, 1.3, "c"}, {1.3, 1.6, "d"}});
  auto ipus = segment_ipus(t, o);
  REQUIRE(ipus.size() == 2);
  CHECK(joined(ipus[0]) == "a , b");  // split at the 0.15 s pause, which disappears
  CHECK(joined(ipus[1]) == "c d");
  CHECK(ipus[1].start_s == 1.05);
  // Touching words: cut at the boundary nearest the middle, recursively.
  auto flat = tier({{0, 0.3, "w1"}, {0.3, 0.6, "w2"}, {0.6, 0.9, "w3"}, {0.9, 1.2, "w4"}, {1.2, 2.0, "w5"}});
  auto parts =
      segment_ipus(flat, o);  // 20 frames: middle 1.0 -> cut at 0.9; [w4 w5] (11 frames) -> cut at 1.2
  REQUIRE(parts.size() == 3);
  CHECK(joined(parts[0]) == "w1 w2 w3");
  CHECK(joined(parts[1]) == "w4");
  CHECK(joined(parts[2]) == "w5");
  for (const auto& p : parts) CHECK(ipu_frames(p.duration_s(), o.fps) <= o.max_frames);
}

TEST_CASE("max_words counts \",\" tokens, the recursion leaves every part within the limit") {
  // a , b , c d is 6 tokens: split at the 0.1 s pause, then b , c d (4) at the 0.05 s one.
  IpuOptions w;
  w.max_words = 3;
  auto t2 = tier({{0, 0.2, "a"}, {0.3, 0.5, "b"}, {0.55, 0.7, "c"}, {0.7, 0.9, "d"}});
  auto parts = segment_ipus(t2, w);
  REQUIRE(parts.size() == 3);
  CHECK(joined(parts[0]) == "a");
  CHECK(joined(parts[1]) == "b");
  CHECK(joined(parts[2]) == "c d");
}

TEST_CASE("bad tiers and options are clear errors") {
  IpuOptions o;
  o.fps = 10;
  o.max_frames = 5;
  CHECK_THROWS_WITH_AS(
      segment_ipus(tier({{0, 0.2, "ok"}, {0.2, 1.0, "loooong"}}), o),
      doctest::Contains("word \"loooong\" at 0.200-1.000 s lasts 0.800 s, longer than max_frames 5"), Error);
  CHECK_THROWS_WITH_AS(segment_ipus(Tier{"nuclei", true, {{0.1, 0.1, "a"}}}),
                       doctest::Contains("\"nuclei\" is a point tier"), Error);
  CHECK_THROWS_WITH_AS(segment_ipus(tier({{0, 1, "a"}, {0.5, 1.5, "b"}})),
                       doctest::Contains("starts before the previous word ends"), Error);
  IpuOptions bad;
  bad.fps = 0;
  CHECK_THROWS_AS(segment_ipus(tier({}), bad), Error);
  bad = {};
  bad.max_frames = 0;
  CHECK_THROWS_AS(segment_ipus(tier({}), bad), Error);
  bad = {};
  bad.min_pause_s = -1;
  CHECK_THROWS_AS(segment_ipus(tier({}), bad), Error);
}

TEST_CASE("word references index the tier's non-silence intervals") {
  auto t = tier({{0, 0.5, ""},
                 {0.5, 0.8, "hello"},
                 {0.8, 0.9, "sp"},
                 {0.9, 1.0, "there"},
                 {1.0, 2.0, ""},
                 {2.0, 2.5, ","}});  // a real word spelled ","
  auto ipus = segment_ipus(t);
  REQUIRE(ipus.size() == 2);
  auto r0 = word_refs(ipus[0], t);
  REQUIRE(r0.size() == 3);
  CHECK(r0[0].index == 0);
  CHECK(r0[1].index == -1);
  CHECK(r0[1].text == ",");
  CHECK(r0[2].index == 1);
  auto r1 = word_refs(ipus[1], t);
  REQUIRE(r1.size() == 1);
  CHECK(r1[0].index == 2);
}

TEST_CASE("real MFA alignments: IPUs as computed independently") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.TextGrid");
  // Expected from a 30-line Python reading of the TextGrid (gap > 0.2 cuts, 0 < gap <= 0.2 is ",",
  // split at the longest pause, else at the midpoint boundary; frames = ceil(24 d)).
  struct Want {
    double start, end;
    size_t tokens;
    const char* text;
  };
  const Want acoustic[] = {
      {1.05, 3.93, 11, "this is the acoustic corpus i'm talking pretty fast here there's"},
      {3.93, 6.81, 14, "nothing going else going on we're just yknow there's some speech errors but who"},
      {6.98, 7.54, 1, "cares"},
      {8.02, 11.8, 10, "um , this is me talking really slow and slightly"},
      {12.14, 13.9, 3, "lower in intensity"},
      {14.87, 17.19, 5, "we're just saying some words"},
      {18.35, 19.41, 1, "and"},
      {19.65, 22.33, 8, "here's some more words , words word words"},
      {22.9, 23.53, 1, "um"},
      {24.15, 25.25, 7, "and that should be all , thanks"},
  };
  Tier words = read_words(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"));
  auto ipus = segment_ipus(words);
  REQUIRE(ipus.size() == std::size(acoustic));
  for (size_t i = 0; i < ipus.size(); ++i) {
    CHECK(ipus[i].start_s == acoustic[i].start);
    CHECK(ipus[i].end_s == acoustic[i].end);
    CHECK(ipus[i].words.size() == acoustic[i].tokens);
    CHECK(joined(ipus[i]) == acoustic[i].text);
    CHECK(ipu_frames(ipus[i].duration_s(), 24) <= 124);
  }
  // Every word of the tier appears exactly once, in order, with its WordRef index.
  long next = 0;
  for (const auto& u : ipus)
    for (const auto& r : word_refs(u, words))
      if (r.index >= 0) CHECK(r.index == next++);
  CHECK(next == 58);

  REQUIRE_SHARED("data/speech/mfa/cold_corpus.TextGrid");
  auto cold = segment_ipus(read_words(test::shared("data/speech/mfa/cold_corpus.TextGrid")));
  REQUIRE(cold.size() == 9);
  CHECK(joined(cold[0]) ==
        "uh , so this is , the sick , corpus , uh , i have a , cold so i probably sound quite");
  CHECK(ipu_frames(cold[0].duration_s(), 24) == 104);
  CHECK(joined(cold[8]) == "alright , thanks");
  CHECK(cold[8].start_s == 23.87);
}
