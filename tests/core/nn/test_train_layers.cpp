// Trainable layers: hand-computed values and finite-difference gradient checks in double precision.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <vector>

#include "core/grad_check.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/train/layers.hpp"

using namespace upperface::train;

using test::check_grad;
using test::dot;
using test::randv;

TEST_CASE("leaky_relu: slope alpha below zero / gradients by finite differences") {
  double in[3] = {-2, 0.5, 3}, out[3];
  leaky_relu_forward(out, in, 3, 0.01);
  CHECK(out[0] == doctest::Approx(-0.02));
  CHECK(out[1] == 0.5);
  Rng r(2);
  auto x = randv(20, r), R = randv(20, r);
  for (auto& v : x)
    if (std::abs(v) < 1e-3) v = 0.1;  // keep away from the kink
  std::vector<double> y(20), dx(20, 0);
  auto f = [&] {
    leaky_relu_forward(y.data(), x.data(), 20, 0.01);
    return dot(y, R);
  };
  leaky_relu_backward(dx.data(), R.data(), x.data(), 20, 0.01);
  check_grad("leaky_relu dx", x, dx, f);
}

TEST_CASE("dropout: keeps about 1-p of the units scaled by 1/(1-p) - backward uses the same mask") {
  Rng r(3);
  const size_t n = 20000;
  std::vector<float> in(n, 1.f), out(n), keep(n), din(n, 0.f), dout(n, 2.f);
  dropout_forward(out.data(), keep.data(), in.data(), n, 0.25, r);
  size_t kept = 0;
  for (size_t i = 0; i < n; ++i) {
    if (out[i] != 0.f) {
      ++kept;
      CHECK_MESSAGE(std::abs(out[i] - 4.f / 3.f) < 1e-6, "kept unit scaled by 1/(1-p)");
    }
  }
  CHECK(double(kept) / n == doctest::Approx(0.75).epsilon(0.02));
  dropout_backward(din.data(), dout.data(), keep.data(), n);
  for (size_t i = 0; i < n; i += 997) CHECK(din[i] == doctest::Approx(2.f * keep[i]));
}

TEST_CASE("dropout: unit i is dropped when the i-th rng.uniform() < p, on every kernel path") {
  // Short: whole blocks, whole registers and a tail; long: the stream jumped ahead in 16 segments
  // (on AVX-512), with a partial last one, and one of exactly 16 x 1024 units.
  for (const size_t n : {size_t(256 * 3 + 16 * 5 + 7), size_t(100003), size_t(16384)}) {
  CAPTURE(n);
  const double p = 0.1;
  std::vector<float> in(n), out(n), keep(n);
  for (size_t i = 0; i < n; ++i) in[i] = float(i % 13) - 6.f;
  const float scale = float(1.0 / (1.0 - p));
  for (auto set : {upperface::nn::KernelSet::best, upperface::nn::KernelSet::portable}) {
    CAPTURE(int(set));
    upperface::nn::limit_kernels(set);
    Rng r(11), ref(11);
    dropout_forward(out.data(), keep.data(), in.data(), n, p, r);
    upperface::nn::limit_kernels(upperface::nn::KernelSet::best);
    size_t bad = 0, dropped = 0;
    for (size_t i = 0; i < n; ++i) {
      const float k = ref.uniform() < p ? 0.f : scale;
      bad += keep[i] != k || out[i] != in[i] * k;
      dropped += k == 0.f;
    }
    CHECK(bad == 0);
    CHECK(dropped > 0);
    CHECK(r.next() == ref.next());  // one draw per unit, no more
  }
  std::vector<double> ind(in.begin(), in.end()), outd(n), keepd(n);
  Rng rd(11), ref(11);
  dropout_forward(outd.data(), keepd.data(), ind.data(), n, p, rd);
  size_t bad = 0;
  for (size_t i = 0; i < n; ++i) bad += (keepd[i] == 0) != (ref.uniform() < p);
  CHECK(bad == 0);
  }
}

TEST_CASE("softmax_cross_entropy: value by hand / gradients by finite differences / weight-0 rows skipped") {
  // logits (0, ln 3): p = (1/4, 3/4); target 1: loss = -ln(3/4)
  double l[2] = {0, std::log(3.0)}, p[2];
  int32_t t[1] = {1};
  double w[1] = {1};
  CHECK(softmax_cross_entropy_forward(p, l, t, w, 1, 2) == doctest::Approx(-std::log(0.75)));
  CHECK(p[0] == doctest::Approx(0.25));

  Rng r(4);
  const int N = 4, V = 6;
  auto logits = randv(N * V, r, 3.0);
  std::vector<int32_t> tgt = {0, 5, 2, 99};  // the last row has weight 0: its target is never read
  std::vector<double> wt = {0.2, 0.5, 0.3, 0.0}, probs(N * V), dl(N * V, 0);
  auto f = [&] {
    return softmax_cross_entropy_forward(probs.data(), logits.data(), tgt.data(), wt.data(), N, V);
  };
  f();
  softmax_cross_entropy_backward(dl.data(), probs.data(), tgt.data(), wt.data(), N, V, 1.0);
  check_grad("softmax_cross_entropy dlogits", logits, dl, f);
  for (int v = 0; v < V; ++v) CHECK(dl[3 * V + v] == 0.0);
}

TEST_CASE("lstm: one step by hand") {
  // D = H = 1, one step, zero state: c = i*g, h = o*tanh(c).
  const double x[1] = {0.5}, mask[1] = {1};
  const double w_ih[4] = {0.1, 0.2, 0.3, 0.4}, w_hh[4] = {0, 0, 0, 0}, b_ih[4] = {0.05, 0, -0.1, 0.2},
               b_hh[4] = {0, 0.1, 0, 0};
  double y[1], gates[4], c[1], h[1];
  lstm_forward(y, gates, c, h, x, mask, w_ih, w_hh, b_ih, b_hh, LstmDims{1, 1, 1, 1, false, 0});
  auto sig = [](double v) { return 1 / (1 + std::exp(-v)); };
  const double i = sig(0.1 * 0.5 + 0.05), g = std::tanh(0.3 * 0.5 - 0.1), o = sig(0.4 * 0.5 + 0.2);
  CHECK(c[0] == doctest::Approx(i * g));
  CHECK(y[0] == doctest::Approx(o * std::tanh(i * g)));
}

TEST_CASE("lstm: a padded sequence gives the outputs of the same sequence unpadded / both directions") {
  Rng r(5);
  const int T = 5, Tr = 3, D = 3, H = 4;
  auto w_ih = randv(4 * H * D, r), w_hh = randv(4 * H * H, r), b_ih = randv(4 * H, r), b_hh = randv(4 * H, r);
  auto x = randv(T * D, r);
  for (bool rev : {false, true}) {
    std::vector<double> ya(T * H), ga(T * 4 * H), ca(T * H), ha(T * H), yb(Tr * H), gb(Tr * 4 * H),
        cb(Tr * H), hb(Tr * H);
    std::vector<double> m_pad = {1, 1, 1, 0, 0}, m_cut = {1, 1, 1};
    lstm_forward(ya.data(), ga.data(), ca.data(), ha.data(), x.data(), m_pad.data(), w_ih.data(), w_hh.data(),
                 b_ih.data(), b_hh.data(), LstmDims{1, T, D, H, rev, 0});
    lstm_forward(yb.data(), gb.data(), cb.data(), hb.data(), x.data(), m_cut.data(), w_ih.data(), w_hh.data(),
                 b_ih.data(), b_hh.data(), LstmDims{1, Tr, D, H, rev, 0});
    for (int i = 0; i < Tr * H; ++i) CHECK(ya[size_t(i)] == doctest::Approx(yb[size_t(i)]).epsilon(1e-12));
    for (int i = Tr * H; i < T * H; ++i) CHECK(ya[size_t(i)] == 0.0);
  }
}

TEST_CASE("lstm: gradients by finite differences (masked batch / both directions / strided output)") {
  Rng r(6);
  const int B = 2, T = 4, D = 3, H = 2, S = 2 * H;  // y written into half of a [B,T,2H] buffer
  std::vector<double> mask = {1, 1, 1, 1, 1, 1, 0, 0};
  for (bool rev : {false, true}) {
    auto x = randv(B * T * D, r), w_ih = randv(4 * H * D, r), w_hh = randv(4 * H * H, r),
         b_ih = randv(4 * H, r), b_hh = randv(4 * H, r), R = randv(B * T * S, r);
    std::vector<double> y(B * T * S, 0), gates(B * T * 4 * H), c(B * T * H), h(B * T * H);
    const LstmDims dims{B, T, D, H, rev, S};
    auto f = [&] {
      lstm_forward(y.data() + H, gates.data(), c.data(), h.data(), x.data(), mask.data(), w_ih.data(),
                   w_hh.data(), b_ih.data(), b_hh.data(), dims);
      return dot(y, R);
    };
    f();
    std::vector<double> dx(x.size(), 0), dwi(w_ih.size(), 0), dwh(w_hh.size(), 0), dbi(4 * H, 0),
        dbh(4 * H, 0), dg(B * T * 4 * H), scratch(2 * B * H);
    lstm_backward(dx.data(), dwi.data(), dwh.data(), dbi.data(), dbh.data(), R.data() + H, gates.data(),
                  c.data(), h.data(), x.data(), mask.data(), w_ih.data(), w_hh.data(), dg.data(),
                  scratch.data(), dims);
    INFO("reverse = " << rev);
    check_grad("lstm dx", x, dx, f);
    check_grad("lstm dw_ih", w_ih, dwi, f);
    check_grad("lstm dw_hh", w_hh, dwh, f);
    check_grad("lstm db_ih", b_ih, dbi, f);
    check_grad("lstm db_hh", b_hh, dbh, f);
    for (int t = 2; t < T; ++t)
      for (int d = 0; d < D; ++d) CHECK(dx[size_t((1 * T + t) * D + d)] == 0.0);  // padding gets no gradient
  }
}


// The float LSTM runs its products through the AVX-512 GEMM when the machine has it (Eigen's
// otherwise, and always in double): both float paths must give the double results, with shapes
// that fill no register tile exactly, padding, both directions and a strided output.
TEST_CASE("lstm: float forward and backward agree with double (every kernel set / both directions)") {
  using upperface::nn::KernelSet;
  using upperface::nn::limit_kernels;
  Rng r(8);
  const int B = 3, T = 9, D = 37, H = 21, S = 2 * H, G = 4 * H;
  std::vector<double> mask(size_t(B) * T, 1.0);
  for (int t = 6; t < T; ++t) mask[size_t(1) * T + t] = 0;  // sequence 1 has 6 real steps
  for (int t = 2; t < T; ++t) mask[size_t(2) * T + t] = 0;  // sequence 2 has 2
  const auto x = randv(size_t(B) * T * D, r), w_ih = randv(size_t(G) * D, r, 0.3),
             w_hh = randv(size_t(G) * H, r, 0.3), b_ih = randv(G, r), b_hh = randv(G, r),
             dy = randv(size_t(B) * T * S, r);
  struct Out {
    std::vector<double> y, dx, dwi, dwh, dbi, dbh;
  };
  auto run = [&](auto zero) {
    using F = decltype(zero);
    auto cv = [](const std::vector<double>& v) { return std::vector<F>(v.begin(), v.end()); };
    const auto xf = cv(x), wif = cv(w_ih), whf = cv(w_hh), bif = cv(b_ih), bhf = cv(b_hh), dyf = cv(dy),
               mf = cv(mask);
    std::vector<F> y(size_t(B) * T * S, 0), dx(xf.size(), 0), dwi(wif.size(), 0), dwh(whf.size(), 0),
        dbi(G, 0), dbh(G, 0);
    for (bool rev : {false, true}) {
      std::vector<F> gates(size_t(B) * T * G), c(size_t(B) * T * H), h(c.size()), dg(gates.size()),
          scratch(size_t(2) * B * H);
      const LstmDims dims{B, T, D, H, rev, S};
      F* yd = y.data() + (rev ? H : 0);
      lstm_forward(yd, gates.data(), c.data(), h.data(), xf.data(), mf.data(), wif.data(), whf.data(),
                   bif.data(), bhf.data(), dims);
      lstm_backward(dx.data(), dwi.data(), dwh.data(), dbi.data(), dbh.data(), dyf.data() + (rev ? H : 0),
                    gates.data(), c.data(), h.data(), xf.data(), mf.data(), wif.data(), whf.data(), dg.data(),
                    scratch.data(), dims);
    }
    auto cd = [](const std::vector<F>& v) { return std::vector<double>(v.begin(), v.end()); };
    return Out{cd(y), cd(dx), cd(dwi), cd(dwh), cd(dbi), cd(dbh)};
  };
  const Out ref = run(0.0);
  auto close = [](const char* what, const std::vector<double>& got, const std::vector<double>& want) {
    double scale = 1, worst = 0;
    for (double v : want) scale = std::max(scale, std::abs(v));
    for (size_t i = 0; i < want.size(); ++i) worst = std::max(worst, std::abs(got[i] - want[i]) / scale);
    INFO(what << ": worst scaled |float - double| " << worst);
    CHECK(worst < 1e-5);
  };
  for (KernelSet k : {KernelSet::best, KernelSet::avx2, KernelSet::portable}) {
    limit_kernels(k);
    INFO("kernel set " << int(k) << (upperface::nn::kernels_use_avx512() ? " (AVX-512 GEMM)" : " (Eigen)"));
    const Out f = run(0.f);
    close("y", f.y, ref.y);
    close("dx", f.dx, ref.dx);
    close("dw_ih", f.dwi, ref.dwi);
    close("dw_hh", f.dwh, ref.dwh);
    close("db_ih", f.dbi, ref.dbi);
    close("db_hh", f.dbh, ref.dbh);
  }
  limit_kernels(KernelSet::best);
}
TEST_CASE("expand_words: frames take their word's encoding - gradients add back per word") {
  Batch bt;
  bt.resize(1, 3, 1, 0, 6);
  bt.word_pos = {0.f, 2.f, 2.5f};
  bt.word_mask = {1, 1, 1};
  for (int t = 0; t < 5; ++t) bt.frame_mask[size_t(t)] = 1;
  std::vector<int32_t> wo(6);
  word_of_frames(wo.data(), bt);
  CHECK(wo == std::vector<int32_t>{0, 0, 1, 2, 2, -1});  // word 2 starts at 2.5: frame 3 onwards

  Rng r(7);
  const int K = 2;
  auto enc = randv(3 * K, r), R = randv(6 * K, r);
  std::vector<double> out(6 * K), denc(3 * K, 0);
  auto f = [&] {
    expand_words_forward(out.data(), enc.data(), wo.data(), 1, 3, 6, K);
    return dot(out, R);
  };
  f();
  expand_words_backward(denc.data(), R.data(), wo.data(), 1, 3, 6, K);
  check_grad("expand denc", enc, denc, f);
  CHECK(out[5 * K] == 0.0);
}

TEST_CASE("lstm_cell_forward and tanh_forward: libm's values to 1e-6, saturating without NaN (every kernel set)") {
  using upperface::nn::KernelSet;
  using upperface::nn::limit_kernels;
  const int H = 37;  // two full vectors and a tail
  std::vector<float> pre(size_t(4) * H), cprev(H);
  for (int j = 0; j < 4 * H; ++j) pre[size_t(j)] = -30.f + 60.f * float(j) / float(4 * H - 1);
  pre[0] = -1e4f, pre[1] = 1e4f, pre[size_t(2 * H)] = -1e4f, pre[size_t(2 * H + 1)] = 1e4f;  // saturation
  for (int j = 0; j < H; ++j) cprev[size_t(j)] = -3.f + 6.f * float(j) / float(H - 1);
  auto sig = [](double x) { return 1 / (1 + std::exp(-x)); };
  for (KernelSet k : {KernelSet::best, KernelSet::portable}) {
    limit_kernels(k);
    INFO("kernel set " << int(k));
    std::vector<float> g = pre, c(H), h(H), t(size_t(4) * H);
    upperface::nn::lstm_cell_forward(g.data(), c.data(), h.data(), cprev.data(), H);
    upperface::nn::tanh_forward(t.data(), pre.data(), 4 * H);
    double worst = 0;
    for (int j = 0; j < H; ++j) {
      const double i = sig(pre[size_t(j)]), f = sig(pre[size_t(H + j)]), gg = std::tanh(double(pre[size_t(2 * H + j)])),
                   o = sig(pre[size_t(3 * H + j)]), cc = f * cprev[size_t(j)] + i * gg;
      for (double e : {g[size_t(j)] - i, g[size_t(H + j)] - f, g[size_t(2 * H + j)] - gg, g[size_t(3 * H + j)] - o,
                       c[size_t(j)] - cc, h[size_t(j)] - o * std::tanh(cc)})
        worst = std::max(worst, std::isfinite(e) ? std::abs(e) : 1e9);
    }
    for (int j = 0; j < 4 * H; ++j) {
      const double e = t[size_t(j)] - std::tanh(double(pre[size_t(j)]));
      worst = std::max(worst, std::isfinite(e) ? std::abs(e) : 1e9);
    }
    CHECK(worst < 1e-6);
    CHECK(g[0] < 1e-30f);
    CHECK(g[1] == 1.f);
    CHECK(t[0] == -1.f);
    CHECK(t[1] == 1.f);
  }
  limit_kernels(KernelSet::best);
}

TEST_CASE("lstm_cell_backward: the chain rule through one cell step in double, to 1e-5 (every kernel set)") {
  using upperface::nn::KernelSet;
  using upperface::nn::limit_kernels;
  const int H = 37;  // two full vectors and a tail
  Rng r(21);
  std::vector<float> g(size_t(4) * H), c(H), cprev(H), dy(H), dhn(H), dcn0(H);
  for (int j = 0; j < 4 * H; ++j) g[size_t(j)] = j >= 2 * H && j < 3 * H ? float(2 * r.uniform() - 1) : float(r.uniform());
  for (int j = 0; j < H; ++j) {
    c[size_t(j)] = float(6 * r.uniform() - 3), cprev[size_t(j)] = float(4 * r.uniform() - 2);
    dy[size_t(j)] = float(2 * r.uniform() - 1), dhn[size_t(j)] = float(2 * r.uniform() - 1);
    dcn0[size_t(j)] = float(2 * r.uniform() - 1);
  }
  for (KernelSet k : {KernelSet::best, KernelSet::portable}) {
    limit_kernels(k);
    INFO("kernel set " << int(k));
    for (const bool first : {false, true}) {  // first: the zero state before the step
      std::vector<float> dg(size_t(4) * H), dcn = dcn0;
      upperface::nn::lstm_cell_backward(dg.data(), dcn.data(), g.data(), c.data(), first ? nullptr : cprev.data(),
                                        dy.data(), dhn.data(), H);
      double worst = 0;
      for (int j = 0; j < H; ++j) {
        const double i = g[size_t(j)], f = g[size_t(H + j)], gg = g[size_t(2 * H + j)], o = g[size_t(3 * H + j)];
        const double tc = std::tanh(double(c[size_t(j)])), dh = double(dy[size_t(j)]) + dhn[size_t(j)];
        const double dc = dcn0[size_t(j)] + dh * o * (1 - tc * tc), cp = first ? 0.0 : cprev[size_t(j)];
        for (double e : {dg[size_t(j)] - dc * gg * i * (1 - i), dg[size_t(H + j)] - dc * cp * f * (1 - f),
                         dg[size_t(2 * H + j)] - dc * i * (1 - gg * gg), dg[size_t(3 * H + j)] - dh * tc * o * (1 - o),
                         dcn[size_t(j)] - dc * f})
          worst = std::max(worst, std::isfinite(e) ? std::abs(e) : 1e9);
      }
      CHECK(worst < 1e-5);
    }
  }
  limit_kernels(KernelSet::best);
}
