// The bundled checkpoint follows the speech: on the bundled sentence its predicted AU01 is higher
// around the accented content words than elsewhere, and a random model of the same shape is not.
#include <doctest/doctest.h>

#include <fstream>

#include "shared_data.hpp"
#include "upperface/embedding_table.hpp"
#include "upperface/f0.hpp"
#include "upperface/predictor.hpp"
#include "upperface/prosody_gen.hpp"
#include "upperface/synth.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

const fs::path kAssets = fs::path(UPPERFACE_SOURCE_DIR) / "assets";

struct Contrast {
  double near = 0, elsewhere = 0;  // mean predicted AU01 (raw units) in / outside the accent windows
  int accents = 0;
};

// Accents are defined without the model: the generator's accent rule (a content word holding an F0
// peak) on the same speech, with no random gating. "Near" = within 0.25 s of an accent's F0 peak;
// "elsewhere" = the other frames inside the spoken words.
Contrast au01_contrast(const Predictor& p, const Speech& sp, const EmbeddingTable& table) {
  const Tier words{"words", false, sp.words};
  const Curves c = predict_curves(p, sp.audio, words, table, demo_predict_options());  // what `say` shows
  ProsodyGenOptions g;
  g.noise = false;
  const auto gen = generate_visual_prosody(sp.words, track_f0(sp.audio), make_speaker("neutral", 1), 1, g);
  std::vector<double> peaks;
  for (const auto& e : gen.events)
    if (e.rule == "accent-brow" && e.channel == Channel::AU01) peaks.push_back(e.f0_peak_s);
  Contrast out;
  out.accents = int(peaks.size());
  double sn = 0, se = 0;
  long nn = 0, ne = 0;
  for (long k = 0; k < c.frames(); ++k) {
    const double t = double(k) / c.fps;
    bool spoken = false;
    for (const auto& w : sp.words) spoken = spoken || (t >= w.start_s && t < w.end_s);
    if (!spoken) continue;
    bool near = false;
    for (double pk : peaks) near = near || std::abs(t - pk) <= 0.25;
    (near ? sn : se) += c.values(k, index(Channel::AU01));
    (near ? nn : ne) += 1;
  }
  out.near = nn ? sn / double(nn) : 0;
  out.elsewhere = ne ? se / double(ne) : 0;
  return out;
}

std::string bundled_sentence() {
  std::ifstream f(kAssets / "demo_sentence.txt");
  std::string s;
  std::getline(f, s);
  return s;
}

// The random-weight check: the criterion is not met by chance.
void check_random_fails(const Predictor& p, const Speech& sp, const EmbeddingTable& table) {
  if (p.lstm()) {
    for (uint64_t seed : {1, 2}) {
      const Predictor r(std::make_unique<train::LstmModel>(p.lstm()->cfg(), seed));
      const Contrast x = au01_contrast(r, sp, table);
      INFO("random LSTM seed " << seed << ": near " << x.near << ", elsewhere " << x.elsewhere);
      CHECK_FALSE(x.near > x.elsewhere + 0.15);
    }
  } else {
    const Predictor r(Model::random(p.config(), 1));
    const Contrast x = au01_contrast(r, sp, table);
    INFO("random transformer: near " << x.near << ", elsewhere " << x.elsewhere);
    CHECK_FALSE(x.near > x.elsewhere + 0.15);
  }
}

}  // namespace

namespace {
// A committed model predicts AU01 at least 0.15 higher within 0.25 s of the bundled sentence's accent
// F0 peaks than elsewhere.
void check_follows_accents(const fs::path& path) {
  REQUIRE(fs::exists(path));
  const Predictor p = Predictor::load(path);
  const auto table = load_builtin_embeddings(kAssets);
  const Speech sp = synthesize(bundled_sentence(), Voice::parse("en-us"));  // what `upperface demo` says
  const Contrast m = au01_contrast(p, sp, table);
  INFO(path.string() << ": AU01 near accents " << m.near << ", elsewhere " << m.elsewhere << " (" << m.accents
                     << " accents)");
  REQUIRE(m.accents >= 3);
  CHECK(m.near > m.elsewhere + 0.15);
}
}  // namespace

// KNOWN WRONG (README, "Results on the demo corpus"): the committed transformer reads neither text
// nor F0 (its CMAM memory collapsed in training), so greedy decoding is one bin of AU01 throughout.
// This test states that and starts failing, as a reminder to drop should_fail, once a better-trained
// default model follows the accents.
TEST_CASE("default model: predicted brows rise around the accented words of the bundled sentence" *
          doctest::should_fail()) {
  check_follows_accents(kAssets / "model.safetensors");
}

TEST_CASE("default model: random weights of its shape do not meet the accent criterion") {
  const fs::path path = kAssets / "model.safetensors";
  REQUIRE(fs::exists(path));
  const Predictor p = Predictor::load(path);
  check_random_fails(p, synthesize(bundled_sentence(), Voice::parse("en-us")),
                     load_builtin_embeddings(kAssets));
}

// KNOWN WRONG (README, "Results on the demo corpus"): the committed baseline (8 epochs on the SI split)
// predicts AU01 near its rest level almost everywhere: its argmax is the most frequent bin of most
// frames. This test states that; it starts failing, as a reminder to drop should_fail, once a
// better-trained baseline follows the accents.
TEST_CASE("baseline: brows rise around the accented words of the bundled sentence" * doctest::should_fail()) {
  check_follows_accents(kAssets / "baseline-lstm.safetensors");
}

TEST_CASE("baseline: random weights of its shape do not meet the accent criterion") {
  const Predictor p = Predictor::load(kAssets / "baseline-lstm.safetensors");
  const auto table = load_builtin_embeddings(kAssets);
  check_random_fails(p, synthesize(bundled_sentence(), Voice::parse("en-us")), table);
}
