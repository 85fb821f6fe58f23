// The f0_relative extension: the formula, the references (recording median over voiced frames, the
// 150 Hz fallback, the speaker's reference winning), the corpus's relative batches, training on them,
// the LSTM's extensions key, and an octave-shifted voice reading nearly the same inputs.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <numbers>

#include "shared_data.hpp"
#include "small_corpus.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/lstm.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/predict.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/trainer.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {

// Zero vectors of a fixed width: the F0 path does not read the embeddings.
class ZeroEmbeddings : public WordEmbeddings {
 public:
  explicit ZeroEmbeddings(int dim) : dim_(dim) {}
  std::string name() const override { return "zeros"; }
  int dim() const override { return dim_; }
  Eigen::MatrixXf embed(const std::vector<WordRef>& words) const override {
    return Eigen::MatrixXf::Zero(long(words.size()), dim_);
  }

 private:
  int dim_;
};

// 2 s at 16 kHz: silence, then a voiced stretch 0.2..1.8 s whose F0 is scale * 120 Hz * 2^(0.3 sin(..))
// (about +-3.6 semitones), ten harmonics at 1/k below Nyquist, then silence.
Audio harmonic_voice(double scale) {
  Audio a;
  a.sample_rate = 16000;
  a.samples.assign(size_t(2.0 * a.sample_rate), 0.f);
  double phase = 0;
  for (size_t i = 0; i < a.samples.size(); ++i) {
    const double t = double(i) / a.sample_rate;
    if (t < 0.2 || t > 1.8) continue;
    const double f0 = scale * 120.0 * std::pow(2.0, 0.3 * std::sin(2 * std::numbers::pi * 0.8 * t));
    phase += 2 * std::numbers::pi * f0 / a.sample_rate;
    double v = 0;
    for (int k = 1; k <= 10 && k * f0 < 7500; ++k) v += std::sin(k * phase) / k;
    a.samples[i] = float(0.3 * v);
  }
  return a;
}

std::string read_safetensors_config(const std::filesystem::path& p) {
  return SafeTensors::read(p).metadata().at("config");
}

Tier four_words() {
  Tier t{"words", false, {}};
  t.items = {{0.0, 0.2, ""},      {0.2, 0.6, "one"},  {0.6, 1.0, "two"},
             {1.0, 1.4, "three"}, {1.4, 1.8, "four"}, {1.8, 2.0, ""}};
  return t;
}

ModelConfig relative_config() {
  ModelConfig c;
  c.d_model = 8;
  c.n_heads = 2;
  c.d_ff = 12;
  c.enc_layers = c.cmam_layers = c.dec_layers = 1;
  c.text_dim = 4;
  c.extensions = {kExtF0Relative};
  return ModelConfig::from_json(c.to_json());
}

F0Track track_of(std::vector<float> hz) {
  F0Track t;
  t.f0_hz = hz;
  for (float v : hz) t.voiced.push_back(v > 0 ? 1 : 0);
  return t;
}

// One IPU whose words carry the given absolute-normalised F0 levels, L frames each.
IpuFeatures ipu_with_f0(const CorpusConfig& cfg, const std::vector<double>& hz) {
  const int L = cfg.f0_frames_per_word, E = cfg.text_dim, C = kNumChannels;
  NormParams np;
  IpuFeatures ip;
  for (size_t w = 0; w < hz.size(); ++w) {
    ip.words.push_back("w");
    ip.word_pos.push_back(float(w));
    ip.f0_len.push_back(L);
    for (int l = 0; l < L; ++l) ip.f0.push_back(float(normalise_f0_absolute(hz[w], np)));
    for (int e = 0; e < E; ++e) ip.text.push_back(0.f);
  }
  const int T = int(hz.size()) + 1;
  ip.targets.assign(size_t(C) * T, 1);
  ip.values.assign(size_t(T) * C, 0.3f);
  ip.end_s = T / cfg.fps;
  return ip;
}

}  // namespace

TEST_CASE("f0_relative: semitones from the reference, one octave either side, clipped in Hz first") {
  NormParams p;
  CHECK(normalise_f0_relative(200, 100, p) == doctest::Approx(1.0));                    // +12 st
  CHECK(normalise_f0_relative(150, 150, p) == doctest::Approx(0.5));                    // 0 st
  CHECK(normalise_f0_relative(100, 200, p) == doctest::Approx(0.0));                    // -12 st
  CHECK(normalise_f0_relative(100 * std::sqrt(2.0), 100, p) == doctest::Approx(0.75));  // +6 st
  CHECK(normalise_f0_relative(400, 100, p) == 1.0);                                     // +24 st clips
  // 30 Hz clips to f0_min_hz (50) before the log: 50 Hz against 100 Hz is -12 st.
  CHECK(normalise_f0_relative(30, 100, p) == doctest::Approx(0.0));
  CHECK(normalise_f0_relative(30, 50, p) == doctest::Approx(0.5));
  CHECK(normalise_f0_relative(600, 550, p) == doctest::Approx(0.5));
  // The one entry point follows NormParams; absolute stays MODEL.md's (hz - 50) / 500.
  CHECK(normalise_f0(300, p) == doctest::Approx(0.5));
  p.f0_relative = true;
  p.f0_ref_hz = 100;
  CHECK(normalise_f0(200, p) == doctest::Approx(1.0));
  CHECK_THROWS_WITH_AS(normalise_f0_relative(100, 0, p), doctest::Contains("is not a positive number"),
                       Error);
  CHECK_THROWS_WITH_AS(normalise_f0_relative(std::nan(""), 100, p), "F0 is NaN", Error);
  // The absolute form gives back the Hz it clipped to.
  CHECK(denormalise_f0_absolute(normalise_f0_absolute(123.4)) == doctest::Approx(123.4));
  CHECK(denormalise_f0_absolute(normalise_f0_absolute(20)) == doctest::Approx(50));
}

TEST_CASE("f0_relative: the reference is the median over voiced frames only, 150 Hz without any") {
  // Unvoiced frames (0) are ignored: the median of 100, 110, 300 is 110, not 100.
  CHECK(f0_reference_hz(track_of({0, 100, 0, 0, 110, 0, 300, 0, 0})) == doctest::Approx(110));
  CHECK(f0_reference_hz(std::vector<float>{100, 110, 120, 300}) == doctest::Approx(115));  // even count
  CHECK(f0_reference_hz(track_of({0, 0, 0})) == kF0RefFallbackHz);
  CHECK(kF0RefFallbackHz == 150.0);
  // A frame with F0 but marked unvoiced does not count.
  F0Track t = track_of({100, 200, 200});
  t.voiced[1] = t.voiced[2] = 0;
  CHECK(f0_reference_hz(t) == doctest::Approx(100));

  const ModelConfig rel = relative_config();
  PredictOptions opt;
  F0Reference r = choose_f0_reference(rel, track_of({0, 100, 110, 300}), opt);
  CHECK(r.relative);
  CHECK(r.hz == doctest::Approx(110));
  CHECK(r.source == "recording");
  r = choose_f0_reference(rel, track_of({0, 0}), opt);
  CHECK(r.hz == 150.0);
  CHECK(r.source == "fallback");
  opt.f0_ref_hz = 180;  // the speaker's reference wins
  r = choose_f0_reference(rel, track_of({0, 100, 110, 300}), opt);
  CHECK(r.hz == 180.0);
  CHECK(r.source == "given");
  opt.f0_ref_hz = -5;
  CHECK_THROWS_WITH_AS(choose_f0_reference(rel, track_of({100}), opt), doctest::Contains("positive"), Error);
  CHECK_FALSE(choose_f0_reference(ModelConfig{}, track_of({100}), opt).relative);  // absolute model
}

TEST_CASE(
    "f0_relative: the corpus keeps per-recording and per-speaker references, batches use the speaker's") {
  auto dir = test::scratch("f0rel_corpus");
  CorpusConfig cfg;
  cfg.bins = 8;
  cfg.f0_frames_per_word = 4;
  cfg.text_dim = 2;
  // Speaker A: recording a1 voiced at 100 Hz (3 frames), a2 at 200 Hz (1 frame): A's reference is
  // the median of the pooled frames, 100 Hz, while a2's own is 200 Hz. Speaker B: 120 Hz.
  std::vector<RecordingFeatures> recs(3);
  recs[0].id = "a1", recs[0].speaker = "A", recs[0].ipus = {ipu_with_f0(cfg, {100, 150})};
  recs[0].set_voiced_f0({100, 100, 100});
  recs[1].id = "a2", recs[1].speaker = "A", recs[1].ipus = {ipu_with_f0(cfg, {200, 400})};
  recs[1].set_voiced_f0({200});
  recs[2].id = "b1", recs[2].speaker = "B", recs[2].ipus = {ipu_with_f0(cfg, {120, 60})};  // 60 Hz: -15.9 st
  recs[2].set_voiced_f0({});  // nothing voiced: 150 Hz for the recording; B's reference too
  write_corpus(dir / "c", cfg, recs, {}, SplitOptions{1, {}, {}});

  const auto m = nlohmann::json::parse(std::ifstream(dir / "c" / "manifest.json"));
  CHECK(m["recordings"][1]["f0_ref_hz"].get<double>() == doctest::Approx(200));
  CHECK(m["recordings"][1]["voiced_frames"] == 1);
  CHECK(m["recordings"][2]["f0_ref_hz"].get<double>() == doctest::Approx(150));
  CHECK(m["speakers"]["A"]["f0_ref_hz"].get<double>() == doctest::Approx(100));
  CHECK(m["speakers"]["A"]["voiced_frames"] == 4);
  CHECK(m["speakers"]["B"]["f0_ref_hz"].get<double>() == doctest::Approx(150));

  const Corpus c = Corpus::open(dir / "c");
  REQUIRE(c.has_f0_refs());
  CHECK(c.speaker_f0_ref_hz("A") == doctest::Approx(100));
  CHECK(c.recordings()[1].f0_ref_hz == doctest::Approx(200));
  CHECK(c.recordings()[1].voiced_f0_hz == std::vector<float>{200});
  const std::vector<IpuRef> refs{{0, 0}, {1, 0}, {2, 0}};
  const Batch abs = c.make_batch(refs), rel = c.make_batch(refs, true);
  const int L = cfg.f0_frames_per_word;
  auto at = [&](const Batch& b, int i, int w) { return b.f0[(size_t(i) * b.W + size_t(w)) * L]; };
  CHECK(at(abs, 1, 0) == doctest::Approx((200 - 50) / 500.0));  // the cache stays absolute
  CHECK(at(rel, 0, 0) == doctest::Approx(0.5).epsilon(1e-5));   // 100 Hz vs A's 100 Hz
  CHECK(at(rel, 0, 1) == doctest::Approx((12 * std::log2(1.5) + 12) / 24).epsilon(1e-5));
  CHECK(at(rel, 1, 0) == doctest::Approx(1.0).epsilon(1e-5));  // 200 Hz vs A's 100 Hz, not a2's own 200
  CHECK(at(rel, 1, 1) == 1.0f);                                // 400 Hz: +24 st clips
  CHECK(at(rel, 2, 0) == doctest::Approx((12 * std::log2(120 / 150.0) + 12) / 24).epsilon(1e-5));
  CHECK(at(rel, 2, 1) == 0.0f);  // more than an octave below: clipped
  CHECK(rel.f0_mask == abs.f0_mask);
  CHECK(rel.targets == abs.targets);

  // A corpus cached without the references is refused for relative inputs, with the way out.
  auto m2 = m;
  m2.erase("speakers");
  std::ofstream(dir / "c" / "manifest.json") << m2.dump();
  const Corpus old = Corpus::open(dir / "c");
  CHECK_FALSE(old.has_f0_refs());
  CHECK(old.make_batch(refs).f0 == abs.f0);  // absolute inputs still work
  CHECK_THROWS_WITH_AS(old.make_batch(refs, true), doctest::Contains("rebuild with corpus build"), FileError);
  // A manifest whose speakers miss one is malformed.
  auto m3 = m;
  m3["speakers"].erase("B");
  std::ofstream(dir / "c" / "manifest.json") << m3.dump();
  CHECK_THROWS_WITH_AS(Corpus::open(dir / "c"), doctest::Contains("no F0 reference for speaker 'B'"),
                       FileError);
}

TEST_CASE("f0_relative: a transformer and the LSTM train a few steps on relative batches") {
  auto dir = test::scratch("f0rel_train");
  // SYNTHETIC recordings: 3 speakers x 2 recordings x 6 IPUs, speaker pitch levels differ.
  test::write_small_corpus(dir / "corpus", 6);
  const Corpus corpus = Corpus::open(dir / "corpus");
  const auto& train_refs = corpus.split("sd").train;
  // The batches differ from the absolute ones and follow the formula with each speaker's reference.
  const std::vector<IpuRef> some(train_refs.begin(), train_refs.begin() + 4);
  const Batch a = corpus.make_batch(some), r = corpus.make_batch(some, true);
  CHECK(a.f0 != r.f0);
  NormParams np;
  for (int i = 0; i < a.B; ++i) {
    np.f0_relative = true;
    np.f0_ref_hz = corpus.speaker_f0_ref_hz(corpus.recordings()[size_t(some[size_t(i)].recording)].speaker);
    for (int k = 0; k < a.W * a.L; ++k) {
      const size_t j = size_t(i) * a.W * a.L + size_t(k);
      if (a.f0_mask[j] == 0.f) {
        CHECK(r.f0[j] == 0.f);
        continue;
      }
      CHECK(r.f0[j] == doctest::Approx(normalise_f0(denormalise_f0_absolute(a.f0[j]), np)).epsilon(1e-5));
    }
  }

  for (const std::string arch : {"transformer", "lstm"}) {
    CAPTURE(arch);
    TrainOptions o;
    o.corpus = dir / "corpus";
    o.arch = arch;
    o.batch = 8;
    o.threads = 2;
    o.enc_units = o.dec_units = {6, 4};
    o.d_model = 8, o.n_heads = 2, o.d_ff = 12, o.enc_layers = o.cmam_layers = o.dec_layers = 1;
    o.epochs = 1;
    // The same run with absolute and with relative inputs: same seed and initialisation, so the
    // training losses differ only through the F0 the batches carry.
    std::vector<double> losses;
    for (bool relative : {false, true}) {
      o.extensions = relative ? std::vector<std::string>{kExtF0Relative} : std::vector<std::string>{};
      o.out = dir / (arch + (relative ? "-rel" : "-abs") + ".safetensors");
      std::vector<EpochLog> logs;
      const auto res = run_training(o, Progress{}, [&](const EpochLog& e) { logs.push_back(e); });
      CHECK(res.finished);
      REQUIRE(logs.size() == 1);
      CHECK(std::isfinite(logs[0].train_loss));
      losses.push_back(logs[0].train_loss);
    }
    CHECK(losses[0] != losses[1]);
    const auto cfg_rel = nlohmann::json::parse(read_safetensors_config(dir / (arch + "-rel.safetensors")));
    CHECK(cfg_rel["extensions"] == nlohmann::json::array({kExtF0Relative}));
    CHECK(reads_f0_relative(cfg_rel));
    const auto cfg_abs = nlohmann::json::parse(read_safetensors_config(dir / (arch + "-abs.safetensors")));
    CHECK_FALSE(cfg_abs.contains("extensions"));
  }
  CHECK(Model::load(dir / "transformer-rel.safetensors").config().f0_relative());
  CHECK(LstmConfig::from_checkpoint(dir / "lstm-rel.safetensors").f0_relative());

  // A corpus without the references: the f0_relative run stops before training, naming the fix.
  auto m = nlohmann::json::parse(std::ifstream(dir / "corpus" / "manifest.json"));
  m.erase("speakers");
  std::ofstream(dir / "corpus" / "manifest.json") << m.dump();
  TrainOptions o;
  o.corpus = dir / "corpus";
  o.out = dir / "x.safetensors";
  o.arch = "lstm";
  o.enc_units = o.dec_units = {4};
  o.extensions = {kExtF0Relative};
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}), doctest::Contains("rebuild with corpus build"),
                       FileError);
  // The LSTM takes only the input extensions.
  o.extensions = {kExtFrameDecoder};
  CHECK_THROWS_WITH_AS(make_model(o, CorpusConfig{}), doctest::Contains("applies to the transformer only"),
                       UsageError);
}

TEST_CASE("f0_relative: an LSTM checkpoint naming an unknown extension is refused") {
  LstmConfig c;
  c.text_dim = 4;
  auto j = c.to_json();
  CHECK_FALSE(j.contains("extensions"));
  j["extensions"] = {kExtF0Relative};
  CHECK(LstmConfig::from_json(j, "m.safetensors").f0_relative());
  j["extensions"] = {kExtF0Relative, "time_travel"};
  CHECK_THROWS_WITH_AS(LstmConfig::from_json(j, "m.safetensors"),
                       doctest::Contains("extension \"time_travel\" is not one this program knows"),
                       FileError);
  j["extensions"] = {kExtFrameDecoder};  // a transformer extension means nothing to the LSTM
  CHECK_THROWS_AS(LstmConfig::from_json(j, "m.safetensors"), FileError);
  j["extensions"] = "f0_relative";
  CHECK_THROWS_WITH_AS(LstmConfig::from_json(j, "m.safetensors"), doctest::Contains("is not a list"),
                       FileError);
  // The transformer knows it now; an unknown name is still refused.
  ModelConfig mc;
  auto k = mc.to_json();
  k["extensions"] = {kExtF0Relative};
  CHECK(ModelConfig::from_json(k).f0_relative());
  k["extensions"] = {kExtF0Relative, "time_travel"};
  CHECK_THROWS_WITH_AS(ModelConfig::from_json(k), doctest::Contains("time_travel"), Error);
}

TEST_CASE("f0_relative: the same sentence an octave higher reads nearly the same relative inputs") {
  const ModelConfig rel = relative_config();
  ModelConfig abs_cfg = rel;
  abs_cfg.extensions.clear();
  const ZeroEmbeddings emb(rel.text_dim);
  const Tier words = four_words();
  const Audio low = harmonic_voice(1.0), high = harmonic_voice(2.0);
  F0Reference ref_low, ref_high;
  const auto rl = prepare_ipus(rel, low, words, emb, {}, {}, &ref_low);
  const auto rh = prepare_ipus(rel, high, words, emb, {}, {}, &ref_high);
  const auto al = prepare_ipus(abs_cfg, low, words, emb, {});
  const auto ah = prepare_ipus(abs_cfg, high, words, emb, {});
  REQUIRE(rl.size() == 1);
  REQUIRE(rh.size() == 1);
  CHECK(ref_low.source == "recording");
  CHECK(ref_high.hz / ref_low.hz == doctest::Approx(2.0).epsilon(0.02));  // an octave apart
  const auto& a = rl[0].inputs;
  const auto& b = rh[0].inputs;
  REQUIRE(a.f0_mask == b.f0_mask);
  double rel_diff = 0, abs_diff = 0, rel_max = 0, n = 0;
  for (int w = 0; w < a.words(); ++w)
    for (int i = 0; i < a.f0.cols(); ++i)
      if (a.f0_mask(w, i) > 0) {
        const double d = std::abs(a.f0(w, i) - b.f0(w, i));
        rel_diff += d, rel_max = std::max(rel_max, d), n += 1;
        abs_diff += std::abs(al[0].inputs.f0(w, i) - ah[0].inputs.f0(w, i));
      }
  rel_diff /= n, abs_diff /= n;
  MESSAGE("octave shift: mean |relative difference| " << rel_diff << " (max " << rel_max
                                                      << "), mean |absolute difference| " << abs_diff);
  CHECK(rel_diff < 0.01);  // under a quarter of a semitone on average
  CHECK(rel_max < 0.05);
  CHECK(abs_diff > 0.2);  // the absolute form moves by about 120 Hz / 500 Hz
  // The relative inputs sit around the middle (the reference) and follow the +-3.6 semitone contour.
  double lo = 1, hi = 0;
  for (int w = 0; w < a.words(); ++w)
    for (int i = 0; i < a.f0.cols(); ++i)
      if (a.f0_mask(w, i) > 0) lo = std::min(lo, double(a.f0(w, i))), hi = std::max(hi, double(a.f0(w, i)));
  CHECK(lo < 0.45);
  CHECK(hi > 0.55);
  CHECK(hi - lo == doctest::Approx(7.2 / 24).epsilon(0.15));
}
