// `upperface say` as a user runs it: the files it writes, their labels, determinism, exit codes.
#include <doctest/doctest.h>

#include <fstream>

#include "app/run.hpp"
#include "app/xvfb.hpp"
#include "shared_data.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"

using namespace upperface;

TEST_CASE("say writes speech, words, synthetic ground truth and a session") {
  auto dir = test::scratch("say_cli");
  auto r = test::run(std::string(UPPERFACE_CLI) + " say \"I do not know, Tom. What a wonderful day!\" -o " +
                     (dir / "a").string() + " --voice en-gb+f2 --style expressive --seed 4");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("SYNTHETIC") != std::string::npos);
  auto s = load_session(dir / "a" / "session.json");
  REQUIRE(s.ground_truth.has_value());
  CHECK(s.ground_truth->synthetic);
  CHECK(s.extra.at("voice") == "en-gb+f2");
  auto audio = read_audio(s.audio);
  CHECK(audio.sample_rate == 22050);
  auto words = read_words(s.words.path, "words");
  std::vector<std::string> labels;
  for (const auto& w : words.items)
    if (!w.label.empty()) labels.push_back(w.label);
  CHECK(labels == std::vector<std::string>{"I", "do", "not", "know", "Tom", "What", "a", "wonderful", "day"});
  auto gt = read_curves_csv(s.ground_truth->path);
  CHECK(gt.synthetic);
  CHECK(gt.fps == 24.0);
  CHECK(gt.source.find("synthetic:upperface-rules-v1 style=expressive") == 0);
  CHECK(std::abs(gt.duration_s() - audio.duration_s()) < 1.0 / 24 + 1e-9);

  // The same command again gives the same ground truth, byte for byte.
  auto r2 = test::run(std::string(UPPERFACE_CLI) + " say \"I do not know, Tom. What a wonderful day!\" -o " +
                      (dir / "b").string() + " --voice en-gb+f2 --style expressive --seed 4");
  REQUIRE(r2.code == 0);
  CHECK(test::slurp((dir / "a" / "ground_truth_synthetic.csv").string()) ==
        test::slurp((dir / "b" / "ground_truth_synthetic.csv").string()));
}

TEST_CASE("say: usage errors exit 2, run-time failures exit 1") {
  auto dir = test::scratch("say_cli_bad");
  const std::string cli = UPPERFACE_CLI;
  auto r = test::run(cli + " say \"hello\" -o " + dir.string() + " --voice xx-yy");
  CHECK(r.code == 2);
  CHECK(r.err.find("unknown voice language 'xx-yy'") != std::string::npos);
  CHECK(test::run(cli + " say \"hello\"").code == 2);           // no -o
  CHECK(test::run(cli + " say -o " + dir.string()).code == 2);  // no text
  CHECK(test::run(cli + " say \"hello\" -o " + dir.string() + " --rate 5").code == 2);
  CHECK(test::run(cli + " say \"hello\" -o " + dir.string() + " --style grumpy").code == 2);
  auto e = test::run(cli + " say \" ... \" -o " + dir.string());
  CHECK(e.code == 1);
  CHECK(e.err.find("no word") != std::string::npos);
  auto h = test::run(cli + " say --help");
  CHECK(h.code == 0);
  CHECK(h.out.find("ground_truth_synthetic.csv") != std::string::npos);
  auto v = test::run(cli + " say --list-voices");
  CHECK(v.code == 0);
  CHECK(v.out.find("en-gb-scotland") != std::string::npos);
}

TEST_CASE("embeddings lookup shows the fallback used") {
  auto r = test::run(std::string(UPPERFACE_CLI) + " embeddings lookup the \"don't\" Zqxjkv");
  REQUIRE(r.code == 0);
  CHECK(r.out.find("the\texact\tthe") != std::string::npos);
  CHECK(r.out.find("don't\tsplit\tdo+not") != std::string::npos);
  CHECK(r.out.find("Zqxjkv\tunknown\t<unk>") != std::string::npos);
  CHECK(test::run(std::string(UPPERFACE_CLI) + " embeddings frobnicate").code == 2);
  auto bad = test::run(std::string(UPPERFACE_CLI) + " embeddings lookup --table /nonexistent.ufemb x");
  CHECK(bad.code == 1);
  CHECK(bad.err.find("/nonexistent.ufemb: cannot open") != std::string::npos);
}

TEST_CASE("a say session opens in the viewer, its ground truth shown as synthetic") {
  const std::string viewer = UPPERFACE_VIEWER;
  if (viewer.empty()) {
    UPPERFACE_SKIP("no viewer binary");
  }
  std::string why;
  const test::Xvfb* display = test::Xvfb::get(&why);
  if (!display) FAIL("no X display for the viewer: " << why);
  auto dir = test::scratch("say_view");
  auto r = test::run(std::string(UPPERFACE_CLI) + " say \"Never say it, Tom.\" -o " + (dir / "s").string());
  REQUIRE(r.code == 0);
  {
    std::ofstream f(dir / "script.txt");
    f << "open " << (dir / "s" / "session.json").string() << "\nwait 3\nexpect session-open 1\n"
      << "expect synthetic 1\nexpect no-error\nquit\n";
  }
  auto v = test::run(display->env() + viewer + " --script " + (dir / "script.txt").string() +
                     " --screenshots " + dir.string());
  INFO(v.err);
  CHECK(v.code == 0);
}

TEST_CASE("say writes the prediction of the bundled model, or of --model, into the session") {
  auto dir = test::scratch("say_cli_model");
  const std::string cli = UPPERFACE_CLI;
  auto r = test::run(cli + " say \"We really loved the little house.\" -o " + (dir / "b").string() +
                     " --model baseline");
  INFO(r.err);
  REQUIRE(r.code == 0);
  auto s = load_session(dir / "b" / "session.json");
  REQUIRE(s.predictions.size() == 1);
  CHECK(s.predictions[0].name == "baseline-lstm");
  CHECK(s.predictions[0].decoding.at("arch") == "lstm");
  // What say shows by default for a model that scores every frame at once: its expectation.
  CHECK(s.predictions[0].decoding.at("mode") == "expected");
  CHECK_FALSE(s.predictions[0].decoding.contains("draws"));
  auto pred = read_curves_csv(s.predictions[0].path);
  auto gt = read_curves_csv(s.ground_truth->path);
  CHECK_FALSE(pred.synthetic);
  CHECK(pred.fps == 24.0);
  CHECK(std::abs(pred.frames() - gt.frames()) <= 1);
  // --model none: no prediction; a missing checkpoint: exit 1 naming it, nothing written.
  auto n = test::run(cli + " say \"Hello there.\" -o " + (dir / "n").string() + " --model none");
  REQUIRE(n.code == 0);
  CHECK(load_session(dir / "n" / "session.json").predictions.empty());
  auto m = test::run(cli + " say \"Hello there.\" -o " + (dir / "m").string() + " --model " +
                     (dir / "nope.safetensors").string());
  CHECK(m.code == 1);
  CHECK(m.err.find("nope.safetensors") != std::string::npos);
  CHECK_FALSE(std::filesystem::exists(dir / "m" / "session.json"));
  // --greedy: argmax decoding, recorded as such, and different curves; --draws out of range or with
  // --greedy: usage errors.
  auto g = test::run(cli + " say \"We really loved the little house.\" -o " + (dir / "g").string() +
                     " --model baseline --greedy");
  REQUIRE(g.code == 0);
  auto sg = load_session(dir / "g" / "session.json");
  REQUIRE(sg.predictions.size() == 1);
  CHECK(sg.predictions[0].decoding.at("mode") == "greedy");
  CHECK(read_curves_csv(sg.predictions[0].path).values != pred.values);
  // --draws N: the mean of N sampled decodes, recorded with its draws and temperature.
  auto d = test::run(cli + " say \"We really loved the little house.\" -o " + (dir / "d").string() +
                     " --model baseline --draws 3");
  REQUIRE(d.code == 0);
  auto sd = load_session(dir / "d" / "session.json");
  CHECK(sd.predictions[0].decoding.at("mode") == "sampled-mean");
  CHECK(sd.predictions[0].decoding.at("draws") == 3);
  CHECK(sd.predictions[0].decoding.at("temperature") == 1.0);
  CHECK(read_curves_csv(sd.predictions[0].path).values != pred.values);
  CHECK(test::run(cli + " say \"Hello.\" -o " + (dir / "x").string() + " --draws 0").code == 2);
  CHECK(test::run(cli + " say \"Hello.\" -o " + (dir / "x").string() + " --greedy --expected").code == 2);
  CHECK(test::run(cli + " say \"Hello.\" -o " + (dir / "x").string() + " --greedy --draws 2").code == 2);
}
