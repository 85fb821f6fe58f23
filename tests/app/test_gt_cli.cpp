// `upperface gt` and the check corpus as a user makes them: `corpus demo --speakers ...
// --speaker-seed-offset N` picks voices and new gesture speakers; `gt --draws 1` with a ground
// truth's own style, speaker and seed writes that file again byte for byte, more draws average
// other seeds; `eval --split all` scores such a corpus with the ceiling; a real recording from
// ../shared gets a SYNTHETIC ground truth; usage errors exit 2 and bad files exit 1 naming the file.
#include <doctest/doctest.h>

#include <nlohmann/json.hpp>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/speech/audio.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
std::string cli() { return std::string(UPPERFACE_CLI); }
std::string gt_cmd(const fs::path& base, const GeneratorTruthOptions& g, int draws, const fs::path& out) {
  return cli() + " gt --audio " + base.string() + ".wav --words " + base.string() + ".TextGrid --style " +
         g.style + " --speaker " + std::to_string(g.speaker_seed) + " --seed " + std::to_string(g.seed) +
         " --draws " + std::to_string(draws) + " -o " + out.string();
}
}  // namespace

TEST_CASE("gt re-creates a demo corpus's ground truth, a check corpus has new voices and gesture speakers") {
  const auto dir = test::scratch("gt_cli");
  const fs::path check = fs::path(UPPERFACE_SOURCE_DIR) / "assets" / "check_sentences.txt";
  auto r = test::run(cli() + " corpus demo -o " + (dir / "c").string() + " --prompts-file " + check.string() +
                     " --prompts 2 --speakers s10-rp-f3,s12-029-m4 --speaker-seed-offset 100 --jobs 2");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto m = nlohmann::json::parse(test::slurp((dir / "c" / "manifest.json").string()));
  const auto& spk = m.at("demo").at("speakers");
  REQUIRE(spk.size() == 2);
  CHECK(spk[0].at("id") == "s10-rp-f3");
  CHECK(spk[0].at("speaker_seed") == 110);  // table seed 10 + 100: a new gesture speaker
  CHECK(spk[1].at("id") == "s12-029-m4");
  CHECK(spk[1].at("speaker_seed") == 112);

  for (const char* item : {"s10-rp-f3/check_001", "s12-029-m4/check_002"}) {
    const fs::path base = dir / "c" / "source" / item;
    const auto g = parse_generator_source(read_curves_csv(base.string() + ".gt.csv").source);
    REQUIRE(g.has_value());
    r = test::run(gt_cmd(base, *g, 1, dir / "again.csv"));
    INFO(r.err);
    REQUIRE(r.code == 0);
    CHECK(test::slurp((dir / "again.csv").string()) == test::slurp(base.string() + ".gt.csv"));
    // Three draws: the mean over seeds S..S+2, labelled SYNTHETIC, not the single draw.
    r = test::run(gt_cmd(base, *g, 3, dir / "mean.csv"));
    REQUIRE(r.code == 0);
    const Curves mean = read_curves_csv(dir / "mean.csv");
    CHECK(mean.synthetic);
    CHECK(mean.source.find("mean of 3 draws") != std::string::npos);
    CHECK(test::slurp((dir / "mean.csv").string()) != test::slurp(base.string() + ".gt.csv"));
  }

  // The check corpus evaluated on all its IPUs, with the ceiling (a random transformer).
  {
    std::ofstream cfg(dir / "tiny.json");
    cfg << R"({"d_model": 8, "n_heads": 2, "d_ff": 16, "enc_layers": 1, "cmam_layers": 1, "dec_layers": 1,
            "text_dim": 100})";
  }
  REQUIRE(test::run(cli() + " init-model -o " + (dir / "tr.safetensors").string() + " --config " +
                    (dir / "tiny.json").string())
              .code == 0);
  r = test::run(cli() + " eval --corpus " + (dir / "c").string() + " --split all --bootstrap 20 --no-plots" +
                " --ceiling-draws 2 --model tr=" + (dir / "tr.safetensors").string() + " -o " +
                (dir / "ev").string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  const std::string md = test::slurp((dir / "ev" / "eval.md").string());
  CHECK(md.find("All IPUs of the corpus") != std::string::npos);
  CHECK(md.find("| ceiling |") != std::string::npos);
  CHECK(md.find("| tr:no-text |") != std::string::npos);
  CHECK(md.find("### as-say, raw") != std::string::npos);
  CHECK(md.find("PCC as a share of the ceiling") != std::string::npos);
}

TEST_CASE("gt on a real recording: a SYNTHETIC ground truth as long as the audio") {
  REQUIRE_SHARED("data/speech/mfa/cold_corpus.wav");
  const auto dir = test::scratch("gt_cli_real");
  const fs::path wav = test::shared("data/speech/mfa/cold_corpus.wav");
  const fs::path tg = test::shared("data/speech/mfa/cold_corpus.TextGrid");
  const auto r =
      test::run(cli() + " gt --audio " + wav.string() + " --words " + tg.string() +
                " --style expressive --speaker 3 --seed 9 --draws 6 -o " + (dir / "gt.csv").string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.err.find("SYNTHETIC") != std::string::npos);
  const Curves c = read_curves_csv(dir / "gt.csv");
  CHECK(c.synthetic);
  CHECK(c.fps == 24.0);
  const double dur = read_audio(wav).duration_s();
  CHECK(std::abs(double(c.frames()) / 24.0 - dur) < 0.1);
  // The words drive the face: brows rise somewhere in 25 s of speech, the head moves.
  CHECK(c.values.col(0).maxCoeff() > 1.0);
  CHECK(c.values.col(6).maxCoeff() - c.values.col(6).minCoeff() > 0.02);
}

TEST_CASE("gt and corpus demo: usage errors exit 2, bad files exit 1 naming the file") {
  const auto dir = test::scratch("gt_cli_bad");
  auto r = test::run(cli() + " gt --words w.TextGrid --style neutral --speaker 1 --seed 1 -o x.csv");
  CHECK(r.code == 2);
  CHECK(r.err.find("--audio") != std::string::npos);
  r = test::run(cli() + " gt --audio a.wav --words w.TextGrid --style grumpy --speaker 1 --seed 1 -o x.csv");
  CHECK(r.code == 2);
  CHECK(r.err.find("grumpy") != std::string::npos);
  r = test::run(cli() +
                " gt --audio a.wav --words w.TextGrid --style neutral --speaker -1 --seed 1 -o x.csv");
  CHECK(r.code == 2);
  r = test::run(
      cli() + " gt --audio a.wav --words w.TextGrid --style neutral --speaker 1 --seed 1 --draws 0 -o x.csv");
  CHECK(r.code == 2);
  { std::ofstream(dir / "w.TextGrid") << "not a textgrid"; }
  r = test::run(cli() + " gt --audio " + (dir / "a.wav").string() + " --words " +
                (dir / "w.TextGrid").string() + " --style neutral --speaker 1 --seed 1 -o " +
                (dir / "x.csv").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("w.TextGrid") != std::string::npos);
  CHECK(!fs::exists(dir / "x.csv"));
  r = test::run(cli() + " corpus demo -o " + (dir / "c").string() + " --speakers s09-us-m2,s99-xx");
  CHECK(r.code == 2);
  CHECK(r.err.find("s99-xx") != std::string::npos);
  r = test::run(cli() + " corpus demo -o " + (dir / "c").string() + " --speakers s09-us-m2 --voices 2");
  CHECK(r.code == 2);
  r = test::run(cli() + " eval --corpus x --ceiling-draws 0");
  CHECK(r.code == 2);
}
