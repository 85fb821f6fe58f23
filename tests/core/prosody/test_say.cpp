// The say pipeline in the core: files of a session, durations, and attaching a prediction.
#include <doctest/doctest.h>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/prosody/say.hpp"

using namespace upperface;

TEST_CASE("say_to_folder writes a loadable session, attach_prediction adds one entry") {
  auto dir = test::scratch("say_core");
  SayOptions opt;
  auto r = say_to_folder("Philip never saw the trail.", dir, opt);
  CHECK(r.utterance.speech.words.size() == 5);
  CHECK(r.utterance.truth.curves.synthetic);
  auto s = load_session(r.session_path);
  CHECK(s.predictions.empty());
  CHECK(s.ground_truth->synthetic);
  // A negation is in the text: the synthetic truth frowns and shakes on "never".
  bool frown = false, shake = false;
  for (const auto& e : r.utterance.truth.events) {
    frown = frown || (e.rule == "negation-frown" && e.word == "never");
    shake = shake || (e.rule == "negation-shake" && e.word == "never");
  }
  CHECK(frown);
  CHECK(shake);
  Curves pred = r.utterance.truth.curves;
  pred.synthetic = false;
  pred.source = "model:test";
  attach_prediction(r, "greedy", pred, "test.safetensors", {{"mode", "greedy"}});
  attach_prediction(r, "greedy", pred, "test.safetensors", {{"mode", "greedy"}});  // replaces
  auto s2 = load_session(r.session_path);
  REQUIRE(s2.predictions.size() == 1);
  CHECK(s2.predictions[0].name == "greedy");
  CHECK(read_curves_csv(s2.predictions[0].path).frames() == pred.frames());
  CHECK_THROWS_AS(attach_prediction(r, "a/b", pred, "m"), Error);
}
