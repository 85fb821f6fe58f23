// One entry point for both checkpoint formats: a tiny random LSTM baseline and a small transformer
// loaded by Predictor::load and run through predict_curves on espeak-ng speech.
#include <doctest/doctest.h>

#include <cmath>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

train::LstmConfig tiny_lstm() {
  train::LstmConfig c;  // the default data keys; tiny layers
  c.enc_units = {5, 4};
  c.dec_units = {4, 3};
  c.bins = 16;
  c.text_dim = 100;
  c.text_embedding = kBuiltinEmbeddingName;
  return c;
}

const EmbeddingTable& table() {
  static const EmbeddingTable t =
      EmbeddingTable::load(fs::path(UPPERFACE_SOURCE_DIR) / "assets" / kBuiltinEmbeddingFile);
  return t;
}

struct Spoken {
  Audio audio;
  Tier words;
};
const Spoken& speech() {
  static const Spoken s = [] {
    auto sp = synthesize(
        "Author of the danger trail, Philip Steels, etc. For the twentieth time that evening "
        "the two men shook hands.",
        Voice::parse("en-us"));
    return Spoken{sp.audio, Tier{"words", false, sp.words}};
  }();
  return s;
}

fs::path tiny_lstm_file(const std::string& name, uint64_t seed) {
  const auto p = test::scratch(name) / "lstm.safetensors";
  train::LstmModel(tiny_lstm(), seed).save(p);
  return p;
}

}  // namespace

TEST_CASE("predictor: an LSTM checkpoint predicts the argmax of its per-frame logits per IPU") {
  const auto path = tiny_lstm_file("predictor_lstm", 3);
  const Predictor p = Predictor::load(path);
  CHECK(p.format() == "upperface-lstm");
  CHECK(p.arch() == "lstm");
  REQUIRE(p.lstm() != nullptr);
  CHECK(p.transformer() == nullptr);
  CHECK(p.config().bins == 16);
  CHECK(p.config().text_embedding == kBuiltinEmbeddingName);

  const auto& s = speech();
  PredictOptions opt;
  opt.utterance.centre.rad = {0.1, 0.0, -0.05};
  opt.utterance.rest_ramp_s = 0.125;  // 3-frame ramps: the sentence's pauses are short
  const Curves c = predict_curves(p, s.audio, s.words, table(), opt);
  CHECK(c.fps == 24.0);
  CHECK(c.frames() == long(std::ceil(s.audio.duration_s() * 24.0 - 1e-9)));

  // Each IPU on its own, through the model's own logits: the batched, threaded path must agree.
  const auto placed = prepare_ipus(p.config(), s.audio, s.words, table(), opt);
  REQUIRE(placed.size() >= 2);
  auto model = p.lstm()->clone();
  for (const auto& ipu : placed) {
    const auto& in = ipu.inputs;
    const int W = in.words(), L = p.config().f0_frames_per_word, E = 100, T = in.frames, V = 16;
    train::Batch b;
    b.resize(1, W, L, E, T);
    for (int w = 0; w < W; ++w) {
      for (int l = 0; l < L; ++l)
        b.f0[size_t(w * L + l)] = in.f0(w, l), b.f0_mask[size_t(w * L + l)] = in.f0_mask(w, l);
      for (int e = 0; e < E; ++e) b.text[size_t(w * E + e)] = in.text(w, e);
      b.word_pos[size_t(w)] = in.word_pos(w);
      b.word_mask[size_t(w)] = 1;
    }
    for (int t = 0; t < T; ++t) b.frame_mask[size_t(t)] = 1;
    const auto logits = model->logits(b);  // [1,C,T,V]
    for (int ch = 0; ch < kNumChannels; ++ch)
      for (int t = 0; t < T; t += 7) {
        const float* row = logits.data() + (size_t(ch) * T + size_t(t)) * V;
        const int k = int(std::max_element(row, row + V) - row);
        const double x = (k + 0.5) / V;
        const double want =
            ch < kNumAUs ? x * 5.0 : (x - 0.5) * 2 * 0.5 + opt.utterance.centre.rad[size_t(ch - kNumAUs)];
        CHECK(c.values(ipu.start_frame + t, ch) == doctest::Approx(want).epsilon(1e-6));
      }
  }
  // Between the IPUs the face is at rest, as for the transformer (AU 0, rotations at the centre).
  // The longest gap between IPUs must hold both 3-frame ramps and a margin, or nothing is checked.
  REQUIRE(placed.size() >= 2);
  long gap0 = 0, gap1 = 0;
  for (size_t i = 0; i + 1 < placed.size(); ++i) {
    const long e = placed[i].start_frame + placed[i].inputs.frames, n = placed[i + 1].start_frame;
    if (n - e > gap1 - gap0) gap0 = e, gap1 = n;
  }
  REQUIRE(gap1 - gap0 >= 2 * 3 + 1);
  const long mid = (gap0 + gap1) / 2;
  CHECK(c.values(mid, 0) == doctest::Approx(0.0));
  CHECK(c.values(mid, index(Channel::RX)) == doctest::Approx(0.1));
}

TEST_CASE("predictor: LSTM output does not depend on threads or batching, sampling follows its seed") {
  const Predictor p = Predictor::load(tiny_lstm_file("predictor_lstm_threads", 5));
  const auto& s = speech();
  PredictOptions a, b;
  a.utterance.threads = 1;
  a.utterance.batch = 1;
  b.utterance.threads = 2;
  const Curves ca = predict_curves(p, s.audio, s.words, table(), a);
  const Curves cb = predict_curves(p, s.audio, s.words, table(), b);
  CHECK(ca.values == cb.values);

  PredictOptions s1 = b;
  s1.utterance.decode.sample = true;
  s1.utterance.decode.seed = 7;
  auto s2 = s1;
  s2.utterance.threads = 1;
  auto s3 = s1;
  s3.utterance.decode.seed = 8;
  const Curves x1 = predict_curves(p, s.audio, s.words, table(), s1);
  CHECK(x1.values == predict_curves(p, s.audio, s.words, table(), s2).values);
  CHECK(x1.values != predict_curves(p, s.audio, s.words, table(), s3).values);
  CHECK(x1.values != cb.values);
}

TEST_CASE("predictor: draws = N is the mean of N seeded draws, the demo decoding is 8 draws at T 1") {
  const Predictor p = Predictor::load(tiny_lstm_file("predictor_draws", 5));
  const auto& s = speech();
  PredictOptions one;
  one.utterance.decode.sample = true;
  one.utterance.decode.seed = 3;
  PredictOptions three = one;
  three.draws = 3;
  const Curves mean = predict_curves(p, s.audio, s.words, table(), three);
  Curves want = predict_curves(p, s.audio, s.words, table(), one);
  for (uint64_t seed : {4, 5}) {
    one.utterance.decode.seed = seed;
    want.values += predict_curves(p, s.audio, s.words, table(), one).values;
  }
  want.values /= 3.f;
  REQUIRE(mean.frames() == want.frames());
  CHECK((mean.values - want.values).cwiseAbs().maxCoeff() < 1e-6f);
  one.utterance.decode.seed = 3;
  CHECK(mean.values != predict_curves(p, s.audio, s.words, table(), one).values);  // not one draw

  PredictOptions greedy;
  greedy.draws = 2;
  CHECK_THROWS_AS(predict_curves(p, s.audio, s.words, table(), greedy), Error);  // draws need sampling
  const PredictOptions demo = demo_predict_options();
  CHECK(demo.utterance.decode.sample);
  CHECK(demo.draws == 8);
  CHECK(demo.utterance.decode.temperature == 1.0f);
}

TEST_CASE("predictor: a transformer checkpoint gives what the same Model in memory gives") {
  const ModelConfig cfg = test::small_builtin_model_config(16, 24, 16);
  const auto path = test::scratch("predictor_tf") / "tf.safetensors";
  Model::random(cfg, 2).save(path, DType::F16);
  const Predictor p = Predictor::load(path);
  CHECK(p.arch() == "transformer");
  REQUIRE(p.transformer() != nullptr);
  const auto& s = speech();
  CHECK(predict_curves(p, s.audio, s.words, table(), {}).values ==
        predict_curves(Predictor(Model::load(path)), s.audio, s.words, table(), {}).values);
}

TEST_CASE("predictor: unknown formats, missing configs and wrong embeddings are clear errors") {
  const auto dir = test::scratch("predictor_bad");
  const float one = 1.f;
  SafeTensorsWriter st;
  st.set_metadata("config", R"({"format": "gpt2", "version": 1})");
  st.add("a", {1}, &one);
  st.write(dir / "gpt2.safetensors");
  CHECK_THROWS_WITH_AS(Predictor::load(dir / "gpt2.safetensors"),
                       doctest::Contains("gpt2.safetensors: config format 'gpt2' is neither"), FileError);
  SafeTensorsWriter bare;
  bare.add("a", {1}, &one);
  bare.write(dir / "bare.safetensors");
  CHECK_THROWS_WITH_AS(Predictor::load(dir / "bare.safetensors"), doctest::Contains("no __metadata__.config"),
                       FileError);
  CHECK_THROWS_AS(Predictor::load(dir / "missing.safetensors"), FileError);
  // An LSTM trained on other embeddings refuses the built-in table.
  auto cfg = tiny_lstm();
  cfg.text_dim = 7;
  cfg.text_embedding = "precomputed";
  train::LstmModel(cfg, 1).save(dir / "other.safetensors");
  const Predictor p = Predictor::load(dir / "other.safetensors");
  CHECK_THROWS_WITH_AS(predict_curves(p, speech().audio, speech().words, table(), {}),
                       doctest::Contains("trained with word embeddings \"precomputed\""), Error);
}
