// ELAN .eaf: the committed hand-written examples (EAF 3.0 schema) read, round trips through the
// writer and through update_eaf_tier, and one clear error for each kind of broken file.
#include <doctest/doctest.h>

#include <fstream>
#include <functional>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/eaf.hpp"
#include "upperface/formats/textgrid.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

fs::path fixture(const std::string& name) {
  return fs::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures/eaf" / name;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}

const Tier& tier(const TextGrid& g, const std::string& name) { return find_tier(g, name, "test"); }

}  // namespace

TEST_CASE("eaf: the hand-written two-tier example reads as its time-aligned tiers") {
  const TextGrid g = read_eaf(fixture("two_speakers.eaf"));
  // "gloss" (REF_ANNOTATIONs, no times of its own) is left out; "empty" has no annotations.
  REQUIRE(g.tiers.size() == 3);
  CHECK(g.tiers[0].name == "words");
  CHECK(g.tiers[1].name == "brows");
  CHECK(g.tiers[2].name == "empty");
  const Tier& w = g.tiers[0];
  REQUIRE(w.items.size() == 3);  // sorted by time although a3 comes before a2 in the file
  CHECK(w.items[0].start_s == doctest::Approx(0.120));
  CHECK(w.items[0].end_s == doctest::Approx(0.480));
  CHECK(w.items[0].label == "author");
  CHECK(w.items[1].label == "of the & \"danger\"");
  CHECK(w.items[1].start_s == doctest::Approx(0.530));
  CHECK(w.items[2].label == "trail");
  CHECK(w.items[2].end_s == doctest::Approx(1.720));
  CHECK(g.tiers[1].items.size() == 1);
  CHECK(g.tiers[1].items[0].label == "raise");
  CHECK(g.xmax == doctest::Approx(1.720));
  CHECK_FALSE(w.is_point);

  // read_words and read_tiers dispatch on the extension.
  const Tier rw = read_words(fixture("two_speakers.eaf"), "words");
  CHECK(rw.items.size() == 3);
  CHECK(read_tiers(fixture("two_speakers.eaf")).tiers.size() == 3);
  CHECK(error_of([] { read_words(fixture("two_speakers.eaf"), "phones"); }).find("\"words\"") !=
        std::string::npos);
}

TEST_CASE("eaf: write_eaf then read_eaf gives the same tiers, in whole milliseconds") {
  const fs::path dir = test::scratch("eaf_roundtrip");
  TextGrid g;
  g.xmax = 3;
  g.tiers.push_back(
      Tier{"words", false, {{0.0, 0.25, ""}, {0.25, 0.6004, "héllo"}, {0.7, 1.5, "<wörld> & co"}}});
  g.tiers.push_back(Tier{"annotations", false, {{1.0, 2.5, "brow raise"}}});
  EafWriteOptions opt;
  opt.media = dir / "rec.wav";
  write_eaf(g, dir / "out.eaf", opt);
  const std::string text = test::slurp((dir / "out.eaf").string());
  CHECK(text.find("FORMAT=\"3.0\"") != std::string::npos);
  CHECK(text.find("EAFv3.0.xsd") != std::string::npos);
  CHECK(text.find("TIME_UNITS=\"milliseconds\"") != std::string::npos);
  CHECK(text.find("RELATIVE_MEDIA_URL=\"./rec.wav\"") != std::string::npos);
  CHECK(text.find("LINGUISTIC_TYPE_ID=\"default-lt\"") != std::string::npos);
  CHECK(text.find("STEREOTYPE=\"Included_In\"") != std::string::npos);
  CHECK(text.find("TIME_VALUE=\"600\"") != std::string::npos);  // 0.6004 s rounded to ms

  const TextGrid back = read_eaf(dir / "out.eaf");
  REQUIRE(back.tiers.size() == 2);
  const Tier& w = tier(back, "words");
  REQUIRE(w.items.size() == 2);  // the empty interval is a gap in ELAN
  CHECK(w.items[0].start_s == doctest::Approx(0.25));
  CHECK(w.items[0].end_s == doctest::Approx(0.600));
  CHECK(w.items[0].label == "héllo");
  CHECK(w.items[1].label == "<wörld> & co");
  CHECK(tier(back, "annotations").items[0].end_s == doctest::Approx(2.5));

  // And a TextGrid written from the EAF holds the same labelled intervals.
  write_tiers(back, dir / "out.TextGrid");
  const Tier tg = read_words(dir / "out.TextGrid", "words");
  long labelled = 0;
  for (const auto& iv : tg.items) labelled += !iv.label.empty();
  CHECK(labelled == 2);

  // Point tiers and sub-millisecond intervals cannot be written; nothing is left behind.
  TextGrid pts;
  pts.tiers.push_back(Tier{"beats", true, {{1, 1, "x"}}});
  CHECK(error_of([&] { write_eaf(pts, dir / "p.eaf"); }).find("point tier") != std::string::npos);
  CHECK_FALSE(fs::exists(dir / "p.eaf"));
  TextGrid tiny;
  tiny.tiers.push_back(Tier{"w", false, {{1.0, 1.0002, "x"}}});
  CHECK(error_of([&] { write_eaf(tiny, dir / "t.eaf"); }).find("shorter than 1 ms") != std::string::npos);
}

TEST_CASE("eaf: update_eaf_tier replaces one tier and keeps the rest of the document") {
  const fs::path dir = test::scratch("eaf_update");
  fs::copy_file(fixture("two_speakers.eaf"), dir / "a.eaf");
  fs::copy_file(fixture("two_speakers.eaf"), dir / "b.eaf");
  Tier brows{"brows", false, {{0.2, 0.9, "raise"}, {1.0, 1.2, "frown"}}};
  update_eaf_tier(dir / "a.eaf", brows);
  const TextGrid g = read_eaf(dir / "a.eaf");
  REQUIRE(g.tiers.size() == 3);
  const Tier& b = tier(g, "brows");
  REQUIRE(b.items.size() == 2);
  CHECK(b.items[1].label == "frown");
  CHECK(b.items[1].start_s == doctest::Approx(1.0));
  CHECK(tier(g, "words").items.size() == 3);  // untouched
  const std::string text = test::slurp((dir / "a.eaf").string());
  CHECK(text.find("CONTROLLED_VOCABULARY CV_ID=\"brow-cv\"") != std::string::npos);
  CHECK(text.find("REF_ANNOTATION ANNOTATION_ID=\"a4\" ANNOTATION_REF=\"a1\"") != std::string::npos);
  CHECK(text.find("urn:nl-mpi-tools-elan-eaf") != std::string::npos);
  CHECK(text.find("TIME_SLOT_ID=\"ts7\"") == std::string::npos);  // the old brows slots are gone
  CHECK(text.find("lastUsedAnnotationId\">11<") != std::string::npos);

  // A new tier is added with the default type; a tier with dependents is refused.
  update_eaf_tier(dir / "a.eaf", Tier{"notes", false, {{0.5, 0.7, "n"}}});
  CHECK(tier(read_eaf(dir / "a.eaf"), "notes").items.size() == 1);
  CHECK(test::slurp((dir / "a.eaf").string()).find("LINGUISTIC_TYPE_ID=\"default-lt\"") != std::string::npos);
  const std::string before = test::slurp((dir / "b.eaf").string());
  const std::string e = error_of([&] {
    update_eaf_tier(dir / "b.eaf", Tier{"words", false, {{0, 1, "x"}}});
  });
  CHECK(e.find("dependent tier \"gloss\"") != std::string::npos);
  CHECK(test::slurp((dir / "b.eaf").string()) == before);
}

TEST_CASE("eaf: broken files give one error naming the file and the problem") {
  const fs::path dir = test::scratch("eaf_bad");
  std::string e = error_of([] { read_eaf(fixture("unknown_slot.eaf")); });
  CHECK(e.find("unknown_slot.eaf") != std::string::npos);
  CHECK(e.find("annotation a2") != std::string::npos);
  CHECK(e.find("\"ts9\" is not a time slot") != std::string::npos);

  e = error_of([] { read_eaf(fixture("overlap.eaf")); });
  CHECK(e.find("overlap.eaf") != std::string::npos);
  CHECK(e.find("tier \"words\": annotation \"world\" (0.4 s .. 0.9 s) overlaps \"hello\"") !=
        std::string::npos);

  auto write = [&](const std::string& name, const std::string& s) {
    std::ofstream(dir / name, std::ios::binary) << s;
    return dir / name;
  };
  const fs::path bad_xml = write("x.eaf", "<ANNOTATION_DOCUMENT><HEADER></ANNOTATION_DOCUMENT>");
  e = error_of([&] { read_eaf(bad_xml); });
  CHECK(e.find("x.eaf: line 1: not well-formed XML") != std::string::npos);
  const fs::path other = write("o.eaf", "<?xml version=\"1.0\"?><svg/>");
  CHECK(error_of([&] { read_eaf(other); }).find("not <ANNOTATION_DOCUMENT>") != std::string::npos);
  const fs::path unaligned = write("u.eaf",
                                   "<ANNOTATION_DOCUMENT><HEADER TIME_UNITS=\"milliseconds\"/><TIME_ORDER>\n"
                                   "<TIME_SLOT TIME_SLOT_ID=\"ts1\"/></TIME_ORDER></ANNOTATION_DOCUMENT>");
  e = error_of([&] { read_eaf(unaligned); });
  CHECK(e.find("line 2: time slot ts1 has no TIME_VALUE") != std::string::npos);
  const fs::path nan = write("n.eaf",
                             "<ANNOTATION_DOCUMENT><HEADER/><TIME_ORDER><TIME_SLOT TIME_SLOT_ID=\"ts1\" "
                             "TIME_VALUE=\"1.5e3\"/></TIME_ORDER></ANNOTATION_DOCUMENT>");
  CHECK(error_of([&] { read_eaf(nan); }).find("not a whole number of milliseconds") != std::string::npos);
  const fs::path empty = write("e.eaf", "");
  CHECK(error_of([&] { read_eaf(empty); }).find("empty file") != std::string::npos);
  CHECK(error_of([&] { read_eaf(dir / "missing.eaf"); }).find("missing.eaf") != std::string::npos);
}
