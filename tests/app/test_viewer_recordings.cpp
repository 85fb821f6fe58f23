// upperface-view on real recordings (private Xvfb, xvfb.hpp): a session whose words are an ELAN
// .eaf (edit, save, reopen, the file read back by the core), the spectrogram and intensity panels of
// the MFA recording, and a session with a source video made here from frames the project renders.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <string>

#include "app/run.hpp"
#include "app/xvfb.hpp"
#include "shared_data.hpp"
#include "upperface/formats/eaf.hpp"

namespace fs = std::filesystem;

namespace {

std::string viewer() { return UPPERFACE_VIEWER; }
std::string cli(const std::string& args) { return std::string(UPPERFACE_CLI) + " " + args; }
std::string on_display() { return test::Xvfb::get()->env(); }
std::string q(const fs::path& p) {
  std::string s = "'";
  s += p.string();
  s += '\'';
  return s;
}

#define REQUIRE_VIEWER()                                                      \
  do {                                                                        \
    if (viewer().empty()) {                                                   \
      MESSAGE("skipped: upperface-view was not built");                       \
      return;                                                                 \
    }                                                                         \
    std::string why;                                                          \
    if (!test::Xvfb::get(&why)) FAIL("no X display for the viewer: " << why); \
  } while (0)

test::RunResult run_script(const fs::path& dir, const std::string& script, const std::string& extra = "") {
  std::ofstream(dir / "script.txt") << script;
  return test::run("HOME=" + dir.string() + " " + on_display() + viewer() + " --script " +
                   (dir / "script.txt").string() + " --screenshots " + (dir / "shots").string() + " " +
                   extra);
}

const char* kMfaWav = "data/speech/mfa/acoustic_corpus.wav";
const char* kMfaWords = "data/speech/mfa/acoustic_corpus.TextGrid";

}  // namespace

TEST_CASE("viewer: a session with ELAN .eaf words: edit a boundary, save into the .eaf, reopen") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("viewer_eaf");
  auto w = test::run(cli("words " + q(test::shared(kMfaWords)) + " -o " + q(dir / "words.eaf")));
  REQUIRE_MESSAGE(w.code == 0, w.err);
  auto n = test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                         q(dir / "words.eaf") + " --tier words -o " + q(dir / "eaf.session.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  // In the .eaf the silences are gaps, so "acoustic" [1.46, 1.89] is item 3 and "corpus" item 4.
  const std::string script = "open " + (dir / "eaf.session.json").string() + R"(
expect label words 3 acoustic
expect label words 4 corpus
zoom 0 4
drag-boundary words 3 end 2.0
expect boundary words 4 start 2.0 0.01
expect modified 1
screenshot eaf-dragged words
key ctrl+s
expect modified 0
reopen
expect label words 3 acoustic
expect boundary words 3 end 2.0 0.01
expect boundary words 4 start 2.0 0.01
screenshot eaf-reopened window
)";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  // The core reads the saved file back: the boundary moved, whole milliseconds, the rest kept.
  const upperface::TextGrid g = upperface::read_eaf(dir / "words.eaf");
  REQUIRE(g.tiers.size() == 2);  // words and phones
  const upperface::Tier& words = g.tiers[0];
  REQUIRE(words.items.size() > 4);
  CHECK(words.items[3].label == "acoustic");
  CHECK(std::abs(words.items[3].end_s - 2.0) < 0.011);
  CHECK(words.items[4].start_s == words.items[3].end_s);
  CHECK(std::abs(words.items[3].end_s * 1000 - std::round(words.items[3].end_s * 1000)) < 1e-9);
  CHECK(g.tiers[1].name == "phones");
  CHECK(g.tiers[1].items.size() == upperface::read_tiers(test::shared(kMfaWords)).tiers[1].items.size() - [] {
    long silences = 0;
    for (const auto& iv : upperface::read_tiers(test::shared(kMfaWords)).tiers[1].items)
      silences += iv.label.empty();
    return size_t(silences);
  }());
  // The annotation tiers went into the session's TextGrid beside it, as for any session.
  CHECK(fs::exists(dir / "eaf.session.annotations.TextGrid"));
}

TEST_CASE("viewer: the spectrogram (wide- and narrow-band) and intensity of the MFA recording") {
  REQUIRE_VIEWER();
  REQUIRE_SHARED(kMfaWav);
  const fs::path dir = test::scratch("viewer_spectrogram");
  fs::copy_file(test::shared(kMfaWords), dir / "words.TextGrid");
  auto n = test::run(cli("session new --audio " + q(test::shared(kMfaWav)) + " --words " +
                         q(dir / "words.TextGrid") + " -o " + q(dir / "mfa.session.json")));
  REQUIRE_MESSAGE(n.code == 0, n.err);
  // "acoustic corpus" at 1.46-2.49 s; the whole recording; then narrow-band zoomed in, 40 dB range.
  const std::string script = "open " + (dir / "mfa.session.json").string() + R"(
zoom 1.2 2.8
wait-spectrogram
screenshot spectrogram-wide spectrogram
screenshot spectrogram-window window
fit
wait-spectrogram
screenshot spectrogram-fit spectrogram
spectrogram narrow 40 4000
zoom 1.2 2.8
wait-spectrogram
screenshot spectrogram-narrow spectrogram
play 1.0
expect playhead 1.0 0.04
spectrogram off
wait 2
screenshot spectrogram-off window
)";
  auto r = run_script(dir, script);
  INFO(r.err);
  REQUIRE(r.code == 0);
  for (const char* shot : {"spectrogram-wide", "spectrogram-fit", "spectrogram-narrow", "spectrogram-off"})
    CHECK(fs::exists(dir / "shots" / (std::string(shot) + ".png")));
}
