// Every prefix and many byte corruptions of the real word, OpenFace and session files either
// parse or throw one FileError: nothing crashes, hangs or throws anything else. CRLF files read
// the same as LF ones.
#include <doctest/doctest.h>

#include <fstream>
#include <random>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/openface.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
void write(const fs::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }

// Runs `read` on each variant of `bytes`; counts outcomes; fails on any exception but FileError.
// `in_memory` readers take the bytes directly (no file write per variant: the disk is shared).
template <class Read>
void survive(const std::string& bytes, const fs::path& file, Read read, size_t step, int mutations,
             bool in_memory = false) {
  long ok = 0, refused = 0;
  auto attempt = [&](const std::string& variant) {
    if (!in_memory) write(file, variant);
    try {
      read(file, variant);
      ++ok;
    } catch (const FileError& e) {
      CHECK(std::string(e.what()).rfind(file.string() + ": ", 0) == 0);
      ++refused;
    }
  };
  for (size_t n = 0; n < bytes.size(); n += step) attempt(bytes.substr(0, n));
  std::mt19937 rng(12345);
  const char junk[] = {'"', '\n', '0', '-', 'x', ',', '<', '\0', '\xFF', ' ', '.', 'e'};
  for (int i = 0; i < mutations; ++i) {
    std::string v = bytes;
    for (int k = 0; k < 3; ++k) v[rng() % v.size()] = junk[rng() % sizeof junk];
    attempt(v);
  }
  CHECK(refused > 0);
  MESSAGE(file.filename().string() << ": " << ok << " variants parsed, " << refused
                                   << " refused with a FileError");
}

std::string crlf(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '\n') o += '\r';
    o += c;
  }
  return o;
}
}  // namespace

TEST_CASE("truncated and corrupted TextGrids never crash") {
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid");
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.TextGrid");
  auto dir = test::scratch("robust_tg");
  survive(
      test::slurp(test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid").string()),
      dir / "n.TextGrid", [](const fs::path& p, const std::string& b) { parse_textgrid(b, p); }, 3, 1000,
      true);
  survive(
      test::slurp(test::shared("data/speech/mfa/acoustic_corpus.TextGrid").string()), dir / "a.TextGrid",
      [](const fs::path& p, const std::string& b) { parse_textgrid(b, p); }, 5, 1000, true);
}

TEST_CASE("truncated and corrupted OpenFace / curves / session files never crash") {
  REQUIRE_SHARED("data/openface/greta_AUParser_example.csv");
  auto dir = test::scratch("robust_csv");
  const std::string greta = test::slurp(test::shared("data/openface/greta_AUParser_example.csv").string());
  survive(
      greta, dir / "g.csv", [](const fs::path& p, const std::string&) { read_openface(p); }, 211, 60);
  OpenFaceData d = read_openface(test::shared("data/openface/greta_AUParser_example.csv"));
  survive(
      curves_csv_text(d.curves), dir / "c.csv",
      [](const fs::path& p, const std::string&) { read_curves_csv(p); }, 197, 60);
  const std::string session =
      R"({"format": "upperface-session", "version": 1, "audio": "a.wav", "words": {"path": "a.TextGrid",)"
      R"( "tier": "words"}, "predictions": [{"name": "p", "path": "p.csv", "decoding": {"mode": "greedy"}}]})";
  survive(
      session, dir / "s.json",
      [](const fs::path& p, const std::string&) { load_session(p, SessionLoadOptions{false}); }, 5, 60);
}

TEST_CASE("CRLF line endings read the same as LF") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.TextGrid");
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid");
  REQUIRE_SHARED("data/openface/pyfeat_OpenFace_Test.csv");
  auto dir = test::scratch("robust_crlf");
  for (auto src : {"data/speech/mfa/acoustic_corpus.TextGrid",
                   "data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid"}) {
    write(dir / "x.TextGrid", crlf(test::slurp(test::shared(src).string())));
    TextGrid a = read_textgrid(test::shared(src)), b = read_textgrid(dir / "x.TextGrid");
    REQUIRE(a.tiers.size() == b.tiers.size());
    for (size_t t = 0; t < a.tiers.size(); ++t) {
      REQUIRE(a.tiers[t].items.size() == b.tiers[t].items.size());
      for (size_t i = 0; i < a.tiers[t].items.size(); ++i) {
        CHECK(a.tiers[t].items[i].label == b.tiers[t].items[i].label);
        CHECK(a.tiers[t].items[i].end_s == b.tiers[t].items[i].end_s);
      }
    }
  }
  write(dir / "o.csv", crlf(test::slurp(test::shared("data/openface/pyfeat_OpenFace_Test.csv").string())));
  OpenFaceData a = read_openface(test::shared("data/openface/pyfeat_OpenFace_Test.csv"));
  OpenFaceData b = read_openface(dir / "o.csv");
  CHECK((a.curves.values.array() == b.curves.values.array()).all());
}
