// The decodings users get, the dropped-input rows and the generator's ceiling in eval::run: on a
// tiny SYNTHETIC demo corpus made here with espeak-ng (the generator's sources kept), the ceiling is
// far above a random model and below 1, its re-created inputs give back the corpus's targets, the
// share column is model PCC / ceiling PCC, and the dropped-input rows are what the Predictor gives
// with the inputs dropped as predict --drop drops them.
#include <doctest/doctest.h>
#include <unistd.h>

#include <cmath>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/eval/ceiling.hpp"
#include "upperface/eval/eval.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/model/lstm.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/text/arctic.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/demo_corpus.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

// 3 voices x 5 check sentences, made once for every test case of this file.
const fs::path& demo_fixture() {
  static const fs::path dir = [] {
    // One per process: CTest runs the cases that share it in parallel processes.
    const fs::path d = test::scratch("eval_ceiling_corpus_" + std::to_string(::getpid()));
    const auto table = load_builtin_embeddings(fs::path(UPPERFACE_SOURCE_DIR) / "assets");
    train::DemoCorpusOptions o;
    o.speaker_ids = {"s09-us-m2", "s10-rp-f3", "s11-sc-f1"};
    o.speaker_seed_offset = 100;
    o.prompts = 5;
    o.embeddings = &table;
    auto prompts = read_arctic_prompts(fs::path(UPPERFACE_SOURCE_DIR) / "assets/check_sentences.txt");
    train::build_demo_corpus(prompts, d / "corpus", o);
    ModelConfig mc;
    mc.d_model = 8, mc.n_heads = 2, mc.d_ff = 16, mc.enc_layers = 1, mc.cmam_layers = 1, mc.dec_layers = 1;
    mc.text_dim = table.dim();
    mc.text_embedding = table.name();
    Model::random(mc, 5).save(d / "tr.safetensors");
    LstmConfig lc;
    lc.enc_units = {6}, lc.dec_units = {6};
    lc.text_dim = table.dim();
    train::LstmModel(lc, 6).save(d / "lstm.safetensors");
    return d;
  }();
  return dir;
}

eval::Options options() {
  eval::Options o;
  o.corpus = demo_fixture() / "corpus";
  o.models = {{"tr", demo_fixture() / "tr.safetensors"}, {"lstm", demo_fixture() / "lstm.safetensors"}};
  o.splits = {"all"};
  o.bootstrap = 20;
  o.as_say = true;
  o.drop_inputs = true;
  o.ceiling_draws = 4;
  return o;
}

const eval::Row& row(const eval::Report& r, const std::string& sys, const std::string& mode) {
  for (const auto& x : r.rows)
    if (x.system == sys && x.mode == mode && !x.filtered) return x;
  FAIL("no row " << sys << " " << mode);
  throw 0;
}

}  // namespace

TEST_CASE("ceiling: the sources re-create the corpus's targets, re-draws are near them but not equal") {
  const auto corpus = train::Corpus::open(demo_fixture() / "corpus");
  const auto src = eval::find_generator_sources(corpus);
  REQUIRE(src.available);
  const auto& rec = corpus.recordings()[0];
  // Seed offset 0, one draw: the very ground truth the corpus was built from (the same F0, words,
  // speaker and seed), normalised as the corpus normalises it.
  const auto same = eval::ceiling_values(corpus.config(), rec, src.at(rec.id), 1, 0);
  REQUIRE(same.size() == rec.ipus.size());
  double max_diff = 0, redraw_diff = 0;
  const auto other = eval::ceiling_values(corpus.config(), rec, src.at(rec.id), 1, 1);
  for (size_t i = 0; i < rec.ipus.size(); ++i) {
    REQUIRE(same[i].size() == rec.ipus[i].values.size());
    for (size_t k = 0; k < same[i].size(); ++k) {
      max_diff = std::max(max_diff, double(std::abs(same[i][k] - rec.ipus[i].values[k])));
      redraw_diff = std::max(redraw_diff, double(std::abs(other[i][k] - rec.ipus[i].values[k])));
    }
  }
  CHECK(max_diff < 1e-6);     // the CSV's 8 significant digits
  CHECK(redraw_diff > 1e-3);  // another seed is another draw
  // A corpus without sources, or not synthetic, has no ceiling and says why.
  train::CorpusConfig cc;
  cc.bins = 8, cc.f0_frames_per_word = 8, cc.text_dim = 4, cc.max_frames = 30;
  const auto bare = test::scratch("eval_ceiling_bare");
  train::write_corpus(bare, cc, train::synthetic_recordings(cc, 3, 1, 3, 2), {},
                      train::SplitOptions{1, {}, {}});
  const auto none = eval::find_generator_sources(train::Corpus::open(bare));
  CHECK(!none.available);
  CHECK(none.why_not.find("recordings.json") != std::string::npos);
}

TEST_CASE("population ceiling: draws by other speakers, the same whoever the ground truth's speaker is") {
  const auto corpus = train::Corpus::open(demo_fixture() / "corpus");
  const auto src = eval::find_generator_sources(corpus);
  REQUIRE(src.available);
  const auto& rec = corpus.recordings()[0];
  const auto& s0 = src.at(rec.id);
  const auto pop = eval::population_ceiling_values(corpus.config(), rec, s0, 3);
  REQUIRE(pop.size() == rec.ipus.size());
  for (size_t i = 0; i < pop.size(); ++i) CHECK(pop[i].size() == rec.ipus[i].values.size());
  CHECK(eval::population_ceiling_values(corpus.config(), rec, s0, 3) == pop);  // deterministic
  // All three references at once (one F0 track) are exactly the three made one by one.
  const auto refs = eval::generator_references(corpus.config(), rec, s0, 3);
  CHECK(refs.population == pop);
  CHECK(refs.ceiling == eval::ceiling_values(corpus.config(), rec, s0, 3));
  CHECK(refs.population_no_speech == eval::population_ceiling_values(corpus.config(), rec, s0, 3, true));
  CHECK(refs.population_no_speech != pop);
  // The draws' speakers are drawn per recording and draw, not taken from the ground truth.
  const auto a = eval::population_speaker(rec.id, 0), b = eval::population_speaker(rec.id, 1);
  CHECK((a.speaker_seed != b.speaker_seed || a.style != b.style));
  CHECK(eval::population_speaker(rec.id, 1).seed == b.seed);
  // The same recording with a ground truth by another speaker: the ceiling changes, the population
  // ceiling does not.
  Curves truth = read_curves_csv(s0.truth);
  auto gen = parse_generator_source(truth.source);
  REQUIRE(gen);
  gen->style = gen->style == "frowner" ? "expressive" : "frowner";
  gen->speaker_seed += 17;
  truth.source = std::string("synthetic:") + kProsodyGeneratorName + " style=" + gen->style +
                 " speaker=" + std::to_string(gen->speaker_seed) + " seed=" + std::to_string(gen->seed);
  REQUIRE(parse_generator_source(truth.source));
  const auto other_truth = test::scratch("eval_population_truth") / "other.gt.csv";
  write_curves_csv(truth, other_truth);
  auto s1 = s0;
  s1.truth = other_truth;
  CHECK(eval::population_ceiling_values(corpus.config(), rec, s1, 3) == pop);
  CHECK(eval::ceiling_values(corpus.config(), rec, s1, 3) != eval::ceiling_values(corpus.config(), rec, s0, 3));
}

TEST_CASE("eval: the ceiling scores far above a random model and below 1, share = PCC / ceiling PCC") {
  auto o = options();
  const auto rep = eval::run(o);
  REQUIRE(rep.meta["ceiling"]["available"] == true);
  const auto& ceil = row(rep, eval::kCeiling, eval::kAsSay);
  const auto& tr = row(rep, "tr", eval::kAsSay);
  const auto& lstm = row(rep, "lstm", eval::kAsSay);
  for (Channel ch : {Channel::AU01, Channel::AU02, Channel::AU04, Channel::RX}) {
    const size_t c = size_t(index(ch));
    CAPTURE(name(ch));
    CHECK(ceil.ch[c].pcc > 0.5);
    CHECK(ceil.ch[c].pcc < 0.999);
    CHECK(ceil.ch[c].pcc > std::abs(tr.ch[c].pcc) + 0.3);
    CHECK(ceil.ch[c].pcc > std::abs(lstm.ch[c].pcc) + 0.3);
  }
  // The share column: model PCC / ceiling PCC, per channel, in every mode (the ceiling's own is 1).
  for (const auto* r :
       {&tr, &lstm, &row(rep, "tr", eval::kFreeRunning), &row(rep, "tr:no-text", eval::kAsSay)})
    for (int c = 0; c < kNumChannels; ++c) {
      const double ref = row(rep, eval::kCeiling, r->mode).ch[size_t(c)].pcc;
      if (std::isfinite(r->ch[size_t(c)].pcc))
        CHECK(r->pcc_share_ceiling[size_t(c)] == doctest::Approx(r->ch[size_t(c)].pcc / ref));
    }
  CHECK(ceil.pcc_share_ceiling[0] == doctest::Approx(1.0));
  // The population ceiling (speaker not known): well above a random model, short of 1; the share of
  // it is model PCC / population-ceiling PCC. (Whether it falls short of the ceiling depends on how
  // much the speakers differ: with 4 draws on these 15 recordings it need not, on AU01.)
  const auto& pop = row(rep, eval::kPopulationCeiling, eval::kAsSay);
  for (Channel ch : {Channel::AU01, Channel::RX}) {
    const size_t c = size_t(index(ch));
    CAPTURE(name(ch));
    CHECK(pop.ch[c].pcc < 0.999);
    CHECK(pop.ch[c].pcc > std::abs(tr.ch[c].pcc) + 0.2);
    CHECK(tr.pcc_share_population[c] == doctest::Approx(tr.ch[c].pcc / pop.ch[c].pcc));
  }
  // Inputs matter: model minus dropped, per channel, for each model and each dropped input.
  size_t n = 0;
  for (const auto& x : rep.inputs_matter)
    if (!x.filtered && x.model == "tr" && x.dropped == "no-text") {
      ++n;
      CHECK(x.pcc_diff[0] == doctest::Approx(tr.ch[0].pcc - row(rep, "tr:no-text", eval::kAsSay).ch[0].pcc));
    }
  CHECK(n == 1);
  size_t models = 0, population = 0;
  for (const auto& x : rep.inputs_matter) {
    if (x.model != eval::kPopulationCeiling) {
      ++models;
      continue;
    }
    // The population ceiling without F0: the brows' accent raises go (an F0 rule), the frowns on
    // negations and hesitations stay (word rules).
    ++population;
    CHECK(x.dropped == "no-speech");
    CHECK(x.pcc_diff[size_t(index(Channel::AU01))] > 0.2);
    CHECK(std::abs(x.pcc_diff[size_t(index(Channel::AU04))]) < 0.1);
  }
  CHECK(models == 2 * 3 * 2);  // 2 models x 3 drops x 2 filters, in the headline mode
  CHECK(population >= 2);      // in every mode (references are the same in each), both filters
  const std::string md = eval::to_markdown(rep);
  CHECK(md.find("PCC as a share of the ceiling") != std::string::npos);
  CHECK(md.find("share of the population ceiling") != std::string::npos);
  CHECK(md.find("Inputs matter") != std::string::npos);
  CHECK(md.find("### as-say, raw") < md.find("### free-running, raw"));  // the headline comes first
  CHECK(eval::to_csv(rep).find(",pcc_share_ceiling,ground_truth\n") != std::string::npos);
  // Deterministic, and independent of the threads.
  o.threads = 1;
  CHECK(eval::to_json(eval::run(o)).dump() == eval::to_json(rep).dump());
}

TEST_CASE("eval: the dropped-input and as-say rows are what the Predictor decodes with the inputs dropped") {
  auto o = options();
  o.ceiling_draws = 0;
  o.expected = true;
  o.draws = 3;
  const auto corpus = train::Corpus::open(o.corpus);
  const auto& rec = corpus.recordings()[1];
  const int k = int(rec.ipus.size()) - 1;  // its last IPU: stream k in the recording, as predict numbers them
  const std::string id = rec.id + ":" + std::to_string(k);
  o.plot_ipus = {id};
  const auto rep = eval::run(o);
  REQUIRE(rep.curves.size() == 1);
  const auto& cc = corpus.config();
  for (const char* model : {"tr", "lstm"}) {
    const Predictor p = Predictor::load(demo_fixture() / (std::string(model) + ".safetensors"));
    for (const char* drop : {"", ":no-inputs", ":no-text", ":no-speech"}) {
      const std::string d = drop;
      PredictOptions po = demo_predict_options(p);
      po.drop_speech = d == ":no-inputs" || d == ":no-speech";
      po.drop_text = d == ":no-inputs" || d == ":no-text";
      // The recording's IPUs placed one after another, each dropped as prepare_ipus drops them.
      std::vector<PlacedIpu> ipus;
      long at = 0;
      for (const auto& f : rec.ipus) {
        PlacedIpu q;
        const int W = f.num_words(), L = cc.f0_frames_per_word, E = cc.text_dim;
        q.inputs.f0 = Eigen::Map<const nn::RowMat>(f.f0.data(), W, L);
        q.inputs.f0_mask = nn::RowMat::Zero(W, L);
        for (int w = 0; w < W; ++w) q.inputs.f0_mask.row(w).head(f.f0_len[size_t(w)]).setOnes();
        q.inputs.text = Eigen::Map<const nn::RowMat>(f.text.data(), W, E);
        q.inputs.word_pos = Eigen::Map<const Eigen::VectorXf>(f.word_pos.data(), W);
        q.inputs.word_mask = Eigen::VectorXf::Ones(W);
        q.inputs.frames = f.num_frames();
        if (po.drop_speech) q.inputs.f0.setZero();
        if (po.drop_text) q.inputs.text.setZero();
        q.start_frame = at;
        at += f.num_frames() + 20;
        ipus.push_back(std::move(q));
      }
      const Curves c = mean_of_draws(po, nullptr, [&](const UtteranceOptions& u, BinProbabilities* pr) {
        return decode_utterance(p, ipus, at, u, {}, pr);
      });
      const auto& got = rep.curves[0].pred.at(std::string(model) + d + "/" + eval::kAsSay);
      const long start = ipus[size_t(k)].start_frame;
      double max_diff = 0;
      for (int ch = 0; ch < kNumChannels; ++ch)
        for (size_t t = 0; t < got[size_t(ch)].size(); ++t)
          max_diff = std::max(max_diff, std::abs(got[size_t(ch)][t] - double(c.values(start + long(t), ch))));
      CAPTURE(model);
      CAPTURE(d);
      CHECK(max_diff < 1e-4);
    }
  }
  // The LSTM's as-say is its expectation; the transformer's is not its greedy expectation.
  const auto& l = rep.curves[0].pred;
  CHECK(l.at(std::string("lstm/") + eval::kAsSay) == l.at(std::string("lstm/") + eval::kExpected));
  CHECK(l.at(std::string("tr/") + eval::kAsSay) != l.at(std::string("tr/") + eval::kExpected));
  CHECK(l.at(std::string("tr/") + eval::kDraws) != l.at(std::string("tr/") + eval::kAsSay));  // other seeds
  // Bad values are refused.
  o.draws = -1;
  CHECK_THROWS_AS(eval::run(o), UsageError);
  o = options();
  o.models = {{"ceiling", demo_fixture() / "tr.safetensors"}};
  CHECK_THROWS_AS(eval::run(o), UsageError);
}
