// The frame_decoder extension: word-aligned frame inputs, "same" convolutions, per-channel heads.
#include "upperface/model/frame_decoder.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/conv1d.hpp"
#include "upperface/nn/linear.hpp"

namespace upperface {

FrameDims frame_dims(const ModelConfig& cfg) {
  return {cfg.d_model,         cfg.frame_channels, cfg.frame_kernel,
          cfg.frame_layers,    cfg.bins,           cfg.frame_words,
          cfg.frame_text ? cfg.text_dim : 0, cfg.frame_prosody() ? kFrameProsody : 0,
          cfg.word_prior() ? kNumChannels : 0};
}

void word_prior_forward(float* prior, const float* text, long rows, int E, const nn::LinearW& w) {
  for (long r = 0; r < rows; ++r) {
    const float* e = text + r * E;
    float* p = prior + r * kNumChannels;
    double n2 = 0;
    for (int j = 0; j < E; ++j) n2 += double(e[j]) * e[j];
    if (!(n2 > 0)) {
      std::fill_n(p, kNumChannels, 0.f);
      continue;
    }
    const double inv = 1 / std::sqrt(n2);
    for (int c = 0; c < kNumChannels; ++c) {
      double s = 0;
      for (int j = 0; j < E; ++j) s += double(w.w[long(c) * E + j]) * e[j];
      p[c] = float(s * inv + w.b[c]);
    }
  }
}

namespace {
double percentile20(std::vector<double>& v) {  // linear interpolation between order statistics
  const double pos = 0.2 * double(v.size() - 1);
  const size_t lo = size_t(pos);
  std::nth_element(v.begin(), v.begin() + long(lo), v.end());
  const double a = v[lo];
  if (lo + 1 >= v.size()) return a;
  const double b = *std::min_element(v.begin() + long(lo) + 1, v.end());
  return a + (pos - double(lo)) * (b - a);
}
}  // namespace

void frame_prosody_features(const std::vector<double>& tf, const std::vector<double>& st, double fps,
                            int frames, float* out) {
  constexpr int P = kFrameProsody;
  std::fill_n(out, long(frames) * P, 0.f);
  const long n = long(st.size());
  if (n == 0 || frames <= 0) return;
  std::vector<double> sm(static_cast<size_t>(n)), reg(static_cast<size_t>(n)), win;
  for (long i = 0; i < n; ++i) {
    double s = 0;
    int c = 0;
    for (long j = std::max(0L, i - 2); j <= std::min(n - 1, i + 2); ++j) s += st[size_t(j)], ++c;
    sm[size_t(i)] = s / c;
  }
  const double reg_half = 1.0 * fps, peak_half = 0.06 * fps;  // in frames
  long lo = 0, hi = 0;
  for (long i = 0; i < n; ++i) {
    while (tf[size_t(lo)] < tf[size_t(i)] - reg_half) ++lo;
    while (hi + 1 < n && tf[size_t(hi + 1)] <= tf[size_t(i)] + reg_half) ++hi;
    win.assign(sm.begin() + lo, sm.begin() + hi + 1);
    reg[size_t(i)] = percentile20(win);
  }
  win = reg;
  std::nth_element(win.begin(), win.begin() + long(win.size() / 2), win.end());
  const double reg_median = win[win.size() / 2];
  std::vector<double> prom(size_t(frames), -1e300), peak(size_t(frames), 0.0), fr(size_t(frames), 0.0);
  std::vector<char> has(size_t(frames), 0);
  long plo = 0, phi = 0;
  for (long i = 0; i < n; ++i) {
    const long t = std::lround(tf[size_t(i)]);
    while (tf[size_t(plo)] < tf[size_t(i)] - peak_half) ++plo;
    while (phi + 1 < n && tf[size_t(phi + 1)] <= tf[size_t(i)] + peak_half) ++phi;
    if (t < 0 || t >= frames) continue;
    const double p = sm[size_t(i)] - reg[size_t(i)];
    if (!has[size_t(t)] || p > prom[size_t(t)]) prom[size_t(t)] = p, fr[size_t(t)] = reg[size_t(i)];
    has[size_t(t)] = 1;
    bool is_max = true;  // the first of equal maxima wins, as one peak per plateau
    for (long j = plo; j <= phi && is_max; ++j)
      if (j != i && (sm[size_t(j)] > sm[size_t(i)] || (sm[size_t(j)] == sm[size_t(i)] && j < i))) is_max = false;
    if (is_max && p > 0) peak[size_t(t)] = std::max(peak[size_t(t)], p);
  }
  double held_p = 0, held_r = reg[0];
  for (int t = 0; t < frames; ++t) {
    if (has[size_t(t)]) held_p = prom[size_t(t)], held_r = fr[size_t(t)];
    float* o = out + long(t) * P;
    o[0] = float(held_p / 2);
    o[1] = float(peak[size_t(t)] / 2);
    o[2] = float((held_r - reg_median) / 2);
    o[3] = float(held_r / 6);
  }
}

long zero_unknown_words(float* text, long rows, int E, const FrameDecoderW& w) {
  if (w.vocab_rows <= 0 || !w.vocab || rows <= 0) return 0;
  using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  Eigen::Map<Mat> X(text, rows, E);
  const Eigen::Map<const Mat> U(w.vocab, w.vocab_rows, E);
  const Eigen::VectorXf best = (X * U.transpose()).rowwise().maxCoeff();  // (rows): the largest dot
  long zeroed = 0;
  for (long r = 0; r < rows; ++r) {
    const float n = X.row(r).norm();
    if (!(n > 0)) continue;  // padding stays
    if (best(r) < float(kKnownWordCosine) * n) X.row(r).setZero(), ++zeroed;
  }
  return zeroed;
}

void frame_align(const ModelConfig& cfg, int B, int W, int L, int T, const float* word_pos,
                 const float* word_mask, const float* f0, const float* f0_mask, const int* frames, bool zero_f0,
                 FrameDecoderCache& c) {
  const int NF = kFrameFeatures + (cfg.frame_prosody() ? kFrameProsody : 0);
  const long BT = long(B) * T;
  const double fps = cfg.fps, hop_frames = cfg.f0_hop_s * cfg.fps;
  c.word.assign(size_t(BT), -1);
  c.next.assign(size_t(BT), -1);
  c.prev.assign(size_t(BT), -1);
  c.feat.assign(size_t(BT * NF), 0.f);
  c.mask.assign(size_t(BT), 0.f);
  std::vector<int> real;
  std::vector<double> sum, cnt, ptime, pst;
  std::vector<float> pfeat;
  std::vector<std::pair<double, double>> samples;
  for (int b = 0; b < B; ++b) {
    const int Tb = std::clamp(frames[b], 0, T);
    real.clear();
    for (int i = 0; i < W; ++i)
      if (word_mask[long(b) * W + i] > 0.5f) real.push_back(i);
    if (real.empty() || Tb == 0) continue;
    // The frame F0: samples at word start + i * hop, each given to its nearest frame.
    sum.assign(size_t(Tb), 0.0);
    cnt.assign(size_t(Tb), 0.0);
    if (!zero_f0)
      for (int wd : real) {
        const long base = (long(b) * W + wd) * L;
        for (int i = 0; i < L; ++i) {
          const float mk = f0_mask[base + i];
          if (mk <= 0.f) continue;
          const long k = std::lround(double(word_pos[long(b) * W + wd]) + i * hop_frames);
          if (k < 0 || k >= Tb) continue;
          sum[size_t(k)] += double(f0[base + i]) * mk;
          cnt[size_t(k)] += mk;
        }
      }
    if (NF > kFrameFeatures) {  // frame_prosody: the IPU's samples in time order, in semitones
      samples.clear();
      if (!zero_f0)
        for (int wd : real) {
          const long base = (long(b) * W + wd) * L;
          for (int i = 0; i < L; ++i) {
            if (f0_mask[base + i] <= 0.f) continue;
            const double v = f0[base + i];
            const double s = cfg.f0_relative()
                                 ? v * 24.0 - 12.0
                                 : 12.0 * std::log2(std::max(cfg.f0_min_hz + v * (cfg.f0_max_hz - cfg.f0_min_hz),
                                                             1.0) / 150.0);
            samples.emplace_back(double(word_pos[long(b) * W + wd]) + i * hop_frames, s);
          }
        }
      std::stable_sort(samples.begin(), samples.end(),
                       [](const auto& x, const auto& y) { return x.first < y.first; });
      ptime.resize(samples.size());
      pst.resize(samples.size());
      for (size_t k = 0; k < samples.size(); ++k) ptime[k] = samples[k].first, pst[k] = samples[k].second;
      pfeat.resize(size_t(Tb) * kFrameProsody);
      frame_prosody_features(ptime, pst, fps, Tb, pfeat.data());
      for (int t = 0; t < Tb; ++t)
        std::copy_n(pfeat.data() + long(t) * kFrameProsody, kFrameProsody,
                    c.feat.data() + (long(b) * T + t) * NF + kFrameFeatures);
    }
    size_t j = 0;
    double held = 0.0;
    for (int t = 0; t < Tb; ++t) {
      while (j + 1 < real.size() && word_pos[long(b) * W + real[j + 1]] <= t + 0.5f) ++j;
      const int wd = real[j];
      const int nx = j + 1 < real.size() ? real[j + 1] : -1;
      const long row = long(b) * T + t;
      c.word[size_t(row)] = b * W + wd;
      c.next[size_t(row)] = nx >= 0 ? b * W + nx : -1;
      c.prev[size_t(row)] = j > 0 ? b * W + real[j - 1] : -1;
      c.mask[size_t(row)] = 1.f;
      const double ts = t / fps, start = word_pos[long(b) * W + wd] / fps;
      const double next = nx >= 0 ? word_pos[long(b) * W + nx] / fps : Tb / fps;
      const bool present = cnt[size_t(t)] > 0;
      if (present) held = sum[size_t(t)] / cnt[size_t(t)];
      float* f = c.feat.data() + row * NF;
      f[0] = float(held);
      f[1] = present ? 1.f : 0.f;
      f[2] = float(std::clamp(ts - start, -1.0, 2.0));
      f[3] = float(std::clamp(next - ts, 0.0, 2.0));
      f[4] = float(std::clamp(next - start, 0.0, 2.0));
      f[5] = float(std::clamp(ts, 0.0, 5.0));
      f[6] = float(std::clamp((Tb - t) / fps, 0.0, 5.0));
    }
  }
}

void frame_decoder_forward(float* logits, const float* M, const float* text, const float* prior,
                           const FrameDecoderW& w, const FrameDims& dm, int B, int T, FrameDecoderCache& c) {
  const long BT = long(B) * T;
  const int d = dm.d, Din = dm.din(), H = dm.H, K = dm.K, V = dm.V, E = dm.E, NF = dm.nf(), R = dm.R;
  if (E > 0 && !text) throw Error("frame decoder: frame_text needs the text embeddings");
  if (R > 0 && !prior) throw Error("frame decoder: word_prior needs the word prior");
  // X (B*T, din): the frame's word, the next word, [the previous word], [the word's text], the features.
  c.x.assign(size_t(BT * Din), 0.f);
  for (long r = 0; r < BT; ++r) {
    if (c.word[size_t(r)] < 0) continue;
    float* x = c.x.data() + r * Din;
    std::copy_n(M + long(c.word[size_t(r)]) * d, d, x);
    if (c.next[size_t(r)] >= 0) std::copy_n(M + long(c.next[size_t(r)]) * d, d, x + d);
    if (dm.words == 3 && c.prev[size_t(r)] >= 0) std::copy_n(M + long(c.prev[size_t(r)]) * d, d, x + 2 * d);
    if (E > 0) std::copy_n(text + long(c.word[size_t(r)]) * E, E, x + dm.words * d);
    std::copy_n(c.feat.data() + r * NF, NF, x + dm.words * d + E);
    if (R > 0) {
      float* xp = x + dm.words * d + E + NF;
      std::copy_n(prior + long(c.word[size_t(r)]) * R, R, xp);
      if (c.next[size_t(r)] >= 0) std::copy_n(prior + long(c.next[size_t(r)]) * R, R, xp + R);
      if (dm.words == 3 && c.prev[size_t(r)] >= 0) std::copy_n(prior + long(c.prev[size_t(r)]) * R, R, xp + 2 * R);
    }
  }
  c.cols.resize(size_t(dm.layers));
  c.h.resize(size_t(dm.layers));
  const float* in = c.x.data();
  int ic = Din;
  for (int l = 0; l < dm.layers; ++l) {
    auto& h = c.h[size_t(l)];
    c.cols[size_t(l)].resize(size_t(BT * K * ic));
    h.resize(size_t(BT * H));
    nn::conv1d_forward(h.data(), in, w.conv[size_t(l)].w, w.conv[size_t(l)].b, T, ic, H, K, (K - 1) / 2,
                       c.cols[size_t(l)].data(), B);
    nn::relu_forward(h.data(), BT * H);
    for (long r = 0; r < BT; ++r)  // padding frames stay zero, as the convolution's own padding is
      if (c.mask[size_t(r)] == 0.f) std::fill_n(h.data() + r * H, H, 0.f);
    in = h.data();
    ic = H;
  }
  for (int ch = 0; ch < kNumChannels; ++ch)
    nn::linear_forward(logits + long(ch) * BT * V, in, w.heads[size_t(ch)].w, w.heads[size_t(ch)].b, int(BT), H,
                       V);
}

void frame_decoder_backward(float* dM, const FrameDecoderW& g, const float* dlogits, const FrameDecoderW& w,
                            const FrameDims& dm, int B, int T, FrameDecoderCache& c) {
  const long BT = long(B) * T;
  const int d = dm.d, Din = dm.din(), H = dm.H, K = dm.K, V = dm.V;
  const float* hin = c.h.back().data();
  c.dcur.assign(size_t(BT * H), 0.f);
  for (int ch = 0; ch < kNumChannels; ++ch)
    nn::linear_backward(c.dcur.data(), g.heads[size_t(ch)].w, g.heads[size_t(ch)].b, dlogits + long(ch) * BT * V,
                        hin, w.heads[size_t(ch)].w, int(BT), H, V);
  for (int l = dm.layers - 1; l >= 0; --l) {
    const int ic = l == 0 ? Din : H;
    // h = mask * relu(conv(in)): a zeroed row has y = 0, so relu_backward passes nothing through it.
    c.dpre.assign(size_t(BT * H), 0.f);
    nn::relu_backward(c.dpre.data(), c.dcur.data(), c.h[size_t(l)].data(), BT * H);
    c.dcur.assign(size_t(BT * ic), 0.f);
    c.dcols.resize(size_t(BT * K * ic));
    nn::conv1d_backward(c.dcur.data(), g.conv[size_t(l)].w, g.conv[size_t(l)].b, c.dpre.data(),
                        c.cols[size_t(l)].data(), w.conv[size_t(l)].w, T, ic, H, K, (K - 1) / 2, c.dcols.data(),
                        B);
  }
  // dcur is dX (B*T, Din): back to the rows of M it was gathered from.
  for (long r = 0; r < BT; ++r) {
    if (c.word[size_t(r)] < 0) continue;
    const float* dx = c.dcur.data() + r * Din;
    float* a = dM + long(c.word[size_t(r)]) * d;
    for (int j = 0; j < d; ++j) a[j] += dx[j];
    if (c.next[size_t(r)] >= 0) {
      float* n = dM + long(c.next[size_t(r)]) * d;
      for (int j = 0; j < d; ++j) n[j] += dx[d + j];
    }
    if (dm.words == 3 && c.prev[size_t(r)] >= 0) {  // the text columns are an input: no gradient
      float* p = dM + long(c.prev[size_t(r)]) * d;
      for (int j = 0; j < d; ++j) p[j] += dx[2 * d + j];
    }
  }
}

}  // namespace upperface
