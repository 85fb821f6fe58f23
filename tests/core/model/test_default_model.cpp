// The bundled checkpoints follow the speech, judged on what `say` shows for each (its own decoding,
// demo_predict_options(Predictor): the expectation, or the mean of 8 draws): on the
// bundled sentence the predicted AU01 is higher around the accented content words than elsewhere,
// over four sentences it correlates with the rule-based AU01, and it does so because of the speech
// and the words (dropping both loses the correlation); random models of the same shapes do not pass.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>

#include "shared_data.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

const fs::path kAssets = fs::path(UPPERFACE_SOURCE_DIR) / "assets";

struct Contrast {
  double near = 0, elsewhere = 0;  // mean predicted AU01 (raw units) in / outside the accent windows
  double pcc = 0;                  // Pearson r over the spoken frames with the generator's noise-free AU01
  double pcc_dropped = 0;          // the same with F0 and text dropped (predict --drop speech --drop text)
  int accents = 0;
};

// A sentence as the tests judge it: espeak-ng speech and the generator's noise-free AU01 curve and
// accent peaks, made once per process.
struct Reference {
  Speech sp;
  Curves gen;
  std::vector<double> peaks;  // F0 peak times of the accented words
};
Reference make_reference(const std::string& text) {
  Reference r;
  r.sp = synthesize(text, Voice::parse("en-us"));  // the voice `upperface demo` uses
  ProsodyGenOptions g;
  g.noise = false;
  const auto gen =
      generate_visual_prosody(r.sp.words, track_f0(r.sp.audio), make_speaker("neutral", 1), 1, g);
  for (const auto& e : gen.events)
    if (e.rule == "accent-brow" && e.channel == Channel::AU01) r.peaks.push_back(e.f0_peak_s);
  r.gen = gen.curves;
  return r;
}

// Accents are defined without the model: the generator's accent rule (a content word holding an F0
// peak) on the same speech, with no random gating. "Near" = within 0.25 s of an accent's F0 peak;
// "elsewhere" = the other frames inside the spoken words. The correlation is taken over the spoken
// frames only: over the whole file the rest ramps between IPUs would correlate with anything.
Contrast au01_contrast(const Predictor& p, const Reference& ref, const EmbeddingTable& table) {
  const Speech& sp = ref.sp;
  const Curves& gen_curves = ref.gen;
  const std::vector<double>& peaks = ref.peaks;
  const Tier words{"words", false, sp.words};
  PredictOptions opt = demo_predict_options(p);  // what `say` shows
  const Curves c = predict_curves(p, sp.audio, words, table, opt);
  opt.drop_speech = opt.drop_text = true;
  const Curves d = predict_curves(p, sp.audio, words, table, opt);
  Contrast out;
  out.accents = int(peaks.size());
  double sn = 0, se = 0;
  long nn = 0, ne = 0;
  std::vector<long> spoken_frames;
  for (long k = 0; k < std::min(c.frames(), gen_curves.frames()); ++k) {
    const double t = double(k) / c.fps;
    bool spoken = false;
    for (const auto& w : sp.words) spoken = spoken || (t >= w.start_s && t < w.end_s);
    if (!spoken) continue;
    spoken_frames.push_back(k);
    bool near = false;
    for (double pk : peaks) near = near || std::abs(t - pk) <= 0.25;
    (near ? sn : se) += c.values(k, index(Channel::AU01));
    (near ? nn : ne) += 1;
  }
  REQUIRE(spoken_frames.size() > 10);
  auto pearson = [&](const Curves& x) {
    double ma = 0, mb = 0, sab = 0, saa = 0, sbb = 0;
    for (long k : spoken_frames) ma += x.values(k, 0), mb += gen_curves.values(k, 0);
    ma /= double(spoken_frames.size()), mb /= double(spoken_frames.size());
    for (long k : spoken_frames) {
      const double a = x.values(k, 0) - ma, b = gen_curves.values(k, 0) - mb;
      sab += a * b, saa += a * a, sbb += b * b;
    }
    return saa > 0 && sbb > 0 ? sab / std::sqrt(saa * sbb) : 0.0;
  };
  out.pcc = pearson(c);
  out.pcc_dropped = pearson(d);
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

// Four sentences: the bundled one and three more, with negations, valence and comma pauses.
std::vector<std::string> test_sentences() {
  return {bundled_sentence(), "I did not think that we would ever see the ocean again.",
          "Please bring the red book to the kitchen before dinner, and then call your mother.",
          "She was happy, but the weather was terrible all week."};
}

struct Verdict {
  double contrast = 0;          // bundled sentence: near - elsewhere
  double r = 0, r_dropped = 0;  // means over the sentences
  bool follows() const { return contrast > 0.15 && r >= 0.3 && r - r_dropped >= 0.2; }
};

// The criterion: on the bundled sentence AU01 at least 0.15 higher within 0.25 s of the accents' F0
// peaks than elsewhere; over the four sentences a mean Pearson r of at least 0.3 with the rule-based
// AU01, and at least 0.2 more than the same model gets with F0 and text dropped (what it does from
// positions alone: on the bundled sentence a brow that rises after the IPU's start and falls at its
// end already correlates, so the contrast alone could be met without reading the speech).
Verdict judge(const Predictor& p, const EmbeddingTable& table, const std::string& who) {
  Verdict v;
  static const std::vector<Reference> refs = [] {
    std::vector<Reference> r;
    for (const auto& text : test_sentences()) r.push_back(make_reference(text));
    return r;
  }();
  for (size_t i = 0; i < refs.size(); ++i) {
    const Contrast m = au01_contrast(p, refs[i], table);
    MESSAGE(who << " sentence " << i << ": AU01 near accents " << m.near << ", elsewhere " << m.elsewhere
                << " (" << m.accents << " accents); r " << m.pcc << ", inputs dropped " << m.pcc_dropped);
    if (i == 0) {
      REQUIRE(m.accents >= 3);
      v.contrast = m.near - m.elsewhere;
    }
    v.r += m.pcc / double(refs.size());
    v.r_dropped += m.pcc_dropped / double(refs.size());
  }
  return v;
}

// The random-weight check: the criterion is not met by chance.
void check_random_fails(const Predictor& p, const EmbeddingTable& table) {
  if (p.lstm()) {
    for (uint64_t seed : {1, 2}) {
      const Predictor r(train::LstmModel(p.lstm()->cfg(), seed).inference());
      CHECK_FALSE(judge(r, table, "random LSTM seed " + std::to_string(seed)).follows());
    }
  } else {
    const Predictor r(Model::random(p.config(), 1));
    CHECK_FALSE(judge(r, table, "random transformer").follows());
  }
}

void check_follows_accents(const fs::path& path) {
  REQUIRE(fs::exists(path));
  const Predictor p = Predictor::load(path);
  const Verdict v = judge(p, load_builtin_embeddings(kAssets), path.filename().string());
  INFO(path.string() << ": contrast " << v.contrast << ", mean r " << v.r << ", inputs dropped "
                     << v.r_dropped);
  CHECK(v.follows());
}

}  // namespace

TEST_CASE("default model: what say shows follows the accents and the speech") {
  check_follows_accents(kAssets / "model.safetensors");
}

TEST_CASE("default model: random weights of its shape do not meet the criterion") {
  const fs::path path = kAssets / "model.safetensors";
  REQUIRE(fs::exists(path));
  check_random_fails(Predictor::load(path), load_builtin_embeddings(kAssets));
}

TEST_CASE("autoregressive transformer: what say shows (the mean of 8 draws) follows the accents and the speech") {
  check_follows_accents(kAssets / "transformer-ar.safetensors");
}

TEST_CASE("baseline: what say shows follows the accents and the speech") {
  check_follows_accents(kAssets / "baseline-lstm.safetensors");
}

TEST_CASE("baseline: random weights of its shape do not meet the criterion") {
  check_random_fails(Predictor::load(kAssets / "baseline-lstm.safetensors"),
                     load_builtin_embeddings(kAssets));
}
