// The LSTM baseline on a tiny config: finite-difference check of every tensor, checkpoint round
// trip, ablations, and clear errors for bad checkpoints and batches.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/train/lstm_model.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
LstmConfig tiny_config() {
  LstmConfig c;
  c.enc_units = {3, 2};
  c.dec_units = {3, 2};
  c.bins = 5;
  c.f0_frames_per_word = 4;
  c.text_dim = 3;
  c.dropout = 0.3;
  return c;
}

// Two IPUs of different lengths (3 words / 7 frames and 2 words / 4 frames).
Batch tiny_batch(int bins, int L, int E) {
  Batch b;
  b.resize(2, 3, L, E, 7);
  Rng r(11);
  const int nw[2] = {3, 2}, nt[2] = {7, 4};
  for (int i = 0; i < 2; ++i) {
    for (int w = 0; w < nw[i]; ++w) {
      const size_t bw = size_t(i) * 3 + w;
      b.word_mask[bw] = 1;
      b.word_pos[bw] = float(w * 2);
      const int len = 1 + int(r.below(size_t(L)));
      for (int k = 0; k < len; ++k) b.f0[bw * L + k] = float(r.uniform()), b.f0_mask[bw * L + k] = 1;
      for (int e = 0; e < E; ++e) b.text[bw * E + e] = r.normal();
    }
    for (int t = 0; t < nt[i]; ++t) {
      b.frame_mask[size_t(i) * 7 + t] = 1;
      for (int c = 0; c < 9; ++c) b.targets[(size_t(i) * 9 + c) * 7 + t] = int32_t(r.below(size_t(bins)));
    }
  }
  return b;
}
}  // namespace

TEST_CASE("lstm model: every tensor's gradient matches finite differences (tiny config / dropout on)") {
  LstmModel m(tiny_config(), 3);
  Batch b = tiny_batch(5, 4, 3);
  m.zero_grads();
  Rng r0(99);
  const double loss = m.forward_backward(b, true, r0);
  CHECK(std::isfinite(loss));
  const std::vector<float> g = m.grads();
  // Same dropout masks for every evaluation: the same RNG seed.
  auto f = [&] {
    Rng r(99);
    auto keep = m.grads();
    double l = m.forward_backward(b, true, r);
    m.grads() = keep;
    return l;
  };
  const double eps = 2e-3;  // small enough not to cross many LeakyReLU kinks, large for float noise
  int checked = 0, bad = 0;
  for (const auto& v : m.views()) {
    // Up to 6 entries of each tensor, spread over it.
    const size_t n = v.numel(), stride = std::max<size_t>(1, n / 6);
    for (size_t i = 0; i < n; i += stride) {
      float& p = m.params()[v.offset + i];
      const float keep = p;
      p = keep + float(eps);
      const double fp = f();
      p = keep - float(eps);
      const double fm = f();
      p = keep;
      const double num = (fp - fm) / (2 * eps);
      const double ana = g[v.offset + i];
      ++checked;
      if (std::abs(num - ana) > 2e-4 + 2e-2 * std::abs(ana)) {
        ++bad;
        MESSAGE(v.name << "[" << i << "]: analytic " << ana << " numeric " << num);
      }
    }
  }
  CHECK(checked > 200);
  CHECK(bad == 0);
}

TEST_CASE("lstm model: eval loss ignores padding / and logits agree with the loss") {
  LstmModel m(tiny_config(), 4);
  Batch b = tiny_batch(5, 4, 3);
  Rng r(1);
  const double l2 = m.forward_backward(b, false, r);
  // Mean over both IPUs = weighted mean of each IPU's own mean (weights = real frames).
  Batch b0 = b.slice(0, 1), b1 = b.slice(1, 2);
  CHECK(b1.T == 4);
  const double l0 = m.forward_backward(b0, false, r), l1 = m.forward_backward(b1, false, r);
  CHECK(l2 == doctest::Approx((7 * l0 + 4 * l1) / 11).epsilon(1e-5));
  // Cross-entropy recomputed from the logits.
  auto lg = m.logits(b);
  double sum = 0;
  int n = 0;
  for (int i = 0; i < 2; ++i)
    for (int c = 0; c < 9; ++c)
      for (int t = 0; t < b.frames(i); ++t) {
        const float* l = lg.data() + ((size_t(i) * 9 + c) * 7 + t) * 5;
        double mx = l[0], s = 0;
        for (int v = 1; v < 5; ++v) mx = std::max(mx, double(l[v]));
        for (int v = 0; v < 5; ++v) s += std::exp(l[v] - mx);
        sum += std::log(s) + mx - l[b.targets[(size_t(i) * 9 + c) * 7 + t]];
        ++n;
      }
  CHECK(l2 == doctest::Approx(sum / n).epsilon(1e-5));
}

TEST_CASE("lstm model: ablations remove the input's influence") {
  Batch b = tiny_batch(5, 4, 3), b2 = b;
  for (auto& x : b2.f0) x = 1.0f - x;  // change only the speech input
  auto cfg = tiny_config();
  cfg.ablate_speech = true;
  LstmModel ms(cfg, 5);
  CHECK(ms.logits(b) == ms.logits(b2));
  LstmModel mfull(tiny_config(), 5);
  CHECK(mfull.logits(b) != mfull.logits(b2));
  Batch b3 = b;
  for (auto& x : b3.text) x += 1.0f;
  cfg = tiny_config();
  cfg.ablate_text = true;
  LstmModel mt(cfg, 5);
  CHECK(mt.logits(b) == mt.logits(b3));
}

TEST_CASE("lstm checkpoint: round trip / tensor names / and clear errors") {
  auto dir = test::scratch("lstm_ckpt");
  LstmModel m(tiny_config(), 6);
  m.save(dir / "m.safetensors");
  auto back = LstmModel::load(dir / "m.safetensors");
  CHECK(back->params() == m.params());
  CHECK(back->config() == m.config());
  CHECK(back->config()["format"] == "upperface-lstm");
  CHECK(m.view("encoder.lstm.0.weight_ih_l0").shape == std::vector<int64_t>{12, 2 * 4 + 3});
  CHECK(m.view("encoder.lstm.1.weight_hh_l0_reverse").shape == std::vector<int64_t>{8, 2});
  CHECK(m.view("decoders.0.lstm.0.weight_ih_l0").shape == std::vector<int64_t>{12, 4});
  CHECK(m.view("decoders.8.head.weight").shape == std::vector<int64_t>{5, 4});

  // A checkpoint whose config says other shapes than its tensors.
  auto cfg2 = tiny_config();
  cfg2.enc_units = {3, 3};
  LstmModel other(cfg2, 1);
  auto p = dir / "m.safetensors";
  CHECK_THROWS_WITH_AS(m.load_params(dir / "nope.safetensors"), doctest::Contains("nope.safetensors"),
                       FileError);
  other.save(dir / "o.safetensors");
  CHECK_THROWS_WITH_AS(m.load_params(dir / "o.safetensors"), doctest::Contains("got [12,6], expected [8,6]"),
                       FileError);
  // Truncated file.
  {
    std::ifstream in(p, std::ios::binary);
    std::string all((std::istreambuf_iterator<char>(in)), {});
    std::ofstream out(dir / "t.safetensors", std::ios::binary);
    out.write(all.data(), long(all.size() / 2));
  }
  CHECK_THROWS_WITH_AS(LstmModel::load(dir / "t.safetensors"), doctest::Contains("t.safetensors"), FileError);
  // Empty file.
  { std::ofstream(dir / "e.safetensors"); }
  CHECK_THROWS_WITH_AS(LstmModel::load(dir / "e.safetensors"), doctest::Contains("0 bytes"), FileError);
}

TEST_CASE("lstm model: a batch of the wrong shape or with out-of-range targets is refused") {
  LstmModel m(tiny_config(), 7);
  Rng r(1);
  Batch b = tiny_batch(5, 5, 3);  // L = 5, model expects 4
  CHECK_THROWS_WITH_AS(m.forward_backward(b, false, r), doctest::Contains("F0 frames per word"), Error);
  Batch c = tiny_batch(5, 4, 3);
  c.targets[0] = 5;
  CHECK_THROWS_WITH_AS(m.forward_backward(c, false, r), doctest::Contains("outside 0..4"), Error);
}
