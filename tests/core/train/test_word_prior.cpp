// The word_prior extension: the per-word responses, the cross-validated ridge fit and its out-of-fold
// predictions, the prior the frame decoder reads (zeros without text), and training's use of it.
#include <doctest/doctest.h>

#include <cmath>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "small_corpus.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/frame_decoder.hpp"
#include "upperface/model/model.hpp"
#include "upperface/train/trainer.hpp"
#include "upperface/train/transformer_model.hpp"
#include "upperface/train/word_prior.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
constexpr int C = kNumChannels;

double corr(const std::vector<double>& a, const std::vector<double>& b) {
  double ma = 0, mb = 0;
  for (size_t i = 0; i < a.size(); ++i) ma += a[i], mb += b[i];
  ma /= double(a.size()), mb /= double(b.size());
  double sab = 0, saa = 0, sbb = 0;
  for (size_t i = 0; i < a.size(); ++i)
    sab += (a[i] - ma) * (b[i] - mb), saa += (a[i] - ma) * (a[i] - ma), sbb += (b[i] - mb) * (b[i] - mb);
  return sab / std::sqrt(saa * sbb);
}

// Word types with random embeddings (E dims, random lengths) and 1-6 occurrences each; channel 0's
// response is a linear function of the unit embedding plus noise, channel 1's the same function
// negated, the others noise only.
struct Occurrences {
  int E = 6;
  std::vector<float> text, resp;
  std::vector<double> a;  // the true direction
  double truth(const float* e) const {
    double n = 0, s = 0;
    for (int j = 0; j < E; ++j) n += double(e[j]) * e[j];
    for (int j = 0; j < E; ++j) s += a[size_t(j)] * e[j] / std::sqrt(n);
    return s;
  }
};
Occurrences occurrences(int types, uint64_t seed) {
  Rng r(seed);
  Occurrences o;
  for (int j = 0; j < o.E; ++j) o.a.push_back(r.normal());
  for (int t = 0; t < types; ++t) {
    std::vector<float> e(size_t(o.E));
    const float len = 0.5f + 2.f * float(r.uniform());
    for (auto& v : e) v = len * r.normal();
    const double y = o.truth(e.data());
    const int n = 1 + int(r.below(6));
    for (int k = 0; k < n; ++k) {
      o.text.insert(o.text.end(), e.begin(), e.end());
      for (int c = 0; c < C; ++c) {
        const double noise = 0.3 * r.normal();
        o.resp.push_back(float(c == 0 ? y + noise : c == 1 ? -y + noise : noise));
      }
    }
  }
  return o;
}

ModelConfig prior_config() {
  ModelConfig c = test::small_model_config(8, 12, 6, 4);
  c.dec_layers = 0;
  c.f0_frames_per_word = 12;
  c.dropout = 0.0;
  c.extensions = {kExtFrameDecoder, kExtWordPrior};
  c.frame_channels = 5;
  c.frame_kernel = 3;
  c.frame_layers = 2;
  c.frame_words = 3;
  return ModelConfig::from_json(c.to_json());
}
// A 12-frame IPU of two words with random embeddings (seed 7) and flat F0.
IpuInputs two_words(const ModelConfig& c) {
  Rng r(7);
  IpuInputs in;
  in.frames = 12;
  in.f0 = nn::RowMat::Constant(2, c.f0_frames_per_word, 0.4f);
  in.f0_mask = nn::RowMat::Ones(2, c.f0_frames_per_word);
  in.text.resize(2, c.text_dim);
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < c.text_dim; ++j) in.text(i, j) = r.normal();
  in.word_pos.resize(2);
  in.word_pos << 0.f, 6.f;
  in.word_mask = Eigen::VectorXf::Ones(2);
  return in;
}
}  // namespace

TEST_CASE("word responses: the mean over the word and 0.3 s after the next word's start, minus the median") {
  // 10 frames at 10 fps, two words starting at frames 0 and 4; channel 0 is 1 on frames 4..6, else 0.
  std::vector<float> values(10 * C, 0.f);
  for (int t = 4; t <= 6; ++t) values[size_t(t * C)] = 1.f;
  for (int t = 0; t < 10; ++t) values[size_t(t * C + 1)] = float(t);  // a ramp, median 4.5
  const float pos[2] = {0.f, 4.f};
  float out[2 * C];
  word_responses(out, values.data(), 10, pos, 2, 10.0);
  // Word 0: frames 0..7 (the next word starts at 4, plus 3 frames): 3 of 8 frames at 1, median 0.
  CHECK(out[0] == doctest::Approx(3.0 / 8));
  // Word 1: frames 4..9 (the IPU's end): 3 of 6 at 1.
  CHECK(out[C + 0] == doctest::Approx(0.5));
  CHECK(out[1] == doctest::Approx(3.5 - 4.5));      // mean of 0..7 minus 4.5
  CHECK(out[C + 1] == doctest::Approx(6.5 - 4.5));  // mean of 4..9
  CHECK(out[2] == 0.f);
}

TEST_CASE("word prior fit: it recovers a linear rule, unseen words read it, training words read out-of-fold") {
  const Occurrences o = occurrences(300, 1);
  const WordPrior wp = WordPrior::fit(o.text, o.resp, o.E);
  CHECK(wp.types() == 300);
  CHECK(wp.occurrences() == long(o.text.size() / size_t(o.E)));
  CHECK(wp.cv_r()[0] > 0.9);
  CHECK(wp.cv_r()[1] > 0.9);
  CHECK(std::abs(wp.cv_r()[4]) < 0.3);  // noise only
  // Unseen words: the stored fit's prior follows the rule (and its negation on channel 1).
  const Occurrences fresh = occurrences(100, 2);
  std::vector<double> truth, p0, p1;
  Rng r(9);
  ModelConfig c = prior_config();
  c.text_dim = o.E;
  nn::LinearW lw{const_cast<float*>(wp.weight().data()), const_cast<float*>(wp.bias().data())};
  for (size_t i = 0; i + size_t(o.E) <= fresh.text.size(); i += size_t(o.E)) {
    std::vector<float> e(fresh.text.begin() + long(i), fresh.text.begin() + long(i) + o.E);
    for (auto& v : e) v = r.normal();  // a new direction, not a training type
    CHECK(wp.out_of_fold(e.data()) == nullptr);
    float p[C];
    word_prior_forward(p, e.data(), 1, o.E, lw);
    truth.push_back(o.truth(e.data()));
    p0.push_back(p[0]);
    p1.push_back(p[1]);
  }
  CHECK(corr(truth, p0) > 0.95);
  CHECK(corr(truth, p1) < -0.95);
  // Training words: their out-of-fold prior, standardised over the occurrences (mean 0, sd 1), differs
  // from the stored fit's prediction for the same word (the fit saw it), but follows the rule.
  double s = 0, s2 = 0, diff = 0;
  long n = 0;
  std::vector<double> tt, oo;
  for (size_t i = 0; i < o.text.size(); i += size_t(o.E)) {
    const float* row = o.text.data() + i;
    const float* oof = wp.out_of_fold(row);
    REQUIRE(oof != nullptr);
    float full[C];
    word_prior_forward(full, row, 1, o.E, lw);
    s += oof[0], s2 += double(oof[0]) * oof[0], ++n;
    diff = std::max(diff, double(std::abs(full[0] - oof[0])));
    tt.push_back(o.truth(row));
    oo.push_back(oof[0]);
  }
  CHECK(s / double(n) == doctest::Approx(0).epsilon(1e-4).scale(1));
  CHECK(std::sqrt(s2 / double(n)) == doctest::Approx(1).epsilon(1e-3));
  CHECK(diff > 1e-3);
  CHECK(corr(tt, oo) > 0.9);
  // Deterministic: the same occurrences give the same fit.
  const WordPrior again = WordPrior::fit(o.text, o.resp, o.E);
  CHECK(again.weight() == wp.weight());
  CHECK(again.bias() == wp.bias());
}

TEST_CASE("word prior fit: too few word types or mismatched sizes are refused") {
  const Occurrences o = occurrences(6, 3);
  CHECK_THROWS_WITH_AS(WordPrior::fit(o.text, o.resp, o.E), doctest::Contains("6 word types"), Error);
  std::vector<float> resp(o.resp.begin(), o.resp.end() - 1);
  CHECK_THROWS_WITH_AS(WordPrior::fit(o.text, resp, o.E), doctest::Contains("do not make whole words"), Error);
}

TEST_CASE("word_prior: a unit-length read, zeros for a word without text, the frame decoder's input") {
  const ModelConfig c = prior_config();
  const Model m = Model::random(c, 4);
  const auto& w = m.weights().frame.prior;
  std::vector<float> e(size_t(c.text_dim));
  Rng r(5);
  for (auto& v : e) v = r.normal();
  std::vector<float> e3 = e;
  for (auto& v : e3) v *= 3.f;
  float p[C], p3[C], pz[C];
  word_prior_forward(p, e.data(), 1, c.text_dim, w);
  word_prior_forward(p3, e3.data(), 1, c.text_dim, w);
  const std::vector<float> zero(size_t(c.text_dim), 0.f);
  word_prior_forward(pz, zero.data(), 1, c.text_dim, w);
  for (int k = 0; k < C; ++k) {
    CHECK(p3[k] == doctest::Approx(p[k]).epsilon(1e-5));
    CHECK(pz[k] == 0.f);
  }
  // The tensors and the wider first convolution; refused without frame_decoder.
  bool found = false;
  for (const auto& t : param_table(c)) {
    if (t.name == "word_prior.weight") {
      CHECK(t.shape == Shape{C, c.text_dim});
      found = true;
    }
    if (t.name == "frame_decoder.conv.0.weight") CHECK(t.shape == Shape{5, 3 * 8 + kFrameFeatures + 3 * C, 3});
  }
  CHECK(found);
  CHECK(ModelConfig::from_json(c.to_json()).word_prior());
  nlohmann::json j = c.to_json();
  j["extensions"] = {kExtWordPrior};
  for (const char* key : {"frame_channels", "frame_kernel", "frame_layers", "frame_words"}) j.erase(key);
  j["dec_layers"] = 4;
  CHECK_THROWS_WITH_AS(ModelConfig::from_json(j), doctest::Contains("word_prior adds inputs to the frame decoder"),
                       Error);
  // Dropping the text changes the logits only through M, the text columns and the prior: with the
  // text zeroed, the prior columns are zero (checked above), so an IPU's logits with dropped text do
  // not depend on the prior tensors.
  IpuInputs in;
  in.frames = 10;
  in.f0 = nn::RowMat::Constant(2, c.f0_frames_per_word, 0.4f);
  in.f0_mask = nn::RowMat::Ones(2, c.f0_frames_per_word);
  in.text = nn::RowMat::Zero(2, c.text_dim);
  in.word_pos.resize(2);
  in.word_pos << 0.f, 5.f;
  in.word_mask = Eigen::VectorXf::Ones(2);
  Model m2 = Model::random(c, 4);
  const ModelWeights w2 = bind_weights(c, m2.params().data());
  for (int i = 0; i < C * c.text_dim; ++i) w2.frame.prior.w[i] += 1.f;
  for (int i = 0; i < C; ++i) w2.frame.prior.b[i] += 1.f;
  const nn::RowMat a = forward_frame_logits(m, in, forward_memory(m, in));
  const nn::RowMat b = forward_frame_logits(m2, in, forward_memory(m2, in));
  CHECK((a - b).cwiseAbs().maxCoeff() == 0.f);
}

TEST_CASE("word_prior vocabulary: a word outside it is read as unknown, its prior kept") {
  const int E = 5;
  FrameDecoderW w;
  std::vector<float> vocab = {1, 0, 0, 0, 0, 0, 0.6f, 0.8f, 0, 0};  // two unit rows
  w.vocab = vocab.data();
  w.vocab_rows = 2;
  std::vector<float> text = {3, 0, 0, 0, 0,         // known (a scaled vocabulary row)
                             0, 1.2f, 1.6f, 0, 0,   // known
                             0, 0.8f, 0.6f, 0, 0,   // cosine 0.96 with row 2: unknown
                             0, 0, 0, 0, 0};        // padding stays
  const std::vector<float> orig = text;
  CHECK(zero_unknown_words(text.data(), 4, E, w) == 1);
  for (int j = 0; j < 10; ++j) CHECK(text[size_t(j)] == orig[size_t(j)]);
  for (int j = 10; j < 20; ++j) CHECK(text[size_t(j)] == 0.f);
  w.vocab_rows = 0;
  CHECK(zero_unknown_words(text.data(), 4, E, w) == 0);

  // A model with a vocabulary gives the logits of the same model without it when every word is
  // known, and other logits, which the prior still moves, when one is not.
  ModelConfig c = prior_config();
  c.frame_text = 1;
  ModelConfig cv = c;
  cv.word_prior_vocab = 2;
  cv = ModelConfig::from_json(cv.to_json());
  CHECK(cv.to_json()["word_prior_vocab"] == 2);
  Model m = Model::random(c, 6), mv = Model::random(cv, 6);
  const auto tv = param_table(cv);
  for (const auto& p : param_table(c))
    for (const auto& q : tv)
      if (q.name == p.name) std::copy_n(m.params().data() + p.offset, numel(p.shape), mv.params().data() + q.offset);
  const IpuInputs in = two_words(c);
  const ModelWeights wv = bind_weights(cv, mv.params().data());
  for (int i = 0; i < 2; ++i) {
    const double n = in.text.row(i).norm();
    for (int j = 0; j < c.text_dim; ++j) const_cast<float*>(wv.frame.vocab)[i * c.text_dim + j] = float(in.text(i, j) / n);
  }
  const nn::RowMat known = forward_frame_logits(mv, in, forward_memory(mv, in));
  CHECK((known - forward_frame_logits(m, in, forward_memory(m, in))).cwiseAbs().maxCoeff() < 1e-5f);
  for (int j = 0; j < c.text_dim; ++j) const_cast<float*>(wv.frame.vocab)[c.text_dim + j] *= -1.f;  // word 1 unknown
  const nn::RowMat unknown = forward_frame_logits(mv, in, forward_memory(mv, in));
  CHECK((unknown - known).cwiseAbs().maxCoeff() > 1e-4f);
  for (int k = 0; k < C; ++k) wv.frame.prior.b[k] += 1.f;
  CHECK((forward_frame_logits(mv, in, forward_memory(mv, in)) - unknown).cwiseAbs().maxCoeff() > 1e-4f);
  nlohmann::json bad = c.to_json();
  bad["extensions"] = {kExtFrameDecoder};
  bad["word_prior_vocab"] = 2;
  CHECK_THROWS_WITH_AS(ModelConfig::from_json(bad), doctest::Contains("word_prior_vocab is a key of the word_prior"),
                       Error);
}

TEST_CASE("word_prior_only: the config key, and an IPU's words read through their prior alone") {
  ModelConfig c = prior_config();
  c.frame_text = 1;
  c.word_prior_only = 1;
  c = ModelConfig::from_json(c.to_json());
  CHECK(c.word_prior_only == 1);
  CHECK(c.to_json()["word_prior_only"] == 1);
  CHECK(!prior_config().to_json().contains("word_prior_only"));
  nlohmann::json bad = c.to_json();
  bad["word_prior_vocab"] = 2;
  CHECK_THROWS_WITH_AS(ModelConfig::from_json(bad), doctest::Contains("word_prior_vocab must be absent"), Error);
  bad = c.to_json();
  bad["extensions"] = {kExtFrameDecoder};
  CHECK_THROWS_WITH_AS(ModelConfig::from_json(bad), doctest::Contains("word_prior_only is a key of the word_prior"),
                       Error);
  bad = c.to_json();
  bad["word_prior_only"] = 2;
  CHECK_THROWS_AS(ModelConfig::from_json(bad), Error);

  Model m = Model::random(c, 6);
  const IpuInputs in = two_words(c);
  // Another embedding of the same direction has the same prior, and so the same logits; a word of
  // another direction moves them, through the prior only: with the prior tensors zeroed it does not.
  IpuInputs scaled = in, other = in;
  scaled.text *= 2.5f;
  other.text.row(1) = -other.text.row(1);
  const auto logits = [&](const Model& mm, const IpuInputs& x) { return forward_frame_logits(mm, x, forward_memory(mm, x)); };
  const nn::RowMat a = logits(m, in);
  CHECK((logits(m, scaled) - a).cwiseAbs().maxCoeff() < 1e-5f);
  CHECK((logits(m, other) - a).cwiseAbs().maxCoeff() > 1e-4f);
  const ModelWeights w = bind_weights(c, m.params().data());
  std::fill_n(w.frame.prior.w, C * c.text_dim, 0.f);
  CHECK((logits(m, other) - logits(m, in)).cwiseAbs().maxCoeff() == 0.f);
  // The same weights without the key read the embeddings, which the text projection moves.
  ModelConfig cn = c;
  cn.word_prior_only = 0;
  Model mn = Model::random(cn, 6);
  mn.params() = m.params();
  CHECK((logits(mn, other) - logits(mn, in)).cwiseAbs().maxCoeff() > 1e-4f);
}

TEST_CASE("word_prior training: the fit is written to the tensors, and training reads out-of-fold priors") {
  auto dir = test::scratch("word_prior_train");
  test::write_small_corpus(dir / "corpus");
  const Corpus corpus = Corpus::open(dir / "corpus");
  const Split& split = corpus.split("sd");
  auto wp = std::make_shared<const WordPrior>(WordPrior::fit(corpus, split.train));
  CHECK(wp->types() >= 10);
  TrainOptions o;
  o.corpus = dir / "corpus";
  o.out = dir / "m.safetensors";
  o.arch = "transformer";
  o.d_model = 16;
  o.n_heads = 2;
  o.d_ff = 24;
  o.enc_layers = o.cmam_layers = 1;
  o.dropout = 0.0;
  o.extensions = {kExtFrameDecoder, kExtWordPrior};
  o.frame_channels = 6;
  o.frame_layers = 1;
  auto model = make_model(o, corpus.config());
  auto* tm = dynamic_cast<TransformerModel*>(model.get());
  REQUIRE(tm != nullptr);
  const Batch train_batch = corpus.make_batch(std::span<const IpuRef>(split.train).subspan(0, 4));
  Rng r(0);
  const double before_fit = tm->forward_backward(train_batch, true, r);
  CHECK(tm->forward_backward(train_batch, false, r) == before_fit);  // no fit: train and eval agree
  tm->set_word_prior(wp, true);
  const ModelWeights w = bind_weights(tm->cfg(), tm->params().data());
  CHECK(std::equal(wp->weight().begin(), wp->weight().end(), w.frame.prior.w));
  CHECK(std::equal(wp->bias().begin(), wp->bias().end(), w.frame.prior.b));
  // Training reads the out-of-fold prior of these training words, evaluation the stored fit's.
  const double tr = tm->forward_backward(train_batch, true, r), ev = tm->forward_backward(train_batch, false, r);
  CHECK(tr != ev);
  {  // --word-prior-in-sample: training reads the stored fit too, so (no dropout here) train equals eval
    TrainOptions oi = o;
    oi.word_prior_in_sample = true;
    auto im = make_model(oi, corpus.config());
    auto* it = dynamic_cast<TransformerModel*>(im.get());
    CHECK(it->cfg().extra.value("word_prior_in_sample", false));
    it->params() = tm->params();
    it->set_word_prior(wp, false);
    CHECK(it->forward_backward(train_batch, true, r) == ev);
    CHECK(it->forward_backward(train_batch, false, r) == ev);
    CHECK(oi.trajectory_json().value("word_prior_in_sample", false));
    oi.extensions = {kExtFrameDecoder};
    CHECK_THROWS_WITH_AS(make_model(oi, corpus.config()), doctest::Contains("needs --extension word_prior"),
                         UsageError);
  }
  // The prior tensors are fixed: no gradient reaches them.
  tm->zero_grads();
  (void)tm->forward_backward(train_batch, true, r);
  const ModelWeights g = bind_weights(tm->cfg(), tm->grads().data());
  for (int i = 0; i < C * 4; ++i) CHECK(g.frame.prior.w[i] == 0.f);
  // run_training fits it and writes it to the checkpoint.
  o.epochs = 1;
  o.batch = 8;
  o.threads = 1;
  o.warmup = 10;
  o.lr_scale = 0.3;
  CHECK(run_training(o, Progress{}).finished);
  const Model back = Model::load(o.out);
  CHECK(back.config().word_prior());
  CHECK(back.config().word_prior_vocab == 0);  // no word dropout: no vocabulary
  CHECK(std::equal(wp->weight().begin(), wp->weight().end(), back.weights().frame.prior.w));
  // With word dropout the checkpoint keeps the fit's word types, whose words it then reads as known.
  {
    TrainOptions od = o;
    od.word_dropout = 0.2;
    od.out = dir / "wd.safetensors";
    CHECK(run_training(od, Progress{}).finished);
    const Model wd = Model::load(od.out);
    REQUIRE(wd.config().word_prior_vocab == wp->types());
    CHECK(std::equal(wp->vocab().begin(), wp->vocab().end(), wd.weights().frame.vocab));
    std::vector<float> row(corpus.ipu(split.train[0]).text.begin(), corpus.ipu(split.train[0]).text.begin() + 4);
    CHECK(zero_unknown_words(row.data(), 1, 4, wd.weights().frame) == 0);
  }
  // Word dropout (training only): zeroed embeddings change the training loss, never the evaluation's.
  {
    TrainOptions od = o;
    od.word_dropout = 0.9;
    auto dm = make_model(od, corpus.config());
    auto* dt = dynamic_cast<TransformerModel*>(dm.get());
    dt->params() = tm->params();
    dt->set_word_prior(wp, false);
    Rng r1(3), r2(3);
    CHECK(dt->forward_backward(train_batch, true, r1) != tm->forward_backward(train_batch, true, r2));
    CHECK(dt->forward_backward(train_batch, false, r1) == tm->forward_backward(train_batch, false, r2));
    CHECK(dt->cfg().extra.value("word_dropout", 0.0) == 0.9);
    od.word_dropout = 1.5;
    CHECK_THROWS_WITH_AS(make_model(od, corpus.config()), doctest::Contains("--word-dropout must be in [0, 1]"),
                         UsageError);
  }
  // --word-dropout 1: every word through its prior alone (word_prior_only), no vocabulary; the
  // embeddings no longer reach the loss, the prior still does.
  {
    TrainOptions od = o;
    od.word_dropout = 1.0;
    auto dm = make_model(od, corpus.config(), int(wp->types()));
    auto* dt = dynamic_cast<TransformerModel*>(dm.get());
    CHECK(dt->cfg().word_prior_only == 1);
    CHECK(dt->cfg().word_prior_vocab == 0);
    CHECK(!dt->cfg().extra.contains("word_dropout"));
    dt->params() = tm->params();
    dt->set_word_prior(wp, false);
    Rng r1(3);
    const double ev = dt->forward_backward(train_batch, false, r1);
    CHECK(ev != tm->forward_backward(train_batch, false, r1));
    Batch scrambled = train_batch;  // negated embeddings: the prior moves the loss, and nothing else does
    std::vector<float> keep = scrambled.text;
    const ModelWeights dw = bind_weights(dt->cfg(), dt->params().data());
    for (auto& v : scrambled.text) v = -v;
    CHECK(dt->forward_backward(scrambled, false, r1) != ev);  // the prior reads the sign
    std::fill_n(dw.frame.prior.w, C * 4, 0.f);
    scrambled.text = keep;
    const double flat = dt->forward_backward(scrambled, false, r1);
    for (auto& v : scrambled.text) v = -v;
    CHECK(dt->forward_backward(scrambled, false, r1) == flat);
    od.out = dir / "only.safetensors";
    CHECK(run_training(od, Progress{}).finished);
    const Model only = Model::load(od.out);
    CHECK(only.config().word_prior_only == 1);
    CHECK(only.config().word_prior_vocab == 0);
    o.extensions = {kExtFrameDecoder};
    od = o;
    od.word_dropout = 1.0;
    CHECK_THROWS_WITH_AS(make_model(od, corpus.config()), doctest::Contains("needs --extension word_prior"),
                         UsageError);
    o.extensions = {kExtFrameDecoder, kExtWordPrior};
  }
  // Without frame_decoder, train refuses it.
  o.extensions = {kExtWordPrior};
  CHECK_THROWS_WITH_AS(make_model(o, corpus.config()), doctest::Contains("needs --extension frame_decoder"),
                       UsageError);
}
