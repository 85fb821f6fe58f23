// The evaluation engine end to end on a small synthetic corpus with a random-weight transformer and
// LSTM: every system and mode is reported, references behave as references must, runs are
// deterministic, and bad checkpoints are refused with the file named.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/eval/eval.hpp"
#include "upperface/model/model.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
struct Fixture {
  std::filesystem::path dir, corpus, tr, lstm;
};
Fixture make_fixture(const std::string& name) {
  Fixture f;
  f.dir = test::scratch(name);
  f.corpus = f.dir / "corpus";
  CorpusConfig cc;
  cc.bins = 8;
  cc.f0_frames_per_word = 8;
  cc.text_dim = 4;
  cc.max_frames = 30;
  // synthetic data: 3 speakers x 2 recordings x 6 IPUs
  write_corpus(f.corpus, cc, synthetic_recordings(cc, 3, 2, 6, 11), {}, SplitOptions{3, {}, {}});
  ModelConfig mc;
  mc.d_model = 8, mc.n_heads = 2, mc.d_ff = 16, mc.enc_layers = 1, mc.cmam_layers = 1, mc.dec_layers = 1;
  mc.bins = 8, mc.f0_frames_per_word = 8, mc.text_dim = 4, mc.max_frames = 30;
  f.tr = f.dir / "tr.safetensors";
  Model::random(mc, 5).save(f.tr);
  LstmConfig lc;
  lc.enc_units = {6}, lc.dec_units = {6};
  lc.bins = 8, lc.f0_frames_per_word = 8, lc.text_dim = 4, lc.max_frames = 30;
  f.lstm = f.dir / "lstm.safetensors";
  LstmModel(lc, 6).save(f.lstm);
  return f;
}
eval::Options options(const Fixture& f) {
  eval::Options o;
  o.corpus = f.corpus;
  o.models = {{"tr", f.tr}, {"lstm", f.lstm}};
  o.bootstrap = 50;
  o.seed = 9;
  return o;
}
const eval::Row& find_row(const eval::Report& r, const std::string& split, const std::string& sys,
                          const std::string& mode, bool filtered) {
  for (const auto& row : r.rows)
    if (row.split == split && row.system == sys && row.mode == mode && row.filtered == filtered) return row;
  FAIL("no row " << split << " " << sys << " " << mode);
  throw 0;
}
}  // namespace

TEST_CASE("eval: transformer, LSTM and references on SD and SI, deterministic") {
  const auto f = make_fixture("eval_run");
  const auto corpus = Corpus::open(f.corpus);
  REQUIRE(corpus.synthetic());
  auto o = options(f);
  const auto first = corpus.split("sd").test.front();
  const std::string plot_id =
      corpus.recordings()[size_t(first.recording)].id + ":" + std::to_string(first.ipu);
  o.plot_ipus = {plot_id};
  long calls = 0;
  const auto rep = eval::run(o, Progress{[&](long, long, std::string_view) { ++calls; }, nullptr});
  CHECK(calls > 0);
  CHECK(rep.synthetic);
  // 4 systems x 2 modes x 2 filters per split with a non-empty test set.
  long splits = 0;
  for (const char* s : {"sd", "si"}) splits += corpus.split(s).test.empty() ? 0 : 1;
  REQUIRE(splits >= 1);
  CHECK(rep.rows.size() == size_t(16 * splits));
  // 6 pairs of 4 systems x 2 modes x 2 filters.
  CHECK(rep.paired.size() == size_t(24 * splits));

  // The train mean is a constant: its PCC is undefined, its prediction the same in both modes.
  const auto& mean_fr = find_row(rep, "sd", eval::kTrainMean, eval::kFreeRunning, false);
  for (int c = 0; c < kNumChannels; ++c) CHECK(std::isnan(mean_fr.ch[size_t(c)].pcc));
  // The LSTM reads no previous tokens: teacher-forced and free-running agree exactly.
  const auto& l_tf = find_row(rep, "sd", "lstm", eval::kTeacherForced, false);
  const auto& l_fr = find_row(rep, "sd", "lstm", eval::kFreeRunning, false);
  for (int c = 0; c < kNumChannels; ++c) CHECK(l_tf.ch[size_t(c)].rmse_raw == l_fr.ch[size_t(c)].rmse_raw);
  // Every RMSE is finite and the normalised one is the raw one over the channel's range.
  const auto& t_fr = find_row(rep, "sd", "tr", eval::kFreeRunning, true);
  for (int c = 0; c < kNumChannels; ++c) {
    const auto& m = t_fr.ch[size_t(c)];
    CHECK(std::isfinite(m.rmse_raw));
    CHECK(m.rmse_norm == doctest::Approx(m.rmse_raw / (is_au(channel_at(c)) ? 5.0 : 1.0)));
    CHECK(m.frames == rep.meta["splits"]["sd"]["test_frames"].get<long>());
  }
  // The other-IPU reference is human ground truth, never the IPU itself.
  for (const auto& [k, v] : rep.meta["splits"]["sd"]["other_ipu_pairing"].items())
    CHECK(k != v.get<std::string>());
  // The chosen IPU's curves are kept for plotting: ground truth and every system in both modes.
  REQUIRE(rep.curves.size() == 1);
  CHECK(rep.curves[0].id == plot_id);
  CHECK(rep.curves[0].pred.size() == 8);

  // Same inputs and seed: identical reports; another seed changes the pairing or the intervals.
  const auto again = eval::run(o);
  CHECK(eval::to_json(again).dump() == eval::to_json(rep).dump());
  CHECK(eval::to_csv(again) == eval::to_csv(rep));
  o.seed = 10;
  CHECK(eval::to_json(eval::run(o))["rows"].dump() != eval::to_json(rep)["rows"].dump());

  // What the transformer uses: one entry per split; random weights read text, F0 and previous
  // tokens, so taking any away changes the loss; the histogram reference is a real cross-entropy.
  REQUIRE(rep.reliance.size() == size_t(splits));
  const auto& rel = rep.reliance[0];
  CHECK(rel.system == "tr");
  CHECK(rel.nll > 0);
  CHECK(rel.nll_no_text != rel.nll);
  CHECK(rel.nll_no_speech != rel.nll);
  CHECK(rel.nll_bos_inputs != rel.nll);
  CHECK(rel.marginal > 0);
  CHECK(rel.marginal < std::log(8.0));  // this corpus's tokens are far from uniform over the 8 bins
  CHECK(rel.memory_spread > 0.01);      // random weights keep the words apart
  CHECK(rel.memory_spread < 1.5);

  // Reports: the Markdown labels the synthetic ground truth and the modes; the JSON parses.
  eval::write_reports(rep, f.dir / "out");
  std::ifstream js(f.dir / "out" / "eval.json");
  const auto j = nlohmann::json::parse(js);
  CHECK(j["format"] == "upperface-eval");
  CHECK(j["rows"].size() == rep.rows.size());
  const std::string md = eval::to_markdown(rep);
  CHECK(md.find("SYNTHETIC") != std::string::npos);
  CHECK(md.find("free-running, median-filtered") != std::string::npos);
  CHECK(md.find("teacher-forced, raw") != std::string::npos);
  CHECK(md.find("What each transformer uses") != std::string::npos);
  CHECK(j["reliance"].size() == rep.reliance.size());
}

TEST_CASE("eval: the sampled mode draws tokens, repeats for a seed and leaves the other modes alone") {
  const auto f = make_fixture("eval_sampled");
  auto o = options(f);
  o.splits = {"sd"};
  const auto greedy = eval::run(o);
  o.sample_temperature = 1.0f;
  const auto rep = eval::run(o);
  // A third mode for all 4 systems, raw and filtered; 6 more pairs per filter.
  CHECK(rep.rows.size() == greedy.rows.size() * 3 / 2);
  CHECK(rep.paired.size() == greedy.paired.size() * 3 / 2);
  // Greedy and teacher-forced rows are unchanged by asking for samples.
  for (const char* mode : {eval::kTeacherForced, eval::kFreeRunning})
    for (const char* sys : {"tr", "lstm", eval::kOtherIpu})
      for (int c = 0; c < kNumChannels; ++c)
        CHECK(find_row(rep, "sd", sys, mode, false).ch[size_t(c)].rmse_raw ==
              find_row(greedy, "sd", sys, mode, false).ch[size_t(c)].rmse_raw);
  // Random weights at temperature 1: samples differ from the argmax for both architectures.
  for (const char* sys : {"tr", "lstm"}) {
    double diff = 0;
    for (int c = 0; c < kNumChannels; ++c)
      diff += std::abs(find_row(rep, "sd", sys, eval::kSampled, false).ch[size_t(c)].rmse_raw -
                       find_row(rep, "sd", sys, eval::kFreeRunning, false).ch[size_t(c)].rmse_raw);
    CHECK(diff > 1e-6);
  }
  // References are the same in every mode.
  CHECK(find_row(rep, "sd", eval::kTrainMean, eval::kSampled, false).mean_rmse_norm ==
        find_row(rep, "sd", eval::kTrainMean, eval::kFreeRunning, false).mean_rmse_norm);
  // Deterministic for a seed and independent of the batch size and the threads; another seed draws
  // other tokens.
  o.batch = 3;
  o.threads = 1;
  CHECK(eval::to_json(eval::run(o))["rows"].dump() == eval::to_json(rep)["rows"].dump());
  o.threads = 3;
  CHECK(eval::to_json(eval::run(o))["reliance"].dump() == eval::to_json(rep)["reliance"].dump());
  CHECK(eval::to_json(eval::run(o))["rows"].dump() == eval::to_json(rep)["rows"].dump());
  o.seed = 10;
  CHECK(eval::to_json(eval::run(o))["rows"].dump() != eval::to_json(rep)["rows"].dump());
  CHECK(eval::to_markdown(rep).find("### sampled, raw") != std::string::npos);
  o.sample_temperature = -1;
  CHECK_THROWS_AS(eval::run(o), UsageError);
}

TEST_CASE("eval: bad checkpoints, splits and ids are refused with a clear error") {
  const auto f = make_fixture("eval_bad");
  auto o = options(f);
  o.models = {{"x", f.dir / "missing.safetensors"}};
  CHECK_THROWS_WITH_AS(eval::run(o), doctest::Contains("missing.safetensors"), FileError);
  // A transformer with other bins than the corpus.
  ModelConfig mc;
  mc.d_model = 8, mc.n_heads = 2, mc.d_ff = 16, mc.enc_layers = 1, mc.cmam_layers = 1, mc.dec_layers = 1;
  mc.bins = 16, mc.f0_frames_per_word = 8, mc.text_dim = 4, mc.max_frames = 30;
  Model::random(mc, 1).save(f.dir / "bins16.safetensors");
  o.models = {{"x", f.dir / "bins16.safetensors"}};
  CHECK_THROWS_WITH_AS(eval::run(o), doctest::Contains("bins"), FileError);
  // Not a checkpoint at all.
  { std::ofstream(f.dir / "junk.safetensors") << "not a safetensors file"; }
  o.models = {{"x", f.dir / "junk.safetensors"}};
  CHECK_THROWS_AS(eval::run(o), FileError);
  o = options(f);
  o.splits = {"xx"};
  CHECK_THROWS_AS(eval::run(o), UsageError);
  o = options(f);
  o.plot_ipus = {"nope:3"};
  CHECK_THROWS_AS(eval::run(o), UsageError);
  o = options(f);
  o.models.push_back({"tr", f.tr});
  CHECK_THROWS_AS(eval::run(o), UsageError);  // two models of one name
  o = options(f);
  o.models = {{"a,b", f.tr}};
  CHECK_THROWS_AS(eval::run(o), UsageError);  // would break the CSV
}
