// Streamed prediction: frames handed out IPU by IPU, in order, equal to predict_curves' curves.
#include <doctest/doctest.h>

#include <atomic>
#include <filesystem>
#include <stdexcept>

#include "core/small_model.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/embedding_table.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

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

// Streams, checks the chunks are contiguous and in order, returns them joined and their count.
Curves streamed(const Predictor& p, const PredictOptions& opt, int* chunks) {
  const auto& s = speech();
  Curves joined;
  long next = 0;
  *chunks = 0;
  const Curves whole =
      predict_curves_streamed(p, s.audio, s.words, table(), opt, [&](long first, const Curves& c) {
        CHECK(first == next);
        CHECK(c.frames() > 0);
        CHECK(c.fps == p.config().fps);
        joined.values.conservativeResize(first + c.frames(), kNumChannels);
        joined.values.middleRows(first, c.frames()) = c.values;
        next = first + c.frames();
        ++*chunks;
      });
  CHECK(next == whole.frames());
  joined.fps = whole.fps;
  CHECK((joined.values - whole.values).cwiseAbs().maxCoeff() == 0.0f);
  return whole;
}

}  // namespace

TEST_CASE("predict streamed: the frames arrive IPU by IPU, in order, and equal predict_curves") {
  const auto& s = speech();
  ModelConfig cfg = test::small_builtin_model_config(16, 32, 16);
  const long n_ipus = long(prepare_ipus(cfg, s.audio, s.words, table(), {}).size());
  REQUIRE(n_ipus >= 2);
  SUBCASE("autoregressive, greedy") {
    const Predictor p(Model::random(cfg, 5));
    PredictOptions opt;
    opt.utterance.centre.rad = {0.05, -0.02, 0.0};
    int chunks = 0;
    const Curves c = streamed(p, opt, &chunks);
    CHECK(chunks == n_ipus + (c.frames() > 0 ? 1 : 0));  // one per IPU, then the trailing rest
    const Curves ref = predict_curves(p, s.audio, s.words, table(), opt);
    REQUIRE(ref.frames() == c.frames());
    CHECK((ref.values - c.values).cwiseAbs().maxCoeff() < 1e-5f);
  }
  SUBCASE("autoregressive, the mean of sampled draws") {
    const Predictor p(Model::random(cfg, 6));
    PredictOptions opt = demo_predict_options();
    opt.draws = 3;
    int chunks = 0;
    const Curves c = streamed(p, opt, &chunks);
    const Curves ref = predict_curves(p, s.audio, s.words, table(), opt);
    CHECK((ref.values - c.values).cwiseAbs().maxCoeff() < 1e-4f);
  }
  SUBCASE("frame decoder, expected values") {
    cfg.extensions.push_back("frame_decoder");
    const Predictor p(Model::random(cfg, 7));
    const PredictOptions opt = demo_predict_options(p);
    REQUIRE(opt.utterance.expected);
    int chunks = 0;
    const Curves c = streamed(p, opt, &chunks);
    const Curves ref = predict_curves(p, s.audio, s.words, table(), opt);
    CHECK((ref.values - c.values).cwiseAbs().maxCoeff() < 1e-5f);
  }
}

TEST_CASE("predict streamed: a stop request ends it with Interrupted, and the sink's exception propagates") {
  const auto& s = speech();
  const Predictor p(Model::random(test::small_builtin_model_config(16, 32, 16), 5));
  std::atomic<bool> stop{true};
  Progress pr;
  pr.stop = &stop;
  CHECK_THROWS_AS(predict_curves_streamed(p, s.audio, s.words, table(), {}, {}, pr), Interrupted);
  int calls = 0;
  CHECK_THROWS_WITH(predict_curves_streamed(p, s.audio, s.words, table(), {},
                                            [&](long, const Curves&) {
                                              ++calls;
                                              throw std::runtime_error("client gone");
                                            }),
                    "client gone");
  CHECK(calls == 1);
}
