// The model's per-frame distribution over bins: from decoding, placed on the utterance, its side file.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/bin_probabilities.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/text/embedding_table.hpp"

using namespace upperface;

namespace {
ModelConfig small_config() { return test::small_builtin_model_config(32, 48, 16); }

std::string slurp(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

IpuInputs toy_inputs(const ModelConfig& cfg, int W, int T, unsigned seed) {
  IpuInputs in;
  std::srand(seed);  // Eigen's Random draws from rand()
  in.f0 = nn::RowMat::Random(W, cfg.f0_frames_per_word).cwiseAbs();
  in.f0_mask = nn::RowMat::Ones(W, cfg.f0_frames_per_word);
  in.text = nn::RowMat::Random(W, cfg.text_dim);
  in.word_pos = Eigen::VectorXf::LinSpaced(W, 0.0f, float(T) * 0.7f);
  in.word_mask = Eigen::VectorXf::Ones(W);
  in.frames = T;
  return in;
}
}  // namespace

TEST_CASE("bin probabilities: decoding returns the softmax of the teacher-forced logits of its own tokens") {
  const Model m = Model::random(small_config(), 7);
  const auto& cfg = m.config();
  const IpuInputs a = toy_inputs(cfg, 3, 11, 1), b = toy_inputs(cfg, 4, 7, 2);
  std::vector<nn::RowMat> probs;
  const auto tok = decode_batch(m, {&a, &b}, {}, {}, &probs);
  REQUIRE(probs.size() == 2);
  const IpuInputs* ins[] = {&a, &b};
  for (int i = 0; i < 2; ++i) {
    const IpuInputs& in = *ins[i];
    const int T = in.frames, V = cfg.bins;
    REQUIRE(probs[size_t(i)].rows() == long(kNumChannels) * T);
    REQUIRE(probs[size_t(i)].cols() == V);
    // The full (non-cached) forward pass over BOS + the decoded tokens gives the same distribution.
    Tokens tin(kNumChannels, T);
    tin.col(0).setConstant(cfg.bos());
    if (T > 1) tin.rightCols(T - 1) = tok[size_t(i)].leftCols(T - 1);
    const nn::RowMat lg = forward_logits(m, in, forward_memory(m, in), tin);
    for (long r = 0; r < lg.rows(); ++r) {
      const Eigen::ArrayXf e = (lg.row(r).array() - lg.row(r).maxCoeff()).exp().transpose();
      const Eigen::ArrayXf ref = e / e.sum();
      const Eigen::ArrayXf got = probs[size_t(i)].row(r).array().transpose();
      CHECK(got.sum() == doctest::Approx(1.0).epsilon(1e-5));
      CHECK((got - ref).abs().maxCoeff() < 1e-4f);
      // Greedy took the most probable bin.
      Eigen::Index best = 0;
      got.maxCoeff(&best);
      CHECK(tok[size_t(i)](r / T, r % T) == int(best));
    }
  }
  // The same numbers whatever the batching.
  std::vector<nn::RowMat> alone;
  decode_batch(m, {&b}, {}, {1}, &alone);
  CHECK((alone[0] - probs[1]).cwiseAbs().maxCoeff() < 1e-5f);
}

TEST_CASE("bin probabilities: a prediction's distribution explains its curves, zeros between IPUs") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  const Audio audio = read_audio(test::shared("data/speech/mfa/acoustic_corpus.wav"));
  const Tier words = read_words(test::shared("data/speech/mfa/acoustic_corpus.TextGrid"));
  const auto table =
      EmbeddingTable::load(std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / kBuiltinEmbeddingFile);
  const Predictor m(Model::random(small_config(), 4));
  PredictOptions opt;
  opt.utterance.centre.rad = {0.1, 0.0, -0.1};
  BinProbabilities p;
  const Curves c = predict_curves(m, audio, words, table, opt, {}, &p);
  REQUIRE(p.frames == c.frames());
  CHECK(p.bins == 16);
  CHECK(p.fps == 24.0);
  CHECK(p.lo[0] == 0.0f);
  CHECK(p.hi[0] == 5.0f);
  CHECK(p.lo[size_t(index(Channel::RX))] == doctest::Approx(0.1 - 0.5));
  CHECK(p.hi[size_t(index(Channel::RZ))] == doctest::Approx(-0.1 + 0.5));
  const auto placed = prepare_ipus(m.config(), audio, words, table, opt);
  std::vector<char> covered(size_t(c.frames()), 0);
  for (const auto& ipu : placed)
    for (long f = 0; f < ipu.inputs.frames; ++f) covered[size_t(ipu.start_frame + f)] = 1;
  long n_cov = 0;
  for (long f = 0; f < c.frames(); ++f)
    for (int ch = 0; ch < kNumChannels; ++ch) {
      const Channel C = channel_at(ch);
      double sum = 0;
      int best = 0;
      for (int b = 0; b < p.bins; ++b) {
        sum += p.at(C, f, b);
        if (p.at(C, f, b) > p.at(C, f, best)) best = b;
      }
      if (!covered[size_t(f)]) {
        CHECK(sum == 0.0);
        continue;
      }
      ++n_cov;
      CHECK(sum == doctest::Approx(1.0).epsilon(1e-4));
      // Greedy: the curve's value is the centre of the most probable bin.
      const float lo = p.lo[size_t(ch)], hi = p.hi[size_t(ch)];
      CHECK(c.values(f, ch) == doctest::Approx(lo + (best + 0.5) / p.bins * (hi - lo)).epsilon(1e-4));
    }
  CHECK(n_cov > c.frames());  // most frames are inside IPUs

  SUBCASE("dropping an input changes the prediction; dropping nothing does not") {
    PredictOptions drop = opt;
    drop.drop_text = true;
    const Curves ct = predict_curves(m, audio, words, table, drop);
    drop.drop_text = false;
    drop.drop_speech = true;
    const Curves cs = predict_curves(m, audio, words, table, drop);
    CHECK((ct.values - c.values).cwiseAbs().maxCoeff() > 0.0f);
    CHECK((cs.values - c.values).cwiseAbs().maxCoeff() > 0.0f);
    CHECK((predict_curves(m, audio, words, table, opt).values - c.values).cwiseAbs().maxCoeff() == 0.0f);
  }
}

TEST_CASE("bin probabilities: the side file round-trips and bad files are refused with the path") {
  const auto dir = test::scratch("bin_probabilities");
  CHECK(bin_probabilities_path("/x/a.greedy.csv") == "/x/a.greedy.probs.safetensors");
  BinProbabilities p;
  p.fps = 25;
  p.frames = 5;
  p.bins = 4;
  for (int c = 0; c < kNumChannels; ++c)
    p.lo[size_t(c)] = -1.0f - float(c), p.hi[size_t(c)] = 2.0f + float(c);
  p.p.resize(size_t(kNumChannels) * 5 * 4);
  for (size_t i = 0; i < p.p.size(); ++i) p.p[i] = float(i % 4) / 6.0f;  // rows sum to 1
  const auto path = dir / "a.probs.safetensors";
  write_bin_probabilities(p, path);
  const BinProbabilities q = read_bin_probabilities(path);
  CHECK(q.fps == 25.0);
  CHECK(q.frames == 5);
  CHECK(q.bins == 4);
  CHECK(q.lo == p.lo);
  CHECK(q.hi == p.hi);
  REQUIRE(q.p.size() == p.p.size());
  for (size_t i = 0; i < p.p.size(); ++i) CHECK(q.p[i] == doctest::Approx(p.p[i]).epsilon(1e-3));

  BinProbabilities bad = p;
  bad.p.pop_back();
  CHECK_THROWS_AS(write_bin_probabilities(bad, dir / "bad.safetensors"), Error);

  // Other safetensors files and broken ones: one FileError naming the file.
  auto refused = [&](const std::filesystem::path& f, const std::string& what) {
    try {
      read_bin_probabilities(f);
      FAIL("accepted " << f);
    } catch (const FileError& e) {
      const std::string msg = e.what();
      CHECK_MESSAGE(msg.find(f.filename().string()) != std::string::npos, msg);
      CHECK_MESSAGE(msg.find(what) != std::string::npos, msg);
    }
  };
  SafeTensorsWriter w;
  const float one[kNumChannels] = {};
  w.add("lo", {kNumChannels}, one);
  w.write(dir / "other.safetensors");
  refused(dir / "other.safetensors", "not a bin-probability file");
  // A file in the format's layout, written here with the generic safetensors writer.
  auto write_like = [&](const std::filesystem::path& f, const Shape& shape, const float* probs) {
    SafeTensorsWriter sw;
    sw.set_metadata("format", "upperface-bin-probabilities");
    sw.set_metadata("version", "1");
    sw.set_metadata("fps", "24");
    sw.set_metadata("channels", "AU01,AU02,AU04,AU05,AU06,AU07,RX,RY,RZ");
    sw.add("probabilities", shape, probs);
    sw.add("lo", {kNumChannels}, p.lo.data());
    sw.add("hi", {kNumChannels}, p.hi.data());
    sw.write(f);
  };
  write_like(dir / "shape.safetensors", {3, 5, 4}, p.p.data());
  refused(dir / "shape.safetensors", "expected [9, frames, bins]");
  std::vector<float> neg(p.p);
  neg[3] = -0.5f;
  write_like(dir / "neg.safetensors", {kNumChannels, 5, 4}, neg.data());
  refused(dir / "neg.safetensors", "outside [0, 1]");
  // Truncated and missing files.
  const std::string bytes = slurp(path);
  std::ofstream(dir / "cut.probs.safetensors", std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  refused(dir / "cut.probs.safetensors", "cut.probs.safetensors");
  refused(dir / "missing.probs.safetensors", "missing.probs.safetensors");
}
