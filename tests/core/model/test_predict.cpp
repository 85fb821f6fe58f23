// Speech + words -> model inputs per IPU -> curves, on the MFA recording with the built-in embeddings
// and a random-weight checkpoint (the pipeline's shapes, placement and rest rule, not its quality).
#include <doctest/doctest.h>

#include <cmath>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/text/ipu.hpp"

using namespace upperface;

namespace {
ModelConfig small_builtin_config() { return test::small_builtin_model_config(32, 48, 64); }
std::filesystem::path table_path() {
  return std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / kBuiltinEmbeddingFile;
}
}  // namespace

TEST_CASE("predict: IPU inputs from the MFA recording follow MODEL.md") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const Audio audio = read_audio(test::shared("data/speech/mfa/acoustic_corpus.wav"));
  const Tier words = read_words(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"));
  const auto table = EmbeddingTable::load(table_path());
  const Predictor m(Model::random(small_builtin_config(), 4));
  const auto& cfg = m.config();
  const auto placed = prepare_ipus(m.config(), audio, words, table, {});
  const auto ipus = segment_ipus(words);
  REQUIRE(placed.size() == ipus.size());
  REQUIRE(placed.size() >= 2);
  const auto hz = interpolate_f0(track_f0(audio));
  long prev_end = 0;
  for (size_t i = 0; i < placed.size(); ++i) {
    const auto& in = placed[i].inputs;
    const auto& ipu = ipus[i];
    CHECK(in.words() == int(ipu.words.size()));
    CHECK(in.frames == ipu_frames(ipu.duration_s(), cfg.fps));
    CHECK(in.frames <= cfg.max_frames);
    CHECK(placed[i].start_frame >= prev_end);
    CHECK(std::abs(placed[i].start_frame - ipu.start_s * cfg.fps) <= 1.0);
    prev_end = placed[i].start_frame + in.frames;
    CHECK(in.word_pos(0) == doctest::Approx(0.0));
    for (int w = 0; w < in.words(); ++w) {
      const auto& word = ipu.words[size_t(w)];
      CHECK(in.word_pos(w) == doctest::Approx((word.start_s - ipu.start_s) * 24.0).epsilon(1e-4));
      const long n = long(in.f0_mask.row(w).sum());
      CHECK(n >= 1);
      CHECK(n <= std::max<long>(1, long(std::ceil(word.duration_s() / 0.005))));
      // Frame 0 of the word is the F0 at the first 5 ms frame at or after its start, normalised.
      const long i0 = long(std::ceil(word.start_s / 0.005 - 1e-9));
      CHECK(in.f0(w, 0) == doctest::Approx((hz[size_t(i0)] - 50.0) / 500.0).epsilon(1e-5));
      CHECK((in.f0.row(w).array() >= 0).all());
      CHECK((in.f0.row(w).array() <= 1).all());
    }
    // "," pause words take the table's comma vector.
    for (int w = 0; w < in.words(); ++w)
      if (ipu.words[size_t(w)].label == ",")
        CHECK(in.text.row(w).transpose().isApprox(table.lookup(",").vector));
  }
}

TEST_CASE("predict: curves cover the recording, in OpenFace units, at rest between IPUs") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const Audio audio = read_audio(test::shared("data/speech/mfa/acoustic_corpus.wav"));
  const Tier words = read_words(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"));
  const auto table = EmbeddingTable::load(table_path());
  const Predictor m(Model::random(small_builtin_config(), 4));
  PredictOptions opt;
  opt.utterance.centre.rad = {0.1, 0.0, -0.1};
  opt.utterance.rest_ramp_s = 0.125;  // 3-frame ramps: the recording's pauses are short
  const Curves c = predict_curves(m, audio, words, table, opt);
  CHECK(c.fps == 24.0);
  CHECK(c.frames() == long(std::ceil(audio.duration_s() * 24.0 - 1e-9)));
  for (int ch = 0; ch < kNumAUs; ++ch) {
    CHECK(c.values.col(ch).minCoeff() >= 0.0f);
    CHECK(c.values.col(ch).maxCoeff() <= 5.0f);
  }
  CHECK(c.values.col(index(Channel::RX)).maxCoeff() <= 0.6f + 1e-6f);
  CHECK(c.values.col(index(Channel::RX)).minCoeff() >= -0.4f - 1e-6f);
  // In the middle of a gap longer than two ramps plus a margin, every channel is at rest.
  const auto placed = prepare_ipus(m.config(), audio, words, table, opt);
  bool checked = false;
  for (size_t i = 0; i + 1 < placed.size(); ++i) {
    const long end = placed[i].start_frame + placed[i].inputs.frames, next = placed[i + 1].start_frame;
    if (next - end < 2 * 3 + 1) continue;
    const long mid = (end + next) / 2;
    for (int ch = 0; ch < kNumAUs; ++ch) CHECK(c.values(mid, ch) == doctest::Approx(0.0));
    CHECK(c.values(mid, index(Channel::RX)) == doctest::Approx(0.1));
    CHECK(c.values(mid, index(Channel::RZ)) == doctest::Approx(-0.1));
    checked = true;
  }
  CHECK_MESSAGE(checked, "no gap long enough to be at rest in this recording: the check above ran on none");
}

TEST_CASE("predict: an embedding source of another name or size is refused") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const Audio audio = read_audio(test::shared("data/speech/mfa/acoustic_corpus.wav"));
  const Tier words = read_words(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"));
  const auto table = EmbeddingTable::load(table_path());
  auto cfg = small_builtin_config();
  cfg.text_dim = 768;
  cfg.text_embedding.clear();
  CHECK_THROWS_WITH_AS(predict_curves(Predictor(Model::random(cfg, 1)), audio, words, table, {}),
                       doctest::Contains("expects text_dim 768"), Error);
  cfg = small_builtin_config();
  cfg.text_embedding = "precomputed";
  CHECK_THROWS_WITH_AS(predict_curves(Predictor(Model::random(cfg, 1)), audio, words, table, {}),
                       doctest::Contains("trained with word embeddings \"precomputed\""), Error);
}
