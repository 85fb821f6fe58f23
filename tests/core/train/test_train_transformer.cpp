// The trainable transformer: gradient parity with the independent PyTorch implementation
// (../shared/fixtures/parity/small: every grad.* tensor, memory, logits, loss), chunking, ablations.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <functional>

#include "core/small_model.hpp"
#include "shared_data.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/tensor_io.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/text_neighbours.hpp"
#include "upperface/train/transformer_model.hpp"

using namespace upperface;

namespace {
struct GradParity {
  ModelConfig cfg;
  train::Batch batch;
  SafeTensors expected;
  std::unique_ptr<train::TransformerModel> model;
};
GradParity load_grad_parity(const std::filesystem::path& dir) {
  auto m = train::TransformerModel::load(dir / "model.safetensors");
  ModelConfig cfg = m->cfg();
  auto tb = read_tensor_batch(SafeTensors::read(dir / "inputs.safetensors"), cfg);
  auto batch = train::batch_from_tensors(tb, cfg);
  // The fixture's gradients are of the eval-mode loss: no dropout.
  cfg.dropout = 0.0;
  auto nm = std::make_unique<train::TransformerModel>(cfg, 0);
  nm->params() = m->params();
  return {cfg, std::move(batch), SafeTensors::read(dir / "expected.safetensors"), std::move(nm)};
}
GradParity load_grad_parity() { return load_grad_parity(test::shared("fixtures/parity/small")); }

// Memory, logits and loss at the fixture README's tolerances, then every grad.* tensor within
// 1e-4 * max(1, max |expected|).
void check_grad_parity(GradParity& p) {
  auto& m = *p.model;
  const auto& bt = p.batch;
  const int B = bt.B, W = bt.W, T = bt.T, d = p.cfg.d_model, V = p.cfg.bins, C = kNumChannels;

  const auto o = m.outputs(bt);
  const auto mem = p.expected.floats("memory");
  REQUIRE(mem.size() == o.memory.size());
  double max_mem = 0;
  for (int b = 0; b < B; ++b)
    for (int w = 0; w < W; ++w)
      if (bt.word_mask[size_t(b * W + w)] > 0.5f)
        for (int i = 0; i < d; ++i) {
          const size_t k = size_t((long(b) * W + w) * d + i);
          max_mem = std::max(max_mem, double(std::abs(mem[k] - o.memory[k])));
        }
  MESSAGE("memory max |diff| = " << max_mem);
  CHECK(max_mem <= 1e-4);
  const auto lg = p.expected.floats("logits");
  REQUIRE(lg.size() == o.logits.size());
  double max_lg = 0;
  for (int b = 0; b < B; ++b)
    for (int c = 0; c < C; ++c)
      for (int t = 0; t < T; ++t)
        if (bt.frame_mask[size_t(b * T + t)] > 0.5f)
          for (int v = 0; v < V; ++v) {
            const size_t k = size_t(((long(b) * C + c) * T + t) * V + v);
            max_lg = std::max(max_lg, double(std::abs(lg[k] - o.logits[k])));
          }
  MESSAGE("logits max |diff| = " << max_lg);
  CHECK(max_lg <= 1e-4);
  const double loss_ref = p.expected.floats("loss")[0];
  CHECK(std::abs(o.loss - loss_ref) <= 1e-4 * std::abs(loss_ref));

  m.zero_grads();
  train::Rng rng(1);
  const double loss = m.forward_backward(bt, true, rng);
  CHECK(std::abs(loss - loss_ref) <= 1e-4 * std::abs(loss_ref));
  int compared = 0;
  double worst = 0;
  std::string worst_name;
  for (const auto& v : m.views()) {
    const auto* t = p.expected.find("grad." + v.name);
    REQUIRE_MESSAGE(t != nullptr, "expected.safetensors has no grad." << v.name);
    const auto e = p.expected.floats("grad." + v.name);
    REQUIRE(e.size() == v.numel());
    double emax = 0, dmax = 0;
    for (size_t i = 0; i < e.size(); ++i) {
      emax = std::max(emax, double(std::abs(e[i])));
      dmax = std::max(dmax, double(std::abs(e[i] - m.grads()[v.offset + i])));
    }
    const double rel = dmax / std::max(1.0, emax);
    if (rel > worst) worst = rel, worst_name = v.name;
    CAPTURE(v.name);
    CHECK(dmax <= 1e-4 * std::max(1.0, emax));
    ++compared;
  }
  MESSAGE(compared << " gradients compared; worst " << worst_name << " at " << worst
                   << " of max(1, max|expected|)");
  CHECK(compared == int(param_table(p.cfg).size()));
  int grads_in_file = 0;  // and the fixture has no gradient this model lacks
  for (const auto& t : p.expected.tensors()) grads_in_file += t.name.rfind("grad.", 0) == 0;
  CHECK(grads_in_file == compared);
}
}  // namespace

TEST_CASE("gradient parity: every grad tensor - memory - logits - loss match PyTorch") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();
  // Every kernel path this machine can run: AVX-512 GEMM, AVX2 dot products, portable/Eigen.
  for (const auto set : {nn::KernelSet::best, nn::KernelSet::avx2, nn::KernelSet::portable}) {
    nn::limit_kernels(set);
    const std::string kernels = nn::kernels_use_avx512() ? "avx512"
                                : nn::kernels_use_avx2() ? "avx2"
                                                         : "portable";
    CAPTURE(kernels);
    check_grad_parity(p);
  }
  nn::limit_kernels(nn::KernelSet::best);
}

TEST_CASE("gradient parity of the ablations: cmam and aur fixtures made by tools/torch_reference.py") {
  for (const char* a : {"cmam", "aur"}) {
    CAPTURE(a);
    const auto dir =
        std::filesystem::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures" / (std::string("parity_ablate_") + a);
    REQUIRE(std::filesystem::exists(dir / "expected.safetensors"));
    auto p = load_grad_parity(dir);
    CHECK(p.cfg.ablations() == std::vector<std::string>{a});
    check_grad_parity(p);
    // Free-running decoding of the inference core honours the ablation too.
    const Model model = Model::load(dir / "model.safetensors");
    const auto tb = read_tensor_batch(SafeTensors::read(dir / "inputs.safetensors"), model.config());
    const auto r = run_tensor_batch(model, tb);
    const auto gr = p.expected.ints("greedy");
    REQUIRE(gr.size() == r.greedy.size());
    long mismatches = 0;
    for (int b = 0; b < tb.B; ++b)
      for (int c = 0; c < kNumChannels; ++c)
        for (int t = 0; t < tb.T; ++t)
          if (tb.frame_mask[size_t(b)](t) > 0.5f) {
            const size_t k = size_t((long(b) * kNumChannels + c) * tb.T + t);
            mismatches += gr[k] != r.greedy[k];
          }
    CHECK(mismatches == 0);
  }
}

TEST_CASE("transformer training: chunked batches give the same loss and gradients as one chunk") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();
  // Six IPUs: the fixture's three twice, so the batch runs as two chunks of at most four.
  train::Batch big;
  const auto& s = p.batch;
  big.resize(2 * s.B, s.W, s.L, s.E, s.T);
  auto dup = [&](auto& dst, const auto& src) {
    std::copy(src.begin(), src.end(), dst.begin());
    std::copy(src.begin(), src.end(), dst.begin() + long(src.size()));
  };
  dup(big.f0, s.f0), dup(big.f0_mask, s.f0_mask), dup(big.text, s.text), dup(big.word_pos, s.word_pos);
  dup(big.word_mask, s.word_mask), dup(big.tokens_in, s.tokens_in), dup(big.targets, s.targets);
  dup(big.frame_mask, s.frame_mask);
  auto& m = *p.model;
  train::Rng rng(1);
  m.zero_grads();
  const double l1 = m.forward_backward(s, true, rng);
  const auto g1 = m.grads();
  m.zero_grads();
  const double l2 = m.forward_backward(big, true, rng);
  CHECK(l2 == doctest::Approx(l1).epsilon(1e-5));  // the same IPUs twice: the same mean
  double worst = 0, gmax = 0;
  for (size_t i = 0; i < g1.size(); ++i) {
    worst = std::max(worst, double(std::abs(g1[i] - m.grads()[i])));
    gmax = std::max(gmax, double(std::abs(g1[i])));
  }
  CHECK(worst <= 1e-5 * std::max(1.0, gmax));
}

namespace {
ModelConfig tiny_config() {
  ModelConfig c = test::small_model_config(16, 24, 8, 5);
  c.f0_frames_per_word = 6;
  return c;
}
// Two IPUs of different lengths with random inputs and targets.
train::Batch tiny_batch(const ModelConfig& c, uint64_t seed) {
  train::Rng r(seed);
  train::Batch b;
  b.resize(2, 3, c.f0_frames_per_word, c.text_dim, 7);
  const int words[2] = {3, 2}, frames[2] = {7, 5};
  for (int i = 0; i < 2; ++i) {
    for (int w = 0; w < words[i]; ++w) {
      const size_t bw = size_t(i * 3 + w);
      b.word_mask[bw] = 1.f;
      b.word_pos[bw] = 2.f * float(w);
      for (int l = 0; l < c.f0_frames_per_word - w; ++l) {
        b.f0[bw * size_t(c.f0_frames_per_word) + size_t(l)] = float(r.uniform());
        b.f0_mask[bw * size_t(c.f0_frames_per_word) + size_t(l)] = 1.f;
      }
      for (int e = 0; e < c.text_dim; ++e) b.text[bw * size_t(c.text_dim) + size_t(e)] = r.normal();
    }
    for (int t = 0; t < frames[i]; ++t) {
      b.frame_mask[size_t(i * 7 + t)] = 1.f;
      for (int ch = 0; ch < kNumChannels; ++ch) {
        const size_t k = (size_t(i) * kNumChannels + size_t(ch)) * 7 + size_t(t);
        b.targets[k] = int32_t(r.below(uint64_t(c.bins)));
        b.tokens_in[k] = t == 0 ? c.bos() : b.targets[k - 1];
      }
    }
  }
  return b;
}
IpuInputs ipu_of(const train::Batch& b, int i, const ModelConfig& c) {
  IpuInputs in;
  const int W = b.W, L = b.L, E = b.E;
  in.f0.resize(W, L);
  in.f0_mask.resize(W, L);
  in.text.resize(W, E);
  in.word_pos.resize(W);
  in.word_mask.resize(W);
  for (int w = 0; w < W; ++w) {
    const size_t bw = size_t(i * W + w);
    for (int l = 0; l < L; ++l)
      in.f0(w, l) = b.f0[bw * size_t(L) + size_t(l)],
               in.f0_mask(w, l) = b.f0_mask[bw * size_t(L) + size_t(l)];
    for (int e = 0; e < E; ++e) in.text(w, e) = b.text[bw * size_t(E) + size_t(e)];
    in.word_pos(w) = b.word_pos[bw];
    in.word_mask(w) = b.word_mask[bw];
  }
  in.frames = b.frames(i);
  (void)c;
  return in;
}
}  // namespace

TEST_CASE("the inference F0 encoder computes only unmasked frames: holes, fractional weights, a word without F0") {
  const ModelConfig c = tiny_config();
  train::TransformerModel tm(c, 8);
  const auto path = test::scratch("f0_holes") / "m.safetensors";
  tm.save(path);
  const Model m = Model::load(path);
  train::Batch bt = tiny_batch(c, 21);
  const int L = c.f0_frames_per_word;
  // IPU 0: word 0 with holes and a half-weighted frame, word 2 with no F0 at all (its F0 values stay
  // random: the mask must hide them); IPU 1 keeps its prefix masks.
  const float holes[6] = {1.f, 0.f, 1.f, 0.5f, 0.f, 1.f};
  for (int l = 0; l < L; ++l) {
    bt.f0[size_t(l)] = 0.1f + 0.1f * float(l);
    bt.f0_mask[size_t(l)] = holes[l % 6];
    bt.f0[size_t(2 * L + l)] = 0.9f;
    bt.f0_mask[size_t(2 * L + l)] = 0.f;
  }
  const auto o = tm.outputs(bt);
  double worst = 0, spread = 0;
  for (int i = 0; i < bt.B; ++i) {
    const IpuInputs in = ipu_of(bt, i, c);
    Tokens tok(kNumChannels, bt.T);
    for (int ch = 0; ch < kNumChannels; ++ch)
      for (int t = 0; t < bt.T; ++t)
        tok(ch, t) = bt.tokens_in[(size_t(i) * kNumChannels + size_t(ch)) * size_t(bt.T) + size_t(t)];
    const nn::RowMat lg = forward_logits(m, in, forward_memory(m, in), tok);
    for (int ch = 0; ch < kNumChannels; ++ch)
      for (int t = 0; t < in.frames; ++t)
        for (int v = 0; v < c.bins; ++v) {
          const double want =
              o.logits[((size_t(i) * kNumChannels + size_t(ch)) * size_t(bt.T) + size_t(t)) * size_t(c.bins) +
                       size_t(v)];
          worst = std::max(worst, std::abs(double(lg(long(ch) * bt.T + t, v)) - want));
          spread = std::max(spread, std::abs(want));
        }
  }
  CHECK(spread > 0.1);
  CHECK(worst < 1e-4);
  // The masks matter: the hole's weight to 1 changes the memory.
  IpuInputs in = ipu_of(bt, 0, c);
  const nn::RowMat M0 = forward_memory(m, in);
  in.f0_mask(0, 1) = 1.f;
  CHECK((forward_memory(m, in) - M0).cwiseAbs().maxCoeff() > 1e-6f);
}

TEST_CASE("ablations: tensor table - checkpoint round trip - training logits equal the inference core's") {
  for (const char* a : {"none", "speech", "text", "cmam", "aur"}) {
    CAPTURE(a);
    ModelConfig c = tiny_config();
    const std::string s = a;
    c.ablate_speech = s == "speech", c.ablate_text = s == "text", c.ablate_cmam = s == "cmam",
    c.ablate_aur = s == "aur";
    const auto table = param_table(c);
    auto has = [&](const std::string& n) {
      return std::any_of(table.begin(), table.end(), [&](const ParamSpec& p) { return p.name == n; });
    };
    CHECK(has("cmam.layers.0.norm1.weight") == (s != "cmam"));
    CHECK(has("aur.conv.0.weight") == (s != "aur"));
    for (const auto& p : table)
      if (p.name == "aur.heads.3.weight") CHECK(p.shape == Shape{8, s == "aur" ? 16 : kAurFilters});
    train::TransformerModel tm(c, 5);
    const auto path = test::scratch("ablate_" + s) / "m.safetensors";
    tm.save(path);
    const Model m = Model::load(path);
    CHECK(m.config().ablations() == c.ablations());
    // The trainer's batched forward and the inference core's per-IPU forward agree.
    const auto bt = tiny_batch(c, 9);
    const auto o = tm.outputs(bt);
    for (int i = 0; i < bt.B; ++i) {
      const IpuInputs in = ipu_of(bt, i, c);
      const nn::RowMat M = forward_memory(m, in);
      Tokens tok(kNumChannels, bt.T);
      for (int ch = 0; ch < kNumChannels; ++ch)
        for (int t = 0; t < bt.T; ++t)
          tok(ch, t) = bt.tokens_in[(size_t(i) * kNumChannels + size_t(ch)) * size_t(bt.T) + size_t(t)];
      const nn::RowMat lg = forward_logits(m, in, M, tok);
      double worst = 0;
      for (int ch = 0; ch < kNumChannels; ++ch)
        for (int t = 0; t < in.frames; ++t)
          for (int v = 0; v < c.bins; ++v)
            worst = std::max(
                worst, double(std::abs(
                           lg(long(ch) * bt.T + t, v) -
                           o.logits[((size_t(i) * kNumChannels + size_t(ch)) * size_t(bt.T) + size_t(t)) * 8 +
                                    size_t(v)])));
      CHECK(worst < 1e-4);
      // KV-cached decoding (the aur ablation has its own step path) equals re-running the prefix.
      CHECK(decode(m, in, {}) == decode_naive(m, in, {}));
    }
  }
  // A checkpoint that names an unknown ablation is refused.
  auto j = tiny_config().to_json();
  j["ablate"] = {"nose"};
  CHECK_THROWS_WITH(ModelConfig::from_json(j), doctest::Contains("not one of speech, text, cmam, aur"));
}

TEST_CASE("transformer training: batches that do not fit the model and non-transformer files are refused") {
  ModelConfig c = tiny_config();
  train::TransformerModel m(c, 1);
  train::Rng rng(1);
  auto bt = tiny_batch(c, 3);
  auto wrong_l = bt;
  wrong_l.resize(bt.B, bt.W, bt.L + 1, bt.E, bt.T);
  CHECK_THROWS_WITH(m.forward_backward(wrong_l, true, rng), doctest::Contains("F0 frames per word"));
  auto bad_target = bt;
  bad_target.targets[0] = c.bins;  // frame 0 of IPU 0 is real
  CHECK_THROWS_WITH(m.forward_backward(bad_target, true, rng), doctest::Contains("outside 0..7"));
  auto bad_token = bt;
  bad_token.tokens_in[0] = c.bins + 1;  // beyond BOS
  CHECK_THROWS_WITH(m.forward_backward(bad_token, true, rng), doctest::Contains("outside 0..8"));
  auto no_words = bt;
  for (int w = 0; w < bt.W; ++w) no_words.word_mask[size_t(w)] = 0.f;
  CHECK_THROWS_WITH(m.forward_backward(no_words, true, rng), doctest::Contains("has no words"));
  // An LSTM checkpoint is not a transformer: the loader names the file and the format.
  const auto dir = test::scratch("tf_bad_load");
  SafeTensorsWriter w;
  w.set_metadata("config", R"({"format": "upperface-lstm", "version": 1})");
  const float x = 0.f;
  w.add("decoders.0.head.bias", {1}, &x);
  w.write(dir / "lstm.safetensors");
  CHECK_THROWS_WITH(train::TransformerModel::load(dir / "lstm.safetensors"),
                    doctest::Contains("unknown format \"upperface-lstm\""));
}

TEST_CASE("token dropout: previous-frame tokens become BOS in training only") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();  // dropout 0: training and evaluation differ only by token dropout
  const auto& s = p.batch;
  const double eval = p.model->outputs(s).loss;
  train::Rng rng(7);
  p.model->zero_grads();
  CHECK(p.model->forward_backward(s, true, rng) == doctest::Approx(eval).epsilon(1e-6));  // key absent: off

  ModelConfig cfg = p.cfg;
  cfg.extra["token_dropout"] = 0.999999;  // with this seed every token t >= 1 is dropped
  train::TransformerModel m(cfg, 0);
  m.params() = p.model->params();
  train::Batch all_bos = s;
  for (int b = 0; b < s.B; ++b)
    for (int c = 0; c < kNumChannels; ++c)
      for (int t = 1; t < s.T; ++t) all_bos.tokens_in[(size_t(b) * kNumChannels + c) * s.T + t] = cfg.bins;
  const double want = m.outputs(all_bos).loss;
  CHECK(want != doctest::Approx(eval).epsilon(1e-5));  // BOS inputs change the prediction
  m.zero_grads();
  CHECK(m.forward_backward(s, true, rng) == doctest::Approx(want).epsilon(1e-6));
  CHECK(m.outputs(s).loss == doctest::Approx(eval).epsilon(1e-6));  // evaluation never drops tokens
}

// A training-only term (config key `key` = value) changes the training loss, not the evaluation
// loss, and the analytic gradient of each named parameter tensor matches central differences at
// its largest entry.
void check_training_term(const std::string& key, double value,
                         const std::function<std::vector<std::string>(const ModelConfig&)>& params_of) {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();  // dropout 0
  const auto& s = p.batch;
  const double eval = p.model->outputs(s).loss;
  ModelConfig cfg = p.cfg;
  cfg.extra[key] = value;
  train::TransformerModel m(cfg, 0);
  m.params() = p.model->params();
  train::Rng rng(1);
  m.zero_grads();
  const double with_term = m.forward_backward(s, true, rng);
  CHECK(with_term > eval + 1e-4);                                   // the term is active on this batch
  CHECK(m.outputs(s).loss == doctest::Approx(eval).epsilon(1e-7));  // evaluation leaves it out
  const auto g = m.grads();
  const auto table = param_table(cfg);
  for (const std::string& want : params_of(cfg)) {
    const ParamSpec* spec = nullptr;
    for (const auto& q : table)
      if (q.name == want) spec = &q;
    REQUIRE(spec != nullptr);
    size_t n = 1;
    for (auto d : spec->shape) n *= size_t(d);
    size_t at = spec->offset;
    for (size_t i = 0; i < n; ++i)
      if (std::abs(g[spec->offset + i]) > std::abs(g[at])) at = spec->offset + i;
    float& x = m.params()[at];
    const float x0 = x, h = 1e-3f * std::max(1.0f, std::abs(x0));
    x = x0 + h;
    const double lp = m.forward_backward(s, true, rng);
    x = x0 - h;
    const double lm = m.forward_backward(s, true, rng);
    x = x0;
    INFO(key << ": " << want);
    CHECK(g[at] == doctest::Approx((lp - lm) / (2.0 * h)).epsilon(2e-2));
  }
}

std::vector<std::string> text_proj_and_last_cmam_norm(const ModelConfig& cfg) {
  return {"text_proj.weight", "cmam.layers." + std::to_string(cfg.cmam_layers - 1) + ".norm3.weight"};
}

TEST_CASE("memory variance term: training only, and its gradient matches finite differences") {
  // The text projection and the last CMAM norm reach the loss through M only.
  check_training_term("memory_variance", 3.0, text_proj_and_last_cmam_norm);
}

TEST_CASE("memory supervision term: training only, and its gradient matches finite differences") {
  check_training_term("memory_supervision", 5.0, text_proj_and_last_cmam_norm);
}

TEST_CASE("guided attention term: training only, and its gradient matches finite differences") {
  // The first CMAM layer's cross-attention input projection (CMAM term), the text projection (both
  // terms, through the keys) and the last decoder layer's cross-attention of channel 0 (decoder term).
  check_training_term("guided_attention", 5.0, [](const ModelConfig& cfg) {
    return std::vector<std::string>{
        "text_proj.weight", "cmam.layers.0.multihead_attn.in_proj_weight",
        "decoders.0.layers." + std::to_string(cfg.dec_layers - 1) + ".multihead_attn.in_proj_weight"};
  });
}

// Two gradients of the same parameters agree within 1e-5 of the largest |expected| (at least 1).
void check_same_grads(const std::vector<float>& expected, const std::vector<float>& got) {
  REQUIRE(expected.size() == got.size());
  double worst = 0, scale = 0;
  for (size_t i = 0; i < expected.size(); ++i) {
    worst = std::max(worst, double(std::abs(expected[i] - got[i])));
    scale = std::max(scale, double(std::abs(expected[i])));
  }
  CHECK(worst <= 1e-5 * std::max(1.0, scale));
}

TEST_CASE("text noise: Gaussian noise on the real words' embeddings in training only") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();  // dropout 0: the noise is the only random draw of a training step
  const auto& s = p.batch;
  const double eval = p.model->outputs(s).loss;
  const double sd = 0.3;
  ModelConfig cfg = p.cfg;
  cfg.extra["text_noise"] = sd;
  train::TransformerModel m(cfg, 0);
  m.params() = p.model->params();
  train::Rng rng(11);
  m.zero_grads();
  const double noisy = m.forward_backward(s, true, rng);
  const auto g_noisy = m.grads();
  CHECK(noisy != doctest::Approx(eval).epsilon(1e-5));              // the noise changes the step
  CHECK(m.outputs(s).loss == doctest::Approx(eval).epsilon(1e-7));  // evaluation never adds it

  // The same draws, added by hand to the real words of the batch, give the same loss and gradients
  // in a model without the key: the noise goes where it says and nowhere else (padding untouched).
  train::Rng draw(11);
  train::Batch by_hand = s;
  for (long r = 0; r < long(s.B) * s.W; ++r)
    if (s.word_mask[size_t(r)] > 0)
      for (int e = 0; e < s.E; ++e) by_hand.text[size_t(r * s.E + e)] += float(sd) * draw.normal();
  train::Rng unused(0);
  p.model->zero_grads();
  CHECK(p.model->forward_backward(by_hand, true, unused) == doctest::Approx(noisy).epsilon(1e-6));
  const auto g_hand = p.model->grads();
  check_same_grads(g_hand, g_noisy);

  // With the text ablated there is nothing to add noise to.
  ModelConfig ab = cfg;
  ab.ablate_text = true;
  train::TransformerModel ma(ab, 0);
  ma.params() = p.model->params();
  train::Rng r1(11);
  ma.zero_grads();
  CHECK(ma.forward_backward(s, true, r1) == doctest::Approx(ma.outputs(s).loss).epsilon(1e-7));
}

TEST_CASE("neighbour substitution: a real word's embedding becomes a table neighbour's, in training only") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_grad_parity();  // dropout 0: the substitution is the only random draw of a step
  const auto& s = p.batch;
  const int E = s.E;
  // A table of E-dimensional words whose neighbours the batch's words take.
  const auto dir = test::scratch("text_swap_table");
  std::string json = R"({"precision":8,"l2NormIndex":)" + std::to_string(E) + R"(,"wordIndex":)" +
                     std::to_string(E + 1) + R"(,"size":6,"dimensions":)" + std::to_string(E) + R"(,"words":[)";
  for (int i = 0; i < 6; ++i) json += std::string(i ? "," : "") + "\"w" + std::string(1, char('a' + i)) + "\"";
  json += R"(],"vectors":{)";
  train::Rng vr(5);
  for (int i = 0; i < 6; ++i) {
    json += std::string(i ? "," : "") + "\"w" + std::string(1, char('a' + i)) + "\":[";
    for (int e = 0; e < E; ++e) json += std::to_string(vr.normal()) + ",";
    json += "1," + std::to_string(i) + "]";
  }
  json += R"(},"unkVector":[0]})";
  {
    std::ofstream f(dir / "mini.json", std::ios::binary);
    f << json;
  }
  build_embedding_table(dir / "mini.json", dir / "mini.ufemb", 5, "mini");  // "wf" is the unknown row
  const auto tab = EmbeddingTable::load(dir / "mini.ufemb");
  std::vector<float> rows;
  std::vector<std::string> labels;
  for (long r = 0; r < long(s.B) * s.W; ++r)
    if (s.word_mask[size_t(r)] > 0) {
      rows.insert(rows.end(), s.text.begin() + r * E, s.text.begin() + (r + 1) * E);
      labels.push_back("word" + std::to_string(r));
    }
  const int K = 3;
  auto nb = std::make_shared<const train::TextNeighbours>(train::TextNeighbours::build(tab, rows, labels, K, 6));

  const double eval = p.model->outputs(s).loss;
  ModelConfig cfg = p.cfg;
  cfg.extra["text_swap"] = 1.0;
  cfg.extra["text_swap_k"] = K;
  train::TransformerModel m(cfg, 0);
  m.params() = p.model->params();
  train::Rng rng(11);
  m.zero_grads();
  CHECK(m.forward_backward(s, true, rng) == doctest::Approx(eval).epsilon(1e-7));  // no neighbours: no change
  m.set_text_neighbours(nb);
  train::Rng rng2(11);
  m.zero_grads();
  const double swapped = m.forward_backward(s, true, rng2);
  const auto g_swapped = m.grads();
  CHECK(swapped != doctest::Approx(eval).epsilon(1e-5));
  CHECK(m.outputs(s).loss == doctest::Approx(eval).epsilon(1e-7));  // evaluation never swaps

  // The same draws, applied by hand, give the same loss and gradients without the key.
  train::Rng draw(11);
  train::Batch by_hand = s;
  for (long r = 0; r < long(s.B) * s.W; ++r)
    if (s.word_mask[size_t(r)] > 0) {
      (void)draw.uniform();  // p = 1: always swapped
      const int j = std::min(K - 1, int(draw.uniform() * K));
      const float* v = nb->neighbour(s.text.data() + r * E, j);
      REQUIRE(v != nullptr);
      std::copy(v, v + E, by_hand.text.begin() + r * E);
    }
  train::Rng unused(0);
  p.model->zero_grads();
  CHECK(p.model->forward_backward(by_hand, true, unused) == doctest::Approx(swapped).epsilon(1e-6));
  const auto g_hand = p.model->grads();
  check_same_grads(g_hand, g_swapped);

  // A clone shares the neighbours; the text ablated has nothing to swap.
  auto c = m.clone();
  train::Rng rng3(11);
  c->zero_grads();
  CHECK(c->forward_backward(s, true, rng3) == doctest::Approx(swapped).epsilon(1e-9));
  ModelConfig ab = cfg;
  ab.ablate_text = true;
  train::TransformerModel ma(ab, 0);
  ma.params() = p.model->params();
  ma.set_text_neighbours(nb);
  train::Rng r1(11);
  ma.zero_grads();
  CHECK(ma.forward_backward(s, true, r1) == doctest::Approx(ma.outputs(s).loss).epsilon(1e-7));
}
