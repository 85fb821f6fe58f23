// TextGrid and words CSV: real MFA (short) and Parselmouth (long, IPA, point tier) files, files
// Praat itself writes (UTF-16, short), round trips checked by Praat, and malformed input.
#include <doctest/doctest.h>

#include <fstream>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
const char* kMfa = "data/speech/mfa/acoustic_corpus.TextGrid";
const char* kCold = "data/speech/mfa/cold_corpus.TextGrid";
const char* kNorth = "data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid";

void write(const fs::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }
std::string slurp(const fs::path& p) { return test::slurp(p.string()); }

// UTF-8 -> UTF-16 (with surrogates), written here independently of the reader's decoder.
std::string to_utf16(const std::string& s, bool big_endian, bool bom) {
  std::u32string cps;
  for (size_t i = 0; i < s.size();) {
    auto c = static_cast<unsigned char>(s[i]);
    int n = c < 0x80 ? 0 : c < 0xE0 ? 1 : c < 0xF0 ? 2 : 3;
    char32_t cp = n == 0 ? c : n == 1 ? (c & 0x1F) : n == 2 ? (c & 0x0F) : (c & 0x07);
    for (int k = 1; k <= n; ++k) cp = (cp << 6) | (static_cast<unsigned char>(s[i + size_t(k)]) & 0x3F);
    cps.push_back(cp);
    i += size_t(n) + 1;
  }
  std::string out;
  auto put = [&](unsigned u) {
    char hi = char(u >> 8), lo = char(u & 0xFF);
    out += big_endian ? hi : lo;
    out += big_endian ? lo : hi;
  };
  if (bom) put(0xFEFF);
  for (char32_t cp : cps) {
    if (cp >= 0x10000) {
      put(0xD800 + ((cp - 0x10000) >> 10));
      put(0xDC00 + ((cp - 0x10000) & 0x3FF));
    } else {
      put(unsigned(cp));
    }
  }
  return out;
}

std::string error_of(const fs::path& p) {
  try {
    read_textgrid(p);
  } catch (const FileError& e) {
    CHECK(e.path() == p);
    return e.what();
  }
  FAIL("no FileError for " << p);
  return {};
}

bool praat_available() { return test::run("command -v praat").code == 0; }

// Asks Praat to describe a TextGrid: per tier "name|interval?|count|label of item 2".
std::string praat_describe(const fs::path& tg, const fs::path& dir) {
  write(dir / "describe.praat",
        "form Describe\n  sentence file\nendform\ntg = Read from file: file$\nn = Get number of tiers\n"
        "writeInfo: \"\"\nfor i to n\n  name$ = Get tier name: i\n  isint = Is interval tier: i\n"
        "  if isint\n    m = Get number of intervals: i\n    lab$ = Get label of interval: i, 2\n"
        "  else\n    m = Get number of points: i\n    lab$ = Get label of point: i, min(2, m)\n  endif\n"
        "  appendInfoLine: name$, \"|\", isint, \"|\", m, \"|\", lab$\nendfor\n");
  auto r = test::run("praat --run '" + (dir / "describe.praat").string() + "' '" + tg.string() + "'");
  REQUIRE_MESSAGE(r.code == 0, r.err);
  return r.out;
}
}  // namespace

TEST_CASE("MFA short-format TextGrids: words and phones tiers") {
  REQUIRE_SHARED(kMfa);
  TextGrid g = read_textgrid(test::shared(kMfa));
  CHECK(g.xmin == 0.0);
  CHECK(g.xmax == 26.72325);
  REQUIRE(g.tiers.size() == 2);
  CHECK(g.tiers[0].name == "words");
  CHECK(g.tiers[1].name == "phones");
  CHECK_FALSE(g.tiers[0].is_point);
  const Tier& w = find_tier(g, "words", kMfa);
  REQUIRE(w.items.size() == 71);  // as ../shared/data/README.md says
  CHECK(w.items[0].label == "");
  CHECK(w.items[0].end_s == 1.05);
  CHECK(w.items[1].label == "this");
  CHECK(w.items[4].label == "acoustic");
  CHECK(w.items[4].start_s == 1.46);
  CHECK(w.items.back().end_s == 26.72325);
  for (size_t i = 1; i < w.items.size(); ++i) CHECK(w.items[i].start_s == w.items[i - 1].end_s);

  REQUIRE_SHARED(kCold);
  Tier cold = read_words(test::shared(kCold));
  CHECK(cold.items.size() == 95);
  CHECK(std::count_if(cold.items.begin(), cold.items.end(),
                      [](const Interval& i) { return i.label == "uh"; }) > 0);
}

TEST_CASE("Parselmouth long-format TextGrid: IPA interval tier and a point tier") {
  REQUIRE_SHARED(kNorth);
  TextGrid g = read_textgrid(test::shared(kNorth));
  CHECK(g.xmax == 1.283265306122449);
  REQUIRE(g.tiers.size() == 2);
  CHECK(g.tiers[0].name == "phonemes");
  REQUIRE(g.tiers[0].items.size() == 16);
  CHECK(g.tiers[0].items[1].label == "\xC3\xB0");  // ð
  CHECK(g.tiers[0].items[5].label == "\xCE\xB8");  // θ
  CHECK(g.tiers[0].items[1].start_s == 0.06834975785384344);
  const Tier& p = g.tiers[1];
  CHECK(p.name == "syllable nuclei");
  CHECK(p.is_point);
  REQUIRE(p.items.size() == 6);
  CHECK(p.items[2].label == "Wind");
  CHECK(p.items[2].start_s == 0.5032518653089622);
  CHECK(p.items[2].end_s == p.items[2].start_s);
  // The default word tier is absent: the error lists what is there.
  try {
    read_words(test::shared(kNorth));
    FAIL("no error");
  } catch (const FileError& e) {
    CHECK(std::string(e.what()).find("no tier named \"words\"; tiers present: \"phonemes\" (interval tier), "
                                     "\"syllable nuclei\" (point tier)") != std::string::npos);
  }
}

TEST_CASE("UTF-16 LE/BE (with and without BOM), UTF-8 BOM and Latin-1 read the same tiers") {
  REQUIRE_SHARED(kNorth);
  auto dir = test::scratch("tg_utf16");
  const std::string utf8 = slurp(test::shared(kNorth));
  TextGrid ref = read_textgrid(test::shared(kNorth));
  for (bool be : {false, true})
    for (bool bom : {true, false}) {
      auto p = dir / ("n_" + std::to_string(be) + std::to_string(bom) + ".TextGrid");
      write(p, to_utf16(utf8, be, bom));
      TextGrid g = read_textgrid(p);
      REQUIRE(g.tiers.size() == 2);
      CHECK(g.tiers[0].items[1].label == ref.tiers[0].items[1].label);
      CHECK(g.tiers[1].items[5].start_s == ref.tiers[1].items[5].start_s);
    }
  write(dir / "bom8.TextGrid", "\xEF\xBB\xBF" + utf8);
  CHECK(read_textgrid(dir / "bom8.TextGrid").tiers[0].items[2].label == "\xC9\x99");  // ə
  // A supplementary-plane label survives the surrogate pair.
  std::string emoji = utf8;
  emoji.replace(emoji.find("\"North\""), 7, "\"\xF0\x9F\x98\x80\"");
  write(dir / "emoji.TextGrid", to_utf16(emoji, true, true));
  CHECK(read_textgrid(dir / "emoji.TextGrid").tiers[1].items[1].label == "\xF0\x9F\x98\x80");
  // Latin-1 (not valid UTF-8): e-acute as the byte E9.
  std::string latin = utf8;
  latin.replace(latin.find("\"North\""), 7, "\"caf\xE9\"");
  write(dir / "latin1.TextGrid", latin);
  CHECK(read_textgrid(dir / "latin1.TextGrid").tiers[1].items[1].label == "caf\xC3\xA9");
  // Odd byte count and a lone surrogate are errors.
  write(dir / "odd.TextGrid", to_utf16(utf8, false, true) + "x");
  CHECK(error_of(dir / "odd.TextGrid").find("odd number of bytes") != std::string::npos);
  std::string lone = to_utf16(utf8, false, true);
  lone.insert(200, std::string("\x00\xD8", 2));
  write(dir / "lone.TextGrid", lone);
  CHECK(error_of(dir / "lone.TextGrid").find("unpaired surrogate") != std::string::npos);
}

TEST_CASE("files Praat writes itself (UTF-16 long text, short text) read back the same") {
  REQUIRE_SHARED(kNorth);
  if (!praat_available()) {
    UPPERFACE_SKIP("praat is not installed");
  }
  auto dir = test::scratch("tg_praat");
  write(dir / "save.praat",
        "form Save\n  sentence in\n  sentence long\n  sentence short\nendform\nRead from file: in$\n"
        "Save as text file: long$\nSave as short text file: short$\n");
  auto r =
      test::run("praat --run '" + (dir / "save.praat").string() + "' '" + test::shared(kNorth).string() +
                "' '" + (dir / "long.TextGrid").string() + "' '" + (dir / "short.TextGrid").string() + "'");
  REQUIRE_MESSAGE(r.code == 0, r.err);
  const std::string long_bytes = slurp(dir / "long.TextGrid");
  // Praat writes non-ASCII text as UTF-16 with a BOM.
  REQUIRE(long_bytes.size() > 2);
  CHECK(((long_bytes[0] == '\xFE' && long_bytes[1] == '\xFF') ||
         (long_bytes[0] == '\xFF' && long_bytes[1] == '\xFE')));
  TextGrid ref = read_textgrid(test::shared(kNorth));
  for (auto name : {"long.TextGrid", "short.TextGrid"}) {
    TextGrid g = read_textgrid(dir / name);
    REQUIRE(g.tiers.size() == ref.tiers.size());
    for (size_t t = 0; t < g.tiers.size(); ++t) {
      CHECK(g.tiers[t].name == ref.tiers[t].name);
      CHECK(g.tiers[t].is_point == ref.tiers[t].is_point);
      REQUIRE(g.tiers[t].items.size() == ref.tiers[t].items.size());
      for (size_t i = 0; i < g.tiers[t].items.size(); ++i) {
        CHECK(g.tiers[t].items[i].label == ref.tiers[t].items[i].label);
        CHECK(g.tiers[t].items[i].start_s == doctest::Approx(ref.tiers[t].items[i].start_s).epsilon(1e-12));
      }
    }
  }
}

TEST_CASE("written TextGrids (long, UTF-8) read back identically and open in Praat") {
  REQUIRE_SHARED(kMfa);
  REQUIRE_SHARED(kNorth);
  auto dir = test::scratch("tg_write");
  for (auto src : {kMfa, kNorth}) {
    TextGrid g = read_textgrid(test::shared(src));
    auto out = dir / fs::path(src).filename();
    write_textgrid(g, out);
    const std::string text = slurp(out);
    CHECK(text.rfind("File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n", 0) == 0);
    CHECK(text.find("item [1]:") != std::string::npos);
    TextGrid r = read_textgrid(out);
    CHECK(r.xmin == g.xmin);
    CHECK(r.xmax == g.xmax);
    REQUIRE(r.tiers.size() == g.tiers.size());
    for (size_t t = 0; t < g.tiers.size(); ++t) {
      CHECK(r.tiers[t].name == g.tiers[t].name);
      CHECK(r.tiers[t].is_point == g.tiers[t].is_point);
      REQUIRE(r.tiers[t].items.size() == g.tiers[t].items.size());
      for (size_t i = 0; i < g.tiers[t].items.size(); ++i) {
        CHECK(r.tiers[t].items[i].start_s == g.tiers[t].items[i].start_s);  // shortest round-trip text
        CHECK(r.tiers[t].items[i].end_s == g.tiers[t].items[i].end_s);
        CHECK(r.tiers[t].items[i].label == g.tiers[t].items[i].label);
      }
    }
  }
  if (praat_available()) {
    CHECK(praat_describe(dir / "acoustic_corpus.TextGrid", dir) ==
          "words|1|71|this\nphones|1|" +
              std::to_string(read_textgrid(test::shared(kMfa)).tiers[1].items.size()) + "|" +
              read_textgrid(test::shared(kMfa)).tiers[1].items[1].label + "\n");
    CHECK(praat_describe(dir / "the_north_wind_and_the_sun.TextGrid", dir) ==
          "phonemes|1|16|\xC3\xB0\nsyllable nuclei|0|6|North\n");
  }
}

TEST_CASE("writing fills gaps of interval tiers so Praat accepts the file, quotes are escaped") {
  auto dir = test::scratch("tg_gaps");
  TextGrid g;
  g.xmin = 0;
  g.xmax = 3;
  g.tiers.push_back({"words", false, {{0.5, 1.0, "say \"hi\""}, {1.5, 2.0, "there"}}});
  g.tiers.push_back({"notes", true, {{0.7, 0.7, "x"}}});
  write_textgrid(g, dir / "g.TextGrid");
  TextGrid r = read_textgrid(dir / "g.TextGrid");
  REQUIRE(r.tiers[0].items.size() == 5);  // "", word, "", word, ""
  CHECK(r.tiers[0].items[1].label == "say \"hi\"");
  CHECK(r.tiers[0].items[2].label == "");
  CHECK(r.tiers[0].items[2].start_s == 1.0);
  CHECK(r.tiers[0].items[4].end_s == 3.0);
  CHECK(r.tiers[1].items[0].start_s == 0.7);
  if (praat_available())
    CHECK(praat_describe(dir / "g.TextGrid", dir) == "words|1|5|say \"hi\"\nnotes|0|1|x\n");
  // An empty grid writes <absent> and reads back empty.
  write_textgrid(TextGrid{0, 1, {}}, dir / "empty.TextGrid");
  CHECK(read_textgrid(dir / "empty.TextGrid").tiers.empty());
  // Overlapping items are refused on save, and nothing is written.
  g.tiers[0].items[1].start_s = 0.8;
  CHECK_THROWS_AS(write_textgrid(g, dir / "bad.TextGrid"), FileError);
  CHECK_FALSE(fs::exists(dir / "bad.TextGrid"));
}

TEST_CASE("tier lookup: exact, case-insensitive, MFA speaker prefix, clear error") {
  TextGrid g;
  g.tiers.push_back({"Speaker1 - words", false, {}});
  g.tiers.push_back({"Speaker1 - phones", false, {}});
  CHECK(find_tier(g, "words", "x").name == "Speaker1 - words");
  CHECK(find_tier(g, "speaker1 - PHONES", "x").name == "Speaker1 - phones");
  g.tiers.push_back({"Speaker2 - words", false, {}});
  CHECK_THROWS_WITH_AS(find_tier(g, "words", "x.TextGrid"),
                       doctest::Contains("no tier named \"words\"; tiers present: \"Speaker1 - words\""),
                       FileError);
  CHECK_THROWS_WITH_AS(find_tier(TextGrid{}, "words", "x.TextGrid"),
                       doctest::Contains("the file has no tiers"), FileError);
}

TEST_CASE("malformed TextGrids each give a FileError with the file and line") {
  REQUIRE_SHARED(kMfa);
  REQUIRE_SHARED(kNorth);
  auto dir = test::scratch("tg_bad");
  const std::string shortf = slurp(test::shared(kMfa));
  const std::string longf = slurp(test::shared(kNorth));
  auto case_ = [&](const std::string& name, const std::string& text) {
    write(dir / name, text);
    return error_of(dir / name);
  };
  auto replace = [](std::string s, const std::string& from, const std::string& to) {
    auto at = s.find(from);
    REQUIRE(at != std::string::npos);
    return s.replace(at, from.size(), to);
  };
  CHECK(case_("empty.TextGrid", "").find("empty file") != std::string::npos);
  CHECK(case_("text.TextGrid", "hello world\n").find("not a Praat text file") != std::string::npos);
  CHECK(case_("binary.TextGrid", "File type = \"ooBinaryFile\"\nObject class = \"TextGrid\"\n")
            .find("binary TextGrid is not supported") != std::string::npos);
  CHECK(case_("pitch.TextGrid", "File type = \"ooTextFile\"\nObject class = \"Pitch 1\"\n0\n1\n")
            .find("line 2: object class is \"Pitch 1\"") != std::string::npos);
  // Truncated in the middle of the words tier (the cut falls after line 100).
  std::string cut = shortf.substr(0, shortf.find("\n", 1200));
  auto e = case_("trunc.TextGrid", cut);
  CHECK(e.find("truncated") != std::string::npos);
  CHECK(e.find("tier 1 \"words\"") != std::string::npos);
  CHECK(case_("trunc_string.TextGrid", shortf.substr(0, shortf.find("\"this\"") + 3))
            .find("line 18: truncated: a string is never closed") != std::string::npos);
  CHECK(case_("badnum.TextGrid", replace(shortf, "\n1.34\n", "\n1.3x4\n"))
            .find("line 20: '1.3x4' is not a number") != std::string::npos);
  CHECK(case_("reversed.TextGrid", replace(longf, "xmax = 0.08867687921858255", "xmax = 0.01"))
            .find("line 21: interval 2 ends (0.01) before it starts (0.06834975785384344)") !=
        std::string::npos);
  CHECK(case_("overlap.TextGrid", replace(shortf, "\n1.2\n1.34\n", "\n1.1\n1.34\n"))
            .find("line 19: interval 3 starts at 1.1, before the previous interval ends (1.2): intervals "
                  "overlap") != std::string::npos);
  CHECK(case_("gridrev.TextGrid", replace(longf, "xmax = 1.283265306122449 \ntiers", "xmax = -1 \ntiers"))
            .find("line 5: TextGrid xmax -1 < xmin 0") != std::string::npos);
  // Counts that disagree with the items: too few intervals -> stray items; too many -> runs into the next
  // tier.
  CHECK(case_("count_low.TextGrid", replace(longf, "points: size = 6", "points: size = 5"))
            .find("after the last tier") != std::string::npos);
  CHECK(case_("count_high.TextGrid", replace(shortf, "\n71\n", "\n72\n"))
            .find("expected the xmin of interval 72") != std::string::npos);
  CHECK(case_("tiers_high.TextGrid", replace(longf, "size = 2", "size = 3")).find("truncated") !=
        std::string::npos);
  CHECK(case_("count_frac.TextGrid", replace(longf, "intervals: size = 16", "intervals: size = 15.5"))
            .find("line 14: the number of intervals is 15.5, not a whole number") != std::string::npos);
  CHECK(case_("count_huge.TextGrid", replace(longf, "intervals: size = 16", "intervals: size = 1e15"))
            .find("not a whole number from 0 to") != std::string::npos);
  CHECK(case_("class.TextGrid", replace(longf, "\"TextTier\"", "\"SoundTier\""))
            .find("unknown tier class \"SoundTier\"") != std::string::npos);
  CHECK(case_("points.TextGrid", replace(longf, "number = 0.5032518653089622", "number = 0.1"))
            .find("point 3 at 0.1 s comes before the previous point") != std::string::npos);
  CHECK(case_("outside.TextGrid", replace(longf, "number = 1.0771021376827508", "number = 7"))
            .find("lies outside the tier") != std::string::npos);
  CHECK(case_("flag.TextGrid", replace(longf, "<exists>", "<maybe>")).find("expected <exists> or <absent>") !=
        std::string::npos);
  CHECK(error_of(dir / "none.TextGrid").find("file not found") != std::string::npos);
}

TEST_CASE("words CSV: round trip with quoting, read_words dispatch, bad files") {
  auto dir = test::scratch("words_csv");
  Tier t{"words", false, {{0.1, 0.4, "hello"}, {0.4, 0.9, "a, \"b\""}, {1.5, 2.0, "\xC3\xB0is"}}};
  write_words_csv(t, dir / "w.csv");
  CHECK(slurp(dir / "w.csv") ==
        "start_s,end_s,word\n0.1,0.4,hello\n0.4,0.9,\"a, \"\"b\"\"\"\n1.5,2,\xC3\xB0is\n");
  Tier r = read_words(dir / "w.csv");
  REQUIRE(r.items.size() == 3);
  CHECK(r.items[1].label == "a, \"b\"");
  CHECK(r.items[2].end_s == 2.0);
  auto err = [&](const std::string& name, const std::string& text) -> std::string {
    write(dir / name, text);
    try {
      read_words_csv(dir / name);
    } catch (const FileError& e) {
      return e.what();
    }
    return "no error";
  };
  CHECK(err("cols.csv", "start,end,word\n").find("needs the columns start_s,end_s,word") !=
        std::string::npos);
  CHECK(err("num.csv", "start_s,end_s,word\n0,x,a\n").find("line 2, column end_s: 'x' is not a number") !=
        std::string::npos);
  CHECK(err("rev.csv", "start_s,end_s,word\n1,0.5,a\n").find("line 2: end_s 0.5 is before start_s 1") !=
        std::string::npos);
  CHECK(err("ovl.csv", "start_s,end_s,word\n0,1,a\n0.5,2,b\n").find("line 3: word starts at 0.5") !=
        std::string::npos);
  CHECK(err("ragged.csv", "start_s,end_s,word\n0,1\n").find("line 2: 2 cells") != std::string::npos);
  CHECK(err("empty.csv", "").find("empty file") != std::string::npos);
}
