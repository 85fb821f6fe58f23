// Parity with the independent PyTorch implementation (../shared/fixtures/parity/small): memory, logits,
// loss and greedy tokens at the fixture README's tolerances; and KV-cached decoding against re-running.
#include <doctest/doctest.h>

#include <cmath>

#include "shared_data.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/tensor_io.hpp"
#include "upperface/nn/kernels.hpp"

using namespace upperface;

namespace {
struct Parity {
  Model model;
  TensorBatch batch;
  SafeTensors expected;
};
Parity load_parity() {
  const auto dir = test::shared("fixtures/parity/small");
  Model m = Model::load(dir / "model.safetensors");
  auto inputs = SafeTensors::read(dir / "inputs.safetensors");
  auto tb = read_tensor_batch(inputs, m.config());
  return {std::move(m), std::move(tb), SafeTensors::read(dir / "expected.safetensors")};
}
}  // namespace

TEST_CASE("the fixture checkpoint loads with its non-default config") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  auto p = load_parity();
  const auto& c = p.model.config();
  CHECK(c.d_model == 32);
  CHECK(c.enc_layers == 2);
  CHECK(c.cmam_layers == 1);
  CHECK(c.dec_layers == 2);
  CHECK(c.bins == 16);
  CHECK(c.text_dim == 24);
  CHECK(p.model.params().size() == param_count(c));
  CHECK(p.batch.B == 3);
}

TEST_CASE("parity: memory, teacher-forced logits, loss and greedy tokens match PyTorch") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  auto p = load_parity();
  // Every kernel path this machine can run: AVX-512, AVX2+FMA, portable.
  for (const auto set : {nn::KernelSet::best, nn::KernelSet::avx2, nn::KernelSet::portable}) {
    nn::limit_kernels(set);
    const std::string kernels = nn::kernels_use_avx512() ? "avx512"
                                : nn::kernels_use_avx2() ? "avx2"
                                                         : "portable";
    CAPTURE(kernels);
    MESSAGE("kernels: " << kernels);
    const auto r = run_tensor_batch(p.model, p.batch);
    nn::limit_kernels(nn::KernelSet::best);
    const auto& tb = p.batch;
    const int B = tb.B, W = tb.W, T = tb.T, d = r.d, V = r.V, C = kNumChannels;

    const auto mem = p.expected.floats("memory");
    REQUIRE(mem.size() == r.memory.size());
    double max_mem = 0;
    for (int b = 0; b < B; ++b)
      for (int w = 0; w < W; ++w) {
        if (tb.ipus[size_t(b)].word_mask(w) < 0.5f) continue;
        for (int i = 0; i < d; ++i) {
          const size_t k = size_t((long(b) * W + w) * d + i);
          max_mem = std::max(max_mem, double(std::abs(mem[k] - r.memory[k])));
        }
      }
    MESSAGE("memory max |diff| = " << max_mem);
    CHECK(max_mem <= 1e-4);

    const auto lg = p.expected.floats("logits");
    REQUIRE(lg.size() == r.logits.size());
    double max_lg = 0;
    for (int b = 0; b < B; ++b)
      for (int c = 0; c < C; ++c)
        for (int t = 0; t < T; ++t) {
          if (tb.frame_mask[size_t(b)](t) < 0.5f) continue;
          for (int v = 0; v < V; ++v) {
            const size_t k = size_t(((long(b) * C + c) * T + t) * V + v);
            max_lg = std::max(max_lg, double(std::abs(lg[k] - r.logits[k])));
          }
        }
    MESSAGE("logits max |diff| = " << max_lg);
    CHECK(max_lg <= 1e-4);

    const double loss = p.expected.floats("loss")[0];
    REQUIRE(r.loss.has_value());
    MESSAGE("loss " << *r.loss << " expected " << loss);
    CHECK(std::abs(*r.loss - loss) <= 1e-4 * std::abs(loss));

    const auto gr = p.expected.ints("greedy");
    REQUIRE(gr.size() == r.greedy.size());
    long mismatches = 0, compared = 0;
    for (int b = 0; b < B; ++b)
      for (int c = 0; c < C; ++c)
        for (int t = 0; t < T; ++t) {
          if (tb.frame_mask[size_t(b)](t) < 0.5f) continue;
          const size_t k = size_t((long(b) * C + c) * T + t);
          ++compared;
          mismatches += gr[k] != r.greedy[k];
        }
    MESSAGE("greedy: " << mismatches << " of " << compared << " tokens differ");
    CHECK(mismatches == 0);
  }
}

TEST_CASE("KV-cached decoding equals re-running the prefix, greedy and sampled, batched or alone") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  auto p = load_parity();
  DecodeOptions greedy;
  DecodeOptions samp;
  samp.sample = true;
  samp.temperature = 0.9f;
  samp.top_p = 0.8f;
  samp.seed = 42;
  std::vector<const IpuInputs*> ptrs;
  // Different lengths per IPU exercise the lockstep batch with IPUs finishing early.
  std::vector<IpuInputs> ipus = p.batch.ipus;
  for (size_t b = 0; b < ipus.size(); ++b) ipus[b].frames = 10 + 5 * int(b);
  for (const auto& in : ipus) ptrs.push_back(&in);
  for (const auto* opt : {&greedy, &samp}) {
    const auto batched = decode_batch(p.model, ptrs, *opt, {7, 8, 9});
    for (size_t b = 0; b < ipus.size(); ++b) {
      const Tokens alone = decode(p.model, ipus[b], *opt, 7 + b);
      const Tokens naive = decode_naive(p.model, ipus[b], *opt, 7 + b);
      CHECK(alone == batched[b]);
      CHECK(naive == alone);
      CHECK(alone.cols() == ipus[b].frames);
    }
  }
  // Another seed gives other draws; the same seed the same ones.
  samp.seed = 43;
  CHECK(decode(p.model, ipus[0], samp, 7) !=
        decode_batch(p.model, ptrs, DecodeOptions{true, 0.9f, 0.8f, 42}, {7, 8, 9})[0]);
}
