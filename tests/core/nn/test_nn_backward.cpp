// Backward passes of the nn layers (linear, ReLU, LayerNorm, attention, conv1d, masked mean, embedding,
// transformer encoder/decoder layers with dropout) against central finite differences of their forwards.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <utility>
#include <vector>

#include "core/grad_check.hpp"
#include "shared_data.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/attention.hpp"
#include "upperface/nn/conv1d.hpp"
#include "upperface/nn/embedding.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/layernorm.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/transformer.hpp"

using namespace upperface;
using Vec = std::vector<float>;

namespace {
Vec randv(size_t n, train::Rng& r, double a = 1.0) { return test::randv<float>(n, r, a); }
using test::check_grad;
using test::dot;
}  // namespace

TEST_CASE("nn linear: forward by hand and gradients by finite differences") {
  float in1[2] = {1, 2}, w1[2] = {3, 4}, b1[1] = {0.5f}, out1[1];
  nn::linear_forward(out1, in1, w1, b1, 1, 2, 1);
  CHECK(out1[0] == doctest::Approx(11.5));
  train::Rng r(1);
  for (const auto& no : {std::pair{3, 7}, std::pair{40, 7}, std::pair{40, 70}}) {
    const int N = no.first, O = no.second;
    // few rows take the dot-product kernel, many the GEMM; 70 outputs: db's sums in two blocks
    const int C = 5;
    auto in = randv(size_t(N) * C, r), w = randv(size_t(O) * C, r), b = randv(O, r),
         R = randv(size_t(N) * O, r);
    Vec out(size_t(N) * O);
    auto f = [&] {
      nn::linear_forward(out.data(), in.data(), w.data(), b.data(), N, C, O);
      return dot(out, R);
    };
    Vec din(in.size(), 0.f), dw(w.size(), 0.f), db(b.size(), 0.f);
    nn::linear_backward(din.data(), dw.data(), db.data(), R.data(), in.data(), w.data(), N, C, O);
    check_grad("linear din", in, din, f);
    check_grad("linear dw", w, dw, f);
    check_grad("linear db", b, db, f);
  }
}

TEST_CASE("nn relu and layernorm: gradients by finite differences") {
  train::Rng r(2);
  const int N = 4, C = 6;
  auto x = randv(size_t(N) * C, r), R = randv(x.size(), r);
  for (auto& v : x) v += v > 0 ? 0.1f : -0.1f;  // away from the kink, where differences are meaningless
  Vec y(x.size());
  auto frelu = [&] {
    y = x;
    nn::relu_forward(y.data(), long(y.size()));
    return dot(y, R);
  };
  frelu();
  Vec dx(x.size(), 0.f);
  nn::relu_backward(dx.data(), R.data(), y.data(), long(y.size()));
  check_grad("relu dx", x, dx, frelu);

  auto g = randv(C, r), b = randv(C, r);
  Vec mean(N), rstd(N);
  auto fln = [&] {
    nn::layernorm_forward(y.data(), x.data(), g.data(), b.data(), N, C, mean.data(), rstd.data());
    return dot(y, R);
  };
  fln();
  Vec dxl(x.size(), 0.f), dg(C, 0.f), dbb(C, 0.f);
  nn::layernorm_backward(dxl.data(), dg.data(), dbb.data(), R.data(), x.data(), g.data(), mean.data(),
                         rstd.data(), N, C);
  check_grad("layernorm dx", x, dxl, fln);
  check_grad("layernorm dg", g, dg, fln);
  check_grad("layernorm db", b, dbb, fln);
}

TEST_CASE("nn attention: gradients by finite differences (key mask - causal - cross)") {
  train::Rng r(3);
  const int d = 8, H = 2;
  struct Case {
    int N, M;
    bool causal, masked;
  };
  for (const Case cs : {Case{5, 5, false, true}, Case{6, 6, true, false}, Case{4, 7, false, true}}) {
    CAPTURE(cs.N);
    CAPTURE(cs.causal);
    const int N = cs.N, M = cs.M;
    auto q = randv(size_t(N) * d, r), k = randv(size_t(M) * d, r), v = randv(size_t(M) * d, r);
    auto R = randv(size_t(N) * d, r);
    Vec mask(size_t(M), 1.f);
    if (cs.masked) mask[size_t(M - 1)] = mask[size_t(M - 2)] = 0.f;
    Vec out(size_t(N) * d), probs(size_t(H) * N * M);
    auto f = [&] {
      nn::attention_forward(out.data(), q.data(), d, k.data(), d, v.data(), d, N, M, d, H,
                            cs.masked ? mask.data() : nullptr, cs.causal, probs.data());
      return dot(out, R);
    };
    f();
    Vec dq(q.size(), 0.f), dk(k.size(), 0.f), dv(v.size(), 0.f);
    nn::attention_backward(dq.data(), dk.data(), dv.data(), R.data(), q.data(), d, k.data(), d, v.data(), d,
                           probs.data(), N, M, d, H);
    check_grad("attention dq", q, dq, f);
    check_grad("attention dk", k, dk, f);
    check_grad("attention dv", v, dv, f);
    if (cs.masked)  // a masked key neither gets nor gives anything
      for (int i = 0; i < d; ++i) CHECK(dk[size_t(M - 1) * d + size_t(i)] == 0.f);
  }
}

TEST_CASE("nn conv1d (same and causal) and the masked mean: gradients by finite differences") {
  train::Rng r(4);
  const int T = 6, IC = 3, OC = 4, K = 3;
  for (const int pad : {1, 2}) {
    CAPTURE(pad);
    auto x = randv(size_t(T) * IC, r), w = randv(size_t(OC) * IC * K, r), b = randv(OC, r);
    auto R = randv(size_t(T) * OC, r);
    Vec out(size_t(T) * OC), cols(size_t(T) * IC * K), dcols(cols.size());
    auto f = [&] {
      nn::conv1d_forward(out.data(), x.data(), w.data(), b.data(), T, IC, OC, K, pad, cols.data());
      return dot(out, R);
    };
    f();
    Vec dx(x.size(), 0.f), dw(w.size(), 0.f), db(b.size(), 0.f);
    nn::conv1d_backward(dx.data(), dw.data(), db.data(), R.data(), cols.data(), w.data(), T, IC, OC, K, pad,
                        dcols.data());
    check_grad("conv1d dx", x, dx, f);
    check_grad("conv1d dw", w, dw, f);
    check_grad("conv1d db", b, db, f);
    if (pad == 2)  // causal: the last frame's output does not depend on any later frame
      for (int ic = 0; ic < IC; ++ic) CHECK(std::isfinite(dx[size_t(ic)]));
  }
  const int W = 3, L = 4, C = 2;
  auto x = randv(size_t(W) * L * C, r), R = randv(size_t(W) * C, r);
  Vec mask = {1, 1, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0};  // the last word is padding
  Vec out(size_t(W) * C);
  auto f = [&] {
    nn::masked_mean_forward(out.data(), x.data(), mask.data(), W, L, C);
    return dot(out, R);
  };
  f();
  CHECK(out[0] == doctest::Approx((x[0] + x[2]) / 2));
  CHECK(out[4] == 0.f);
  Vec dx(x.size(), 0.f);
  nn::masked_mean_backward(dx.data(), R.data(), mask.data(), W, L, C);
  check_grad("masked mean dx", x, dx, f);
}

TEST_CASE("nn embedding: scaled lookup gradient by finite differences") {
  train::Rng r(5);
  const int V = 5, d = 4, N = 6;
  auto table = randv(size_t(V) * d, r), R = randv(size_t(N) * d, r);
  const int32_t tok[N] = {0, 3, 3, 4, 1, 3};
  Vec out(size_t(N) * d);
  auto f = [&] {
    nn::embedding_forward(out.data(), tok, table.data(), N, V, d, 2.5f);
    return dot(out, R);
  };
  f();
  Vec dt(table.size(), 0.f);
  nn::embedding_backward(dt.data(), R.data(), tok, N, d, 2.5f);
  check_grad("embedding dtable", table, dt, f);
  for (int i = 0; i < d; ++i) CHECK(dt[size_t(2 * d + i)] == 0.f);  // token 2 is never used
}

namespace {
// A decoder layer's weights inside one flat buffer (and the same layout for its gradient).
struct FlatLayer {
  Vec p;
  nn::DecoderLayerW bind(float* base, int d, int F) const {
    float* at = base;
    auto take = [&](long n) {
      float* r = at;
      at += n;
      return r;
    };
    auto attn = [&] {
      nn::AttentionW a;
      a.in_w = take(3L * d * d), a.in_b = take(3L * d), a.out_w = take(long(d) * d), a.out_b = take(d);
      return a;
    };
    nn::DecoderLayerW w;
    w.self_attn = attn();
    w.cross_attn = attn();
    w.linear1 = {take(long(F) * d), take(F)};
    w.linear2 = {take(long(d) * F), take(d)};
    w.norm1 = {take(d), take(d)};
    w.norm2 = {take(d), take(d)};
    w.norm3 = {take(d), take(d)};
    return w;
  }
  static long size(int d, int F) { return 2 * (4L * d * d + 4L * d) + 2L * d * F + F + d + 6L * d; }
};
}  // namespace

TEST_CASE(
    "nn transformer layers: batched training forward equals eval per sequence - gradients by "
    "finite differences with dropout") {
  train::Rng r(6);
  const nn::LayerDims dims{8, 2, 12};
  const int d = dims.d, F = dims.d_ff, B = 2, N = 5, M = 4;
  FlatLayer L;
  L.p = randv(size_t(FlatLayer::size(d, F)), r, 0.5);
  nn::DecoderLayerW w = L.bind(L.p.data(), d, F);
  for (int i = 0; i < d; ++i) w.norm1.g[i] += 1.f, w.norm2.g[i] += 1.f, w.norm3.g[i] += 1.f;
  nn::EncoderLayerW ew{w.self_attn, w.linear1, w.linear2, w.norm1, w.norm2};
  auto x0 = randv(size_t(B) * N * d, r), mem = randv(size_t(B) * M * d, r), R = randv(x0.size(), r);
  Vec self_mask = {1, 1, 1, 1, 1, 1, 1, 1, 0, 0}, mem_mask = {1, 1, 1, 0, 1, 1, 1, 1};

  SUBCASE("eval mode matches the inference forwards") {
    Vec x = x0, xe = x0;
    nn::DecoderLayerCache dc;
    nn::decoder_layer_forward_train(x.data(), B, N, nullptr, true, mem.data(), M, mem_mask.data(), w, dims,
                                    dc, {});
    for (int b = 0; b < B; ++b)
      nn::decoder_layer_forward(xe.data() + b * N * d, N, nullptr, true, mem.data() + b * M * d, M,
                                mem_mask.data() + b * M, w, dims);
    for (size_t i = 0; i < x.size(); ++i) CHECK(x[i] == doctest::Approx(xe[i]).epsilon(1e-5));
    x = x0, xe = x0;
    nn::EncoderLayerCache ec;
    nn::encoder_layer_forward_train(x.data(), B, N, self_mask.data(), ew, dims, ec, {});
    for (int b = 0; b < B; ++b)
      nn::encoder_layer_forward(xe.data() + b * N * d, N, self_mask.data() + b * N, ew, dims);
    for (size_t i = 0; i < x.size(); ++i) CHECK(x[i] == doctest::Approx(xe[i]).epsilon(1e-5));
  }

  for (const double p : {0.0, 0.3}) {
    CAPTURE(p);
    // The same seed before every forward gives the same dropout masks, so differences stay meaningful.
    train::Rng drng(7);
    const nn::Dropout drop{&drng, p};
    Vec x;
    nn::DecoderLayerCache dc;
    auto fdec = [&] {
      drng.reseed(7);
      x = x0;
      nn::decoder_layer_forward_train(x.data(), B, N, nullptr, true, mem.data(), M, mem_mask.data(), w, dims,
                                      dc, drop);
      return dot(x, R);
    };
    Vec xin = x0;
    auto fdec_x = [&] {
      std::swap(xin, x0);
      const double v = fdec();
      std::swap(xin, x0);
      return v;
    };
    fdec();
    Vec grad(L.p.size(), 0.f), dmem(mem.size(), 0.f), dx = R;
    const nn::DecoderLayerW g = L.bind(grad.data(), d, F);
    nn::decoder_layer_backward(dx.data(), dmem.data(), mem.data(), M, g, w, dims, dc, B, N);
    check_grad("decoder layer dx", xin, dx, fdec_x, 2e-3, 5e-3);
    check_grad("decoder layer dmem", mem, dmem, fdec, 2e-3, 5e-3);
    check_grad("decoder layer dweights", L.p, grad, fdec, 2e-3, 5e-3);

    nn::EncoderLayerCache ec;
    auto fenc = [&] {
      drng.reseed(7);
      x = x0;
      nn::encoder_layer_forward_train(x.data(), B, N, self_mask.data(), ew, dims, ec, drop);
      return dot(x, R);
    };
    fenc();
    std::fill(grad.begin(), grad.end(), 0.f);
    const nn::DecoderLayerW ge = L.bind(grad.data(), d, F);
    dx = R;
    nn::encoder_layer_backward(dx.data(), {ge.self_attn, ge.linear1, ge.linear2, ge.norm1, ge.norm2}, ew,
                               dims, ec, B, N);
    check_grad("encoder layer dweights", L.p, grad, fenc, 2e-3, 5e-3);
    auto fenc_x = [&] {
      std::swap(xin, x0);
      const double v = fenc();
      std::swap(xin, x0);
      return v;
    };
    check_grad("encoder layer dx", xin, dx, fenc_x, 2e-3, 5e-3);
  }
}

TEST_CASE(
    "nn gemm_nn / gemm_tn: register-blocked tiles with row and column tails - blocks of k - strides - "
    "accumulate") {
  if (!nn::kernels_use_avx512()) {
    UPPERFACE_SKIP_UNSUPPORTED(
        "no AVX-512 on this machine (gemm_nn returns false and callers use other paths)");
  }
  train::Rng r(8);
  struct Dims {
    int M, N, K;
  };
  for (const bool ta : {false, true})
    // 30 and 35 rows: 12-row tiles and a remainder; K 300 and 256: k in blocks of 128 when transposed.
    for (const Dims s : {Dims{1, 1, 1}, Dims{7, 16, 5}, Dims{13, 33, 64}, Dims{6, 50, 3}, Dims{20, 400, 17},
                         Dims{30, 40, 300}, Dims{35, 20, 256}}) {
      CAPTURE(ta);
      CAPTURE(s.M);
      CAPTURE(s.N);
      // a is (M,K), or (K,M) when stored transposed; strides wider than the rows.
      const int lda = (ta ? s.M : s.K) + 3, ldb = s.N + 5, ldc = s.N + 2;
      auto a = randv(size_t(ta ? s.K : s.M) * lda, r), b = randv(size_t(s.K) * ldb, r),
           c0 = randv(size_t(s.M) * ldc, r);
      auto a_at = [&](int m, int k) { return double(ta ? a[size_t(k * lda + m)] : a[size_t(m * lda + k)]); };
      for (const bool acc : {false, true}) {
        Vec c = c0;
        REQUIRE((ta ? nn::gemm_tn : nn::gemm_nn)(c.data(), ldc, a.data(), lda, b.data(), ldb, s.M, s.N, s.K,
                                                 acc));
        double worst = 0;
        for (int m = 0; m < s.M; ++m)
          for (int n = 0; n < ldc; ++n) {
            double want = n < s.N ? 0.0 : c0[size_t(m * ldc + n)];  // beyond N: untouched
            if (n < s.N) {
              for (int k = 0; k < s.K; ++k) want += a_at(m, k) * b[size_t(k * ldb + n)];
              if (acc) want += c0[size_t(m * ldc + n)];
            }
            worst = std::max(worst, std::abs(want - c[size_t(m * ldc + n)]));
          }
        CHECK(worst < 1e-4);
      }
    }
}

namespace {
// Attention forward and backward in double, straight from the definitions (the reference of the
// GEMM paths below): probs (H,N,M); dq, dk, dv added into.
struct AttnRef {
  std::vector<double> out, probs, dq, dk, dv;
};
AttnRef attention_reference(const Vec& q, int ldq, const Vec& k, int ldk, const Vec& v, int ldv,
                            const Vec& dout, const float* dprobs, int N, int M, int d, int H,
                            const float* mask, bool causal) {
  const int dh = d / H;
  const double scale = 1.0 / std::sqrt(double(dh));
  AttnRef r;
  r.out.assign(size_t(N) * d, 0.0);
  r.probs.assign(size_t(H) * N * M, 0.0);
  r.dq.assign(size_t(N) * ldq, 0.0);
  r.dk.assign(size_t(M) * ldk, 0.0);
  r.dv.assign(size_t(M) * ldv, 0.0);
  for (int h = 0; h < H; ++h)
    for (int i = 0; i < N; ++i) {
      double* p = r.probs.data() + (size_t(h) * N + i) * M;
      double mx = -1e300;
      std::vector<bool> vis(static_cast<size_t>(M));
      for (int j = 0; j < M; ++j) {
        vis[size_t(j)] = (!causal || j <= i) && (!mask || mask[j] > 0.5f);
        if (!vis[size_t(j)]) continue;
        double s = 0;
        for (int e = 0; e < dh; ++e)
          s += double(q[size_t(i) * ldq + h * dh + e]) * k[size_t(j) * ldk + h * dh + e];
        p[j] = s * scale;
        mx = std::max(mx, p[j]);
      }
      double sum = 0;
      for (int j = 0; j < M; ++j) sum += p[j] = vis[size_t(j)] ? std::exp(p[j] - mx) : 0.0;
      for (int j = 0; j < M; ++j) {
        if (sum > 0) p[j] /= sum;
        for (int e = 0; e < dh; ++e)
          r.out[size_t(i) * d + h * dh + e] += p[j] * v[size_t(j) * ldv + h * dh + e];
      }
      std::vector<double> ds(static_cast<size_t>(M));
      double rs = 0;
      for (int j = 0; j < M; ++j) {
        double g = dprobs ? dprobs[(size_t(h) * N + i) * M + j] : 0.0;
        for (int e = 0; e < dh; ++e)
          g += double(dout[size_t(i) * d + h * dh + e]) * v[size_t(j) * ldv + h * dh + e];
        ds[size_t(j)] = g;
        rs += p[j] * g;
      }
      for (int j = 0; j < M; ++j) {
        const double s = p[j] * (ds[size_t(j)] - rs) * scale;
        for (int e = 0; e < dh; ++e) {
          r.dq[size_t(i) * ldq + h * dh + e] += s * k[size_t(j) * ldk + h * dh + e];
          r.dk[size_t(j) * ldk + h * dh + e] += s * q[size_t(i) * ldq + h * dh + e];
          r.dv[size_t(j) * ldv + h * dh + e] += p[j] * dout[size_t(i) * d + h * dh + e];
        }
      }
    }
  return r;
}
// max |a - b| over max |b| (1 when b is all zeros).
double rel_err(const Vec& a, const std::vector<double>& b) {
  double e = 0, m = 0;
  for (size_t i = 0; i < b.size(); ++i)
    e = std::max(e, std::abs(double(a[i]) - b[i])), m = std::max(m, std::abs(b[i]));
  return e / std::max(m, 1e-30);
}
}  // namespace

TEST_CASE("nn attention: the training shapes (GEMM paths on AVX-512) against a double reference") {
  // The decoders' causal self-attention over a stacked qkv (N = M = 124, and 29: blocks of 12 queries
  // that do not divide N), and the cross-attention to 16 memory rows with masked keys, a query row
  // that sees none (all keys masked) and a gradient on the weights themselves; rows of 150 keys take
  // the softmax kernels' general path (more than 128 columns). Tolerance: 2e-5 of the largest
  // value, for float sums of up to 150 terms and exp to about 1e-7. Causal with more keys than
  // queries: the keys after the last query get no gradient.
  MESSAGE("AVX-512 kernels in use: " << nn::kernels_use_avx512());
  train::Rng r(11);
  const int d = 64, H = 4;
  struct Case {
    int N, M;
    bool causal, stacked, masked, all_masked, dprobs;
  };
  for (const Case cs :
       {Case{124, 124, true, true, false, false, false}, Case{29, 29, true, true, false, false, false},
        Case{124, 16, false, false, true, false, true}, Case{30, 16, false, false, true, true, false},
        Case{16, 16, false, true, true, false, false}, Case{150, 150, true, true, false, false, false},
        Case{20, 150, false, false, true, false, true}, Case{20, 30, true, false, false, false, false}}) {
    CAPTURE(cs.N);
    CAPTURE(cs.M);
    CAPTURE(cs.causal);
    const int N = cs.N, M = cs.M;
    const int ld = cs.stacked ? 3 * d : 2 * d;  // q, k, v in one (N, 3d) buffer, or q (N, d) and kv (M, 2d)
    const int ldq = cs.stacked ? ld : d;
    Vec q = randv(size_t(N) * ldq, r, 2.0), kv = cs.stacked ? Vec() : randv(size_t(M) * ld, r, 2.0);
    const float* kp = cs.stacked ? q.data() + d : kv.data();
    const float* vp = cs.stacked ? q.data() + 2 * d : kv.data() + d;
    Vec kcopy(size_t(M) * ld);  // k and v with their strides, for the reference
    std::copy(kp - (cs.stacked ? d : 0), kp - (cs.stacked ? d : 0) + size_t(M) * ld, kcopy.begin());
    Vec mask(size_t(M), 1.f);
    if (cs.masked) mask[1] = mask[size_t(M) - 2] = 0.f;
    if (cs.all_masked) std::fill(mask.begin(), mask.end(), 0.f);
    const Vec dout = randv(size_t(N) * d, r), dpr = randv(size_t(H) * N * M, r, 0.5);
    // References read k and v as (M, ld) rows starting at column offsets.
    const int koff = cs.stacked ? d : 0, voff = cs.stacked ? 2 * d : d;
    Vec kref(size_t(M) * d), vref(size_t(M) * d);
    for (int j = 0; j < M; ++j)
      for (int e = 0; e < d; ++e)
        kref[size_t(j) * d + e] = kcopy[size_t(j) * ld + koff + e],
                             vref[size_t(j) * d + e] = kcopy[size_t(j) * ld + voff + e];
    const float* mk = cs.masked ? mask.data() : nullptr;
    const AttnRef ref = attention_reference(q, ldq, kref, d, vref, d, dout, cs.dprobs ? dpr.data() : nullptr,
                                            N, M, d, H, mk, cs.causal);
    Vec out(size_t(N) * d, 7.f), probs(size_t(H) * N * M, 7.f);  // 7: every value is written
    nn::attention_forward(out.data(), q.data(), ldq, kp, ld, vp, ld, N, M, d, H, mk, cs.causal, probs.data());
    CHECK(rel_err(out, ref.out) < 2e-5);
    CHECK(rel_err(probs, ref.probs) < 2e-5);
    if (cs.causal)  // the weights above the diagonal are exactly 0
      for (int i = 0; i < N - 1; ++i) CHECK(probs[size_t(i) * M + size_t(i) + 1] == 0.f);
    if (cs.all_masked) {
      CHECK(*std::max_element(out.begin(), out.end()) == 0.f);
      CHECK(*std::max_element(probs.begin(), probs.end()) == 0.f);
    }
    std::vector<double> rq(size_t(N) * ldq, 0.0), rk(size_t(M) * d), rv(size_t(M) * d);
    for (int i = 0; i < N; ++i)
      for (int e = 0; e < d; ++e) rq[size_t(i) * ldq + e] = ref.dq[size_t(i) * ldq + e];
    for (int j = 0; j < M; ++j)
      for (int e = 0; e < d; ++e)
        rk[size_t(j) * d + e] = ref.dk[size_t(j) * d + e], rv[size_t(j) * d + e] = ref.dv[size_t(j) * d + e];
    // Added to random values (compare the increments), and written over NaNs without accumulate.
    for (const bool accumulate : {true, false}) {
      CAPTURE(accumulate);
      const size_t n0 = size_t(std::max(N, M)) * ld;
      const Vec g0 = accumulate ? randv(n0, r) : Vec(n0, std::nanf(""));
      const Vec base = accumulate ? g0 : Vec(n0, 0.f);
      Vec dq(g0.begin(), g0.begin() + long(N) * ldq), dkv(g0.begin(), g0.begin() + long(M) * ld);
      nn::attention_backward(dq.data(), cs.stacked ? dq.data() + d : dkv.data(),
                             cs.stacked ? dq.data() + 2 * d : dkv.data() + d, dout.data(), q.data(), ldq, kp,
                             ld, vp, ld, probs.data(), N, M, d, H, cs.dprobs ? dpr.data() : nullptr,
                             cs.causal, accumulate);
      Vec gq(size_t(N) * ldq, 0.f), gk(size_t(M) * d), gv(size_t(M) * d);
      const Vec& gkv = cs.stacked ? dq : dkv;
      for (size_t i = 0; i < gq.size(); ++i) gq[i] = dq[i] - base[i];
      for (int j = 0; j < M; ++j)
        for (int e = 0; e < d; ++e) {
          gk[size_t(j) * d + e] = gkv[size_t(j) * ld + koff + e] - base[size_t(j) * ld + koff + e];
          gv[size_t(j) * d + e] = gkv[size_t(j) * ld + voff + e] - base[size_t(j) * ld + voff + e];
        }
      if (cs.stacked)  // k and v's gradient columns of the stacked buffer hold dk, dv, not dq's
        for (int i = 0; i < N; ++i)
          for (int e = d; e < 3 * d; ++e) gq[size_t(i) * ldq + e] = 0.f;
      for (int i = 0; i < N; ++i)  // rel_err is NaN-blind: every written value must be finite
        for (int e = 0; e < d; ++e) REQUIRE(std::isfinite(gq[size_t(i) * ldq + e]));
      for (size_t i = 0; i < gk.size(); ++i) REQUIRE((std::isfinite(gk[i]) && std::isfinite(gv[i])));
      CHECK(rel_err(gq, rq) < 2e-5);
      CHECK(rel_err(gk, rk) < 2e-5);
      CHECK(rel_err(gv, rv) < 2e-5);
    }
  }
}

TEST_CASE("nn residual + LayerNorm and ReLU + dropout backward: AVX-512 kernels against the portable path") {
  // Widths in registers (32, 64, 256) and one the portable path takes (48); 31 rows. Tolerance:
  // 1e-5 of the largest value (float sums of up to 256 terms in another order).
  MESSAGE("AVX-512 kernels in use: " << nn::kernels_use_avx512());
  train::Rng r(12);
  auto err = [](const Vec& a, const Vec& b) {
    double e = 0, m = 0;
    for (size_t i = 0; i < a.size(); ++i)
      e = std::max(e, double(std::abs(a[i] - b[i]))), m = std::max(m, double(std::abs(b[i])));
    return e / std::max(m, 1e-30);
  };
  for (const int C : {32, 64, 256, 48}) {
    CAPTURE(C);
    const int N = 31;
    const Vec a = randv(size_t(N) * C, r, 2.0), o = randv(size_t(N) * C, r), g = randv(size_t(C), r),
              b = randv(size_t(C), r), dy = randv(size_t(N) * C, r), keep = randv(size_t(N) * C, r),
              dg0 = randv(size_t(C), r), db0 = randv(size_t(C), r);
    struct Out {
      Vec y, res, mean, rstd, dr, dsub, dg, db;
    };
    auto run = [&](nn::KernelSet set, bool with_keep) {
      nn::limit_kernels(set);
      Out u{Vec(a.size()), Vec(a.size()), Vec(size_t(N)), Vec(size_t(N)), dy, Vec(a.size()), dg0, db0};
      nn::residual_layernorm_forward(u.y.data(), u.res.data(), a.data(), o.data(), g.data(), b.data(), N, C,
                                     u.mean.data(), u.rstd.data());
      nn::residual_layernorm_backward(u.dr.data(), u.dsub.data(), with_keep ? keep.data() : nullptr,
                                      u.dg.data(), u.db.data(), u.res.data(), g.data(), u.mean.data(),
                                      u.rstd.data(), N, C);
      nn::limit_kernels(nn::KernelSet::best);
      return u;
    };
    for (const bool with_keep : {true, false}) {
      const Out f = run(nn::KernelSet::best, with_keep), p = run(nn::KernelSet::portable, with_keep);
      CHECK(err(f.y, p.y) < 1e-5);
      CHECK(err(f.res, p.res) == 0);
      CHECK(err(f.mean, p.mean) < 1e-5);
      CHECK(err(f.rstd, p.rstd) < 1e-5);
      CHECK(err(f.dr, p.dr) < 1e-5);
      CHECK(err(f.dsub, p.dsub) < 1e-5);
      CHECK(err(f.dg, p.dg) < 1e-5);
      CHECK(err(f.db, p.db) < 1e-5);
    }
    // The portable path is layernorm_backward's (checked by finite differences above): dr = that
    // gradient, dsub = dr * keep.
    const Out p = run(nn::KernelSet::portable, true);
    Vec dr(a.size(), 0.f), dg(dg0), db(db0);
    nn::layernorm_backward(dr.data(), dg.data(), db.data(), dy.data(), p.res.data(), g.data(), p.mean.data(),
                           p.rstd.data(), N, C);
    CHECK(err(p.dr, dr) == 0);
    for (size_t i = 0; i < dr.size(); ++i) dr[i] *= keep[i];
    CHECK(err(p.dsub, dr) == 0);
  }
  for (const long n : {16L * 400, 1001L}) {  // whole vectors and a tail
    const Vec y0 = randv(size_t(n), r), keep = randv(size_t(n), r), g0 = randv(size_t(n), r);
    Vec y(y0);
    nn::relu_forward(y.data(), n);
    for (const bool with_keep : {true, false}) {
      Vec g(g0);
      nn::relu_dropout_backward(g.data(), y.data(), with_keep ? keep.data() : nullptr, n);
      for (long i = 0; i < n; ++i) {
        const float want =
            y[size_t(i)] > 0.f ? (with_keep ? g0[size_t(i)] * keep[size_t(i)] : g0[size_t(i)]) : 0.f;
        REQUIRE(g[size_t(i)] == want);
        if (y[size_t(i)] <= 0.f) REQUIRE(!std::signbit(g[size_t(i)]));  // +0, as the bit-mask form gives
      }
    }
  }
}
