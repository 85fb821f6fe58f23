// Lockstep decoding with packed weights: a batch equals its IPUs decoded one by one, on every kernel
// path, for models stored as F32, F16 and BF16; F16/BF16 weights widened in registers decode like
// their F32 values; handing out the parameters drops the packed copy without changing results.
#include <doctest/doctest.h>

#include <cmath>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "core/small_model.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/kv_cache.hpp"

using namespace upperface;

namespace {
IpuInputs random_ipu(const ModelConfig& cfg, int words, int frames, std::mt19937& rng) {
  std::normal_distribution<float> nd(0.f, 1.f);
  IpuInputs in;
  in.frames = frames;
  in.f0 = nn::RowMat::Zero(words, cfg.f0_frames_per_word);
  in.f0_mask = nn::RowMat::Zero(words, cfg.f0_frames_per_word);
  in.text.resize(words, cfg.text_dim);
  in.word_pos.resize(words);
  in.word_mask = Eigen::VectorXf::Ones(words);
  for (int w = 0; w < words; ++w) {
    in.word_pos(w) = float(frames * w) / float(words);
    for (int i = 0; i < 30; ++i) {
      in.f0(w, i) = 0.3f + 0.1f * nd(rng);
      in.f0_mask(w, i) = 1.f;
    }
    for (int e = 0; e < cfg.text_dim; ++e) in.text(w, e) = nd(rng);
  }
  if (words > 2) in.word_mask(words - 1) = 0.f;  // a padding word
  return in;
}

// d 64 with 4 heads of 16 (the default head size), d_ff 200 and 40 bins (panel tails), 2 decoder layers.
ModelConfig lockstep_config() {
  ModelConfig c = test::small_model_config(64, 200, 40, 24);
  c.n_heads = 4;
  c.dec_layers = 2;
  return c;
}

Model stored_as(const Model& m, DType t, const std::string& tag) {
  const auto path = std::filesystem::path(UPPERFACE_TEST_TMP) / ("lockstep_" + tag + ".safetensors");
  m.save(path, t);
  Model back = Model::load(path);
  std::filesystem::remove(path);
  return back;
}
}  // namespace

TEST_CASE("lockstep batch equals one-by-one decoding, every kernel path, F32 / F16 / BF16 checkpoints") {
  const ModelConfig cfg = lockstep_config();
  const Model base = Model::random(cfg, 3);
  std::mt19937 rng(4);
  std::vector<IpuInputs> ipus;
  for (const auto& [w, t] : {std::pair{5, 37}, std::pair{3, 9}, std::pair{7, 50}, std::pair{1, 1},
                             std::pair{4, 17}, std::pair{6, 33}, std::pair{2, 16}})
    ipus.push_back(random_ipu(cfg, w, t, rng));
  std::vector<const IpuInputs*> ptrs;
  for (const auto& in : ipus) ptrs.push_back(&in);
  for (const auto& [dtype, name_c] :
       {std::pair{DType::F32, "F32"}, std::pair{DType::F16, "F16"}, std::pair{DType::BF16, "BF16"}}) {
    const std::string name = name_c;
    CAPTURE(name);
    const Model m = stored_as(base, dtype, name);
    CHECK(m.decode_pack() != nullptr);
    CHECK(m.decode_dtype() == name);
    for (const auto set : {nn::KernelSet::best, nn::KernelSet::avx2, nn::KernelSet::portable}) {
      nn::limit_kernels(set);
      const std::string kernels = nn::kernels_use_avx512() ? "avx512"
                                  : nn::kernels_use_avx2() ? "avx2"
                                                           : "portable";
      CAPTURE(kernels);
      for (const bool sample : {false, true}) {
        CAPTURE(sample);
        const DecodeOptions opt{sample, 1.0f, 0.95f, 9};
        std::vector<nn::RowMat> probs;
        const auto batch = decode_batch(m, ptrs, opt, {}, &probs);
        REQUIRE(batch.size() == ipus.size());
        for (size_t i = 0; i < ipus.size(); ++i) {
          std::vector<nn::RowMat> one_p;
          const auto one = decode_batch(m, {ptrs[i]}, opt, {uint64_t(i)}, &one_p);
          CHECK(one[0] == batch[i]);
          CHECK((one_p[0] - probs[i]).cwiseAbs().maxCoeff() < 1e-6f);
        }
      }
    }
    nn::limit_kernels(nn::KernelSet::best);
  }
}

TEST_CASE(
    "F16 and BF16 weights widened in registers decode as their F32 values - writable params drop the pack") {
  const ModelConfig cfg = lockstep_config();
  const Model base = Model::random(cfg, 8);
  std::mt19937 rng(2);
  const IpuInputs a = random_ipu(cfg, 6, 60, rng), b = random_ipu(cfg, 3, 21, rng);
  for (const auto& [dtype, name_c] : {std::pair{DType::F16, "F16"}, std::pair{DType::BF16, "BF16"}}) {
    const std::string name = name_c;
    CAPTURE(name);
    const Model half = stored_as(base, dtype, name);
    Model full = stored_as(base, dtype, name + "_f32");  // the same rounded values ...
    REQUIRE(full.params() == half.params());             // ... and handing them out drops its packed copy
    CHECK(full.decode_pack() == nullptr);
    CHECK(full.decode_dtype() == "F32");
    std::vector<nn::RowMat> ph, pf;
    DecodeOptions exact;
    exact.f32_cache = true;  // the weights alone: the F16 cache is checked below
    const auto th = decode_batch(half, {&a, &b}, exact, {}, &ph);
    const auto tf = decode_batch(full, {&a, &b}, {}, {}, &pf);  // F32 copies packed per call
    for (int i = 0; i < 2; ++i) {
      CHECK(th[size_t(i)] == tf[size_t(i)]);
      CHECK((ph[size_t(i)] - pf[size_t(i)]).cwiseAbs().maxCoeff() < 1e-5f);
    }
    // The packed copy does not outlive a change of the parameters.
    full.params()[full.params().size() / 2] += 0.5f;
    CHECK(full.decode_pack() == nullptr);
  }
}

TEST_CASE("teacher-forced logits with packed weights equal nn's layers (AU/R decoder and ablate aur)") {
  for (const bool ablate_aur : {false, true}) {
    CAPTURE(ablate_aur);
    ModelConfig cfg = lockstep_config();
    cfg.ablate_aur = ablate_aur;
    const Model packed = stored_as(Model::random(cfg, 12), DType::F16, "forward");
    Model plain = stored_as(Model::random(cfg, 12), DType::F16, "forward_plain");
    REQUIRE(plain.params() == packed.params());  // drops plain's packed copy
    std::mt19937 rng(6);
    const IpuInputs in = random_ipu(cfg, 7, 45, rng);
    Tokens tok(kNumChannels, in.frames);
    for (int c = 0; c < kNumChannels; ++c)
      for (int t = 0; t < in.frames; ++t) tok(c, t) = t == 0 ? cfg.bos() : int(rng() % uint32_t(cfg.bins));
    const nn::RowMat M = forward_memory(packed, in);
    const nn::RowMat a = forward_logits(packed, in, M, tok), b = forward_logits(plain, in, M, tok);
    REQUIRE(a.rows() == b.rows());
    CHECK((a - b).cwiseAbs().maxCoeff() < 1e-5f * std::max(1.0f, b.cwiseAbs().maxCoeff()));
    CHECK(b.cwiseAbs().maxCoeff() > 0.1f);
  }
}

namespace {
// The first frame at which two token matrices differ in any channel (their length when none).
long first_difference(const Tokens& a, const Tokens& b) {
  for (long t = 0; t < a.cols(); ++t)
    if (a.col(t) != b.col(t)) return t;
  return a.cols();
}
}  // namespace

TEST_CASE(
    "F16 self-attention caches: the distributions of F32 caches within 1e-4, greedy tokens of the bundled "
    "model unchanged") {
  // Heads of 16 (the default), where F16 and BF16 checkpoints keep F16 caches on AVX-512 machines.
  const bool f16 = nn::kv_f16_supported(64, 4);
  ModelConfig cfg = lockstep_config();
  std::mt19937 rng(5);
  const IpuInputs a = random_ipu(cfg, 6, 80, rng), b = random_ipu(cfg, 9, 124, rng);
  DecodeOptions exact;
  exact.f32_cache = true;
  for (const auto& [dtype, name_c] : {std::pair{DType::F16, "F16"}, std::pair{DType::BF16, "BF16"}}) {
    const std::string name = name_c;
    CAPTURE(name);
    const Model m = stored_as(Model::random(cfg, 31), dtype, name + "_cache");
    CHECK(m.decode_cache_dtype() == (f16 ? "F16" : "F32"));
    std::vector<nn::RowMat> p16, p32;
    const auto t16 = decode_batch(m, {&a, &b}, {}, {}, &p16);
    const auto t32 = decode_batch(m, {&a, &b}, exact, {}, &p32);
    for (size_t i = 0; i < 2; ++i) {
      // Up to the first token that differs both decodings saw the same inputs.
      const long T = t16[i].cols(), same = first_difference(t16[i], t32[i]);
      MESSAGE(name << " IPU " << i << ": tokens equal for " << same << " of " << T << " frames");
      CHECK(same >= T / 2);
      float worst = 0;
      for (int c = 0; c < kNumChannels; ++c)
        for (long t = 0; t < std::min(same + 1, T); ++t)
          worst = std::max(worst, (p16[i].row(c * T + t) - p32[i].row(c * T + t)).cwiseAbs().maxCoeff());
      MESSAGE("  max |p16 - p32| " << worst);
      CHECK(worst < 1e-4f);
    }
  }
  // The bundled autoregressive model stored as F16: greedy tokens as with F32 caches.
  const auto ar = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / "transformer-ar.safetensors";
  const Model loaded = Model::load(ar);
  const Model m = stored_as(loaded, DType::F16, "ar_cache");
  CHECK(m.decode_cache_dtype() == (f16 ? "F16" : "F32"));
  std::mt19937 r2(8);
  const IpuInputs c = random_ipu(m.config(), 12, 124, r2), d = random_ipu(m.config(), 4, 40, r2);
  CHECK(decode_batch(m, {&c, &d}, {}) == decode_batch(m, {&c, &d}, exact));
}

TEST_CASE(
    "channels that repeat their token run one step ahead: decoding still equals re-running the prefix") {
  // The bundled autoregressive model's greedy tokens mostly repeat, so its channel decoders run the
  // next step ahead nearly everywhere and take that row at the next step.
  const auto ar = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / "transformer-ar.safetensors";
  const Model m = Model::load(ar);
  std::mt19937 rng(12);
  const IpuInputs a = random_ipu(m.config(), 5, 40, rng), b = random_ipu(m.config(), 3, 23, rng);
  DecodeOptions exact;
  exact.f32_cache = true;  // as the teacher-forced pass that decode_naive re-runs
  std::vector<nn::RowMat> probs;
  const auto batch = decode_batch(m, {&a, &b}, exact, {}, &probs);
  long repeats = 0, steps = 0;
  for (long t = 1; t < batch[0].cols(); ++t, ++steps) repeats += batch[0].col(t) == batch[0].col(t - 1);
  MESSAGE("steps repeating all nine tokens: " << repeats << " of " << steps);
  CHECK(repeats * 2 > steps);
  CHECK(decode_naive(m, a, exact) == batch[0]);
  CHECK(decode_naive(m, b, exact, 1) == batch[1]);
  CHECK(decode(m, b, exact, 1) == batch[1]);
  // The distributions of every step against the teacher-forced pass on the decoded tokens.
  for (size_t i = 0; i < 2; ++i) {
    const IpuInputs& in = i == 0 ? a : b;
    Tokens tin(kNumChannels, in.frames);
    tin.col(0).setConstant(m.config().bos());
    tin.rightCols(in.frames - 1) = batch[i].leftCols(in.frames - 1);
    const nn::RowMat lg = forward_logits(m, in, forward_memory(m, in), tin);
    float worst = 0;
    for (long r = 0; r < lg.rows(); ++r) {
      Eigen::RowVectorXf p = (lg.row(r).array() - lg.row(r).maxCoeff()).exp();
      p /= p.sum();
      worst = std::max(worst, (p - probs[i].row(r)).cwiseAbs().maxCoeff());
    }
    MESSAGE("IPU " << i << ": max |p - teacher-forced p| " << worst);
    CHECK(worst < 1e-5f);
  }
}

TEST_CASE("running several steps ahead on repeated tokens gives bit for bit the tokens and distributions "
          "of never running ahead") {
  // The bundled autoregressive model (its greedy tokens hold for many steps), as F32 and stored as F16
  // (F16 weights and caches): every run-ahead length, in batches and alone, greedy and sampled, equals
  // plain step-by-step decoding exactly.
  const auto ar = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / "transformer-ar.safetensors";
  const Model loaded = Model::load(ar);
  std::mt19937 rng(21);
  const IpuInputs a = random_ipu(loaded.config(), 9, 124, rng), b = random_ipu(loaded.config(), 3, 23, rng),
                  c = random_ipu(loaded.config(), 6, 70, rng);
  for (const bool f16 : {false, true}) {
    CAPTURE(f16);
    const Model m = f16 ? stored_as(loaded, DType::F16, "runahead") : Model::load(ar);
    for (const bool sample : {false, true}) {
      CAPTURE(sample);
      DecodeOptions plain{sample, 1.0f, 0.9f, 3};
      plain.run_ahead = 0;
      std::vector<nn::RowMat> p0;
      const auto t0 = decode_batch(m, {&a, &b, &c}, plain, {}, &p0);
      if (!sample) {
        long held = 0, steps = 0;  // steps at which a channel's input token repeats its previous one
        for (int ch = 0; ch < kNumChannels; ++ch)
          for (long t = 2; t < t0[0].cols(); ++t, ++steps) held += t0[0](ch, t - 1) == t0[0](ch, t - 2);
        MESSAGE("steps with a repeated input token: " << held << " of " << steps);
        CHECK(held * 2 > steps);
      }
      for (const int k : {1, 2, 5, 32, -1}) {
        CAPTURE(k);
        DecodeOptions o = plain;
        o.run_ahead = k;
        std::vector<nn::RowMat> pk;
        const auto tk = decode_batch(m, {&a, &b, &c}, o, {}, &pk);
        for (size_t i = 0; i < 3; ++i) {
          CHECK(tk[i] == t0[i]);
          CHECK(pk[i] == p0[i]);  // exact: the same operations on the same inputs
        }
        std::vector<nn::RowMat> p1;
        const auto t1 = decode_batch(m, {&c}, o, {2}, &p1);  // alone
        CHECK(t1[0] == t0[2]);
        CHECK(p1[0] == p0[2]);
      }
    }
  }
  DecodeOptions bad;
  bad.run_ahead = kMaxRunAhead + 1;
  CHECK_THROWS_WITH_AS(decode(loaded, a, bad), doctest::Contains("run_ahead"), Error);
}

TEST_CASE("a thread's next batch decodes exactly as a fresh thread's first, whatever the last one left") {
  // Nothing a batch leaves behind on its thread (its caches' and cross-attention keys' memory, the
  // per-thread scratch) carries over: decoding a batch after another one (of other sizes and
  // values) gives exactly what it gives on a fresh thread.
  const ModelConfig cfg = lockstep_config();
  const Model m = stored_as(Model::random(cfg, 12), DType::F16, "reuse");
  std::mt19937 rng(31);
  std::vector<IpuInputs> a_in, b_in;
  for (const auto& [w, t] : {std::pair{5, 120}, std::pair{3, 97}, std::pair{6, 124}, std::pair{4, 110}})
    a_in.push_back(random_ipu(cfg, w, t, rng));
  for (const auto& [w, t] : {std::pair{9, 124}, std::pair{8, 124}, std::pair{7, 90}, std::pair{9, 124},
                             std::pair{2, 40}})
    b_in.push_back(random_ipu(cfg, w, t, rng));
  std::vector<const IpuInputs*> a, b;
  for (const auto& in : a_in) a.push_back(&in);
  for (const auto& in : b_in) b.push_back(&in);
  for (const bool f32_cache : {false, true}) {
    CAPTURE(f32_cache);
    DecodeOptions opt{true, 1.0f, 0.9f, 4};
    opt.f32_cache = f32_cache;
    std::vector<Tokens> fresh;
    std::vector<nn::RowMat> fresh_p;
    std::thread([&] { fresh = decode_batch(m, a, opt, {}, &fresh_p); }).join();  // a thread of its own
    std::vector<nn::RowMat> pb, pa;
    (void)decode_batch(m, b, opt, {}, &pb);  // larger buffers, other values
    const auto again = decode_batch(m, a, opt, {}, &pa);
    REQUIRE(again.size() == fresh.size());
    for (size_t i = 0; i < a.size(); ++i) {
      CHECK(again[i] == fresh[i]);
      CHECK(pa[i] == fresh_p[i]);
    }
  }
}
