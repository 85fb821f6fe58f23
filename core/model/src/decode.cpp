// Free-running decoding: IPUs stepped in lockstep with self-attention KV caches, cross-attention K/V of
// M computed once, and a two-step history for the causal AU/R convolutions; greedy or top-p sampling.
#include <algorithm>
#include <cmath>
#include <memory>
#include <numeric>

#include "decode_pack.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/activation.hpp"
#include "upperface/nn/attention.hpp"
#include "upperface/nn/embedding.hpp"
#include "upperface/nn/infer.hpp"
#include "upperface/nn/kernels.hpp"
#include "upperface/nn/kv_cache.hpp"
#include "upperface/nn/layernorm.hpp"
#include "upperface/nn/linear.hpp"
#include "upperface/nn/packed.hpp"

namespace upperface {

using nn::RowMat;

namespace {
uint64_t splitmix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
// A uniform draw in [0, 1) that depends only on (seed, stream, step, channel): reproducible whatever
// the batching or the number of threads.
double uniform01(uint64_t seed, uint64_t stream, long t, int c) {
  const uint64_t h = splitmix(splitmix(splitmix(seed) ^ stream) ^ (uint64_t(t) << 8 | uint64_t(c)));
  return double(h >> 11) * 0x1.0p-53;
}

void check_options(const DecodeOptions& o) {
  if (o.sample) {
    if (!(o.temperature > 0.0f) || !std::isfinite(o.temperature))
      throw Error("decoding: temperature must be > 0 (got " + std::to_string(o.temperature) + ")");
    if (!(o.top_p > 0.0f && o.top_p <= 1.0f))
      throw Error("decoding: top_p must be in (0, 1] (got " + std::to_string(o.top_p) + ")");
  }
  if (o.run_ahead < -1 || o.run_ahead > kMaxRunAhead)
    throw Error("decoding: run_ahead must be -1 (the default) or 0.." + std::to_string(kMaxRunAhead) +
                " (got " + std::to_string(o.run_ahead) + ")");
}

// How many steps at most a channel whose token repeats runs ahead (each channel of each IPU runs ahead
// no further than its token has already held, see decode_batch). On the bench's model 8 makes one IPU
// decode in 0.82 of the time of one step ahead and leaves a lockstep batch of 8 as it was (its rows
// already share each weight read); longer runs gain nothing.
int run_ahead_steps(const DecodeOptions& o, int Tmax) {
  const int k = o.run_ahead < 0 ? 8 : o.run_ahead;
  return std::max(0, std::min(k, Tmax - 1));
}

struct Chooser {
  std::vector<double> p;
  std::vector<int> idx;
  int operator()(const float* logits, int V, const DecodeOptions& o, uint64_t stream, long t, int c) {
    if (!o.sample) return int(std::max_element(logits, logits + V) - logits);  // first maximum, as argmax
    p.resize(size_t(V));
    idx.resize(size_t(V));
    const double mx = *std::max_element(logits, logits + V);
    double sum = 0;
    for (int v = 0; v < V; ++v) sum += p[size_t(v)] = std::exp((double(logits[v]) - mx) / o.temperature);
    std::iota(idx.begin(), idx.end(), 0);
    std::stable_sort(idx.begin(), idx.end(), [&](int a, int b) { return p[size_t(a)] > p[size_t(b)]; });
    // Nucleus: the most probable tokens whose mass first reaches top_p.
    double kept = 0;
    size_t n = 0;
    while (n < idx.size()) {
      kept += p[size_t(idx[n])] / sum;
      ++n;
      if (kept >= o.top_p) break;
    }
    const double u = uniform01(o.seed, stream, t, c) * kept * sum;
    double acc = 0;
    for (size_t i = 0; i < n; ++i) {
      acc += p[size_t(idx[i])];
      if (u < acc) return idx[i];
    }
    return idx[n - 1];
  }
};
// dst (V) = softmax(logits (V)) at temperature 1.
void softmax_row(float* dst, const float* logits, int V) {
  const float mx = *std::max_element(logits, logits + V);
  double sum = 0;
  for (int v = 0; v < V; ++v) sum += dst[v] = std::exp(logits[v] - mx);
  for (int v = 0; v < V; ++v) dst[v] = float(dst[v] / sum);
}
}  // namespace

Tokens choose_tokens(const float* logits, int T, int V, const DecodeOptions& opt, uint64_t stream) {
  check_options(opt);
  if (T < 0 || V < 1) throw Error("choose_tokens: bad shape");
  Tokens out(kNumChannels, T);
  Chooser choose;
  for (int c = 0; c < kNumChannels; ++c)
    for (int t = 0; t < T; ++t)
      out(c, t) = choose(logits + (size_t(c) * size_t(T) + size_t(t)) * size_t(V), V, opt, stream, t, c);
  return out;
}

namespace {

// What one decoder layer step of a lockstep decode reads and writes: the IPUs and which of them
// are active (rows of the step buffers), the cross-attention keys/values of M and the
// self-attention caches per IPU, decoder and layer, and the step buffers.
struct LockstepState {
  const std::vector<const IpuInputs*>& ipus;
  const std::vector<int>& rb;  // per row of the step buffers: its IPU ...
  const std::vector<int>& rt;  // ... and its step (a row may run one step ahead: see decode_batch)
  int C, L, H, d, dh, Tmax;
  float scale;
  int T16;                     // Tmax rounded up to 16
  int W16;                     // the most words of an IPU rounded up to 16
  long kv_block, cache_block;  // blocks of K then V: cross (W16/16, H, dh, 16), (W, d); cache (T16/16, H, dh,
                               // 16), (T16, d)
  float* cross;
  float* cache;       // F32 caches, or null
  uint16_t* cache16;  // F16 caches (nn/kv_cache.hpp), or null
  RowMat &qkv, &a, &o, &hidden;
  std::vector<float>& scratch;

  float* cross_at(int b, int c, int l) const { return cross + ((long(b) * C + c) * L + l) * kv_block; }
  float* cache_at(int b, int c, int l) const { return cache + ((long(b) * C + c) * L + l) * cache_block; }
  uint16_t* cache16_at(int b, int c, int l) const {
    return cache16 + ((long(b) * C + c) * L + l) * cache_block;
  }
};

// x (Ba, d) = LN(x + o) in place.
void add_norm(RowMat& x, const RowMat& o, const nn::LayerNormW& n, int Ba, int d) {
  nn::add_layernorm(x.data(), o.data(), n.g, n.b, Ba, d);
}

// Decoder layer l of channel c on the n rows of x (n, d), in place: row r is IPU rb[r] at step rt[r]
// (an IPU's rows in increasing steps): causal self-attention over its cache rows 0..rt[r] (row rt[r]
// written here), cross-attention to M with the word padding mask, then the FFN block. Every
// projection is one packed product over the n rows, so each weight is read once per step for the
// whole batch.
void decoder_layer_step(const LockstepState& s, RowMat& x, const nn::DecoderLayerW& lw,
                        const DecoderLayerPack& pk, int c, int l, int n) {
  const int d = s.d, H = s.H, T16 = s.T16;
  nn::packed_linear_forward(s.qkv.data(), 3 * d, x.data(), d, n, pk.qkv);
  const long blk = 16L * d;
  for (int r = 0; r < n; ++r) {
    const int b = s.rb[size_t(r)], t = s.rt[size_t(r)];
    // Key t goes to lane t % 16 of block t / 16: element e of head h at (t/16)*16d + (h*dh + e)*16.
    const long at = long(t / 16) * blk + t % 16;
    const float* q = s.qkv.data() + long(r) * 3 * d;
    float* out = s.a.data() + long(r) * d;
    if (s.cache16) {
      // This IPU's rows r .. r + m - 1 (steps t .. t + m - 1: the ones run ahead): their keys and
      // values first, then their queries together, each key and value widened once for all.
      int m = 1;
      while (r + m < n && s.rb[size_t(r + m)] == b) ++m;
      uint16_t* K = s.cache16_at(b, c, l);
      uint16_t* Vc = K + long(T16) * d;
      for (int i = 0; i < m; ++i) {
        const int ti = t + i;
        const float* qi = q + long(i) * 3 * d;
        nn::kv_store_f16(K + long(ti / 16) * blk + ti % 16, Vc + long(ti) * d, qi + d, qi + 2 * d, d);
      }
      nn::attend_rows_f16(out, d, s.scratch.data(), q, 3 * d, K, blk, Vc, d, t + 1, m, d, H, s.scale);
      r += m - 1;
      continue;
    }
    float* K = s.cache_at(b, c, l);
    float* Vc = K + long(T16) * d;
    if (r + 1 < n && s.rb[size_t(r + 1)] != b) {  // the next IPU's keys and values (steps 0..t) into L2
      const float* nk = s.cache_at(s.rb[size_t(r + 1)], c, l);
      const int tn = s.rt[size_t(r + 1)];
      const long kn = long(tn / 16 + 1) * blk, vn = long(tn + 1) * d;  // floats
      for (long i = 0; i < kn; i += 16) __builtin_prefetch(nk + i, 0, 2);
      for (long i = 0; i < vn; i += 16) __builtin_prefetch(nk + long(T16) * d + i, 0, 2);
    }
    for (int e = 0; e < d; ++e) K[at + e * 16] = q[d + e];
    std::copy(q + 2 * d, q + 3 * d, Vc + long(t) * d);
    nn::attend_heads_blocked(out, s.scratch.data(), q, K, blk, Vc, d, t + 1, d, H, s.scale);
  }
  nn::packed_linear_forward(s.o.data(), d, s.a.data(), d, n, pk.self_out);
  add_norm(x, s.o, lw.norm1, n, d);
  nn::packed_linear_forward(s.qkv.data(), d, x.data(), d, n, pk.cross_q);
  for (int r = 0; r < n; ++r) {
    const int b = s.rb[size_t(r)];
    const float* kv = s.cross_at(b, c, l);
    if (r + 1 < n && s.rb[size_t(r + 1)] != b) {
      const float* nkv = s.cross_at(s.rb[size_t(r + 1)], c, l);
      for (long i = 0; i < s.kv_block; i += 16) __builtin_prefetch(nkv + i, 0, 2);
    }
    const IpuInputs& in = *s.ipus[size_t(b)];
    const float* q = s.qkv.data() + long(r) * d;
    nn::attend_heads_blocked(s.a.data() + long(r) * d, s.scratch.data(), q, kv, 16L * d, kv + long(s.W16) * d,
                             d, in.words(), d, H, s.scale, in.word_mask.data());
  }
  nn::packed_linear_forward(s.o.data(), d, s.a.data(), d, n, pk.cross_out);
  add_norm(x, s.o, lw.norm2, n, d);
  const int F = pk.ff1.OC;
  nn::packed_linear_forward(s.hidden.data(), F, x.data(), d, n, pk.ff1, true);
  nn::packed_linear_forward(s.o.data(), d, s.hidden.data(), F, n, pk.ff2);
  add_norm(x, s.o, lw.norm3, n, d);
}

// The frame_decoder extension: every frame of an IPU scored at once, then chosen like the LSTM's.
std::vector<Tokens> decode_frames(const Model& m, const std::vector<const IpuInputs*>& ipus,
                                  const DecodeOptions& opt, const std::vector<uint64_t>& streams,
                                  std::vector<RowMat>* probs) {
  const int B = int(ipus.size()), V = m.config().bins;
  if (!streams.empty() && int(streams.size()) != B) throw Error("decode_batch: one stream id per IPU");
  std::vector<Tokens> out(static_cast<size_t>(B));
  if (probs) probs->assign(size_t(B), RowMat());
  for (int b = 0; b < B; ++b) {
    const IpuInputs& in = *ipus[size_t(b)];
    const RowMat lg = forward_frame_logits(m, in, forward_memory(m, in));
    out[size_t(b)] =
        choose_tokens(lg.data(), in.frames, V, opt, streams.empty() ? uint64_t(b) : streams[size_t(b)]);
    if (probs) {
      RowMat& pr = (*probs)[size_t(b)];
      pr.resize(lg.rows(), V);
      for (long r = 0; r < lg.rows(); ++r) softmax_row(pr.data() + r * V, lg.data() + r * V, V);
    }
  }
  return out;
}
}  // namespace

std::vector<Tokens> decode_batch(const Model& m, const std::vector<const IpuInputs*>& ipus,
                                 const DecodeOptions& opt, const std::vector<uint64_t>& streams,
                                 std::vector<RowMat>* probs) {
  check_options(opt);
  if (m.config().frame_decoder()) return decode_frames(m, ipus, opt, streams, probs);
  const auto& cfg = m.config();
  const auto& w = m.weights();
  const int B = int(ipus.size()), C = kNumChannels, d = cfg.d_model, L = cfg.dec_layers, V = cfg.bins;
  const int H = cfg.n_heads, A = kAurFilters, Cd = C * d, dh = d / H;
  const float scale = 1.0f / std::sqrt(float(dh));
  if (!streams.empty() && int(streams.size()) != B) throw Error("decode_batch: one stream id per IPU");
  std::vector<Tokens> out(static_cast<size_t>(B));
  if (B == 0) return out;

  int Tmax = 0, Wmax = 0;
  for (const auto* in : ipus) {
    in->check(cfg);
    Tmax = std::max(Tmax, in->frames);
    Wmax = std::max(Wmax, in->words());
  }
  // Packed weights: the model's own (prepared at load), or F32 copies when its parameters were
  // handed out for writing.
  std::shared_ptr<const DecodePack> own;
  const DecodePack* pk = m.decode_pack();
  if (!pk) {
    own = std::make_shared<const DecodePack>(
        make_decode_pack(cfg, w, [](const std::string&) { return nn::WeightType::f32; }));
    pk = own.get();
  }
  // Cross-attention keys/values of M, once per IPU, decoder and layer: keys in blocks of 16 words (as
  // the self-attention cache's), then values as (W, d) rows.
  const int T16 = (Tmax + 15) / 16 * 16, W16 = (Wmax + 15) / 16 * 16;
  const long kv_block = long(W16 + Wmax) * d, cache_block = long(T16) * 2 * d;
  std::vector<float> cross(size_t(long(B) * C * L * kv_block));
  // Self-attention caches, per IPU, decoder and layer: the keys in blocks of 16 steps, (H, dh, 16) each,
  // so that 16 keys' scores are one vector FMA chain (nn::attend_heads_blocked), then the values as
  // (T16, d) rows; steps 0..t of every head are one contiguous prefix of each. Left uninitialised: key
  // and value t are written at step t before anything reads them.
  // Checkpoints stored in F16 or BF16 keep the caches in F16 where the machine has the kernels
  // (nn/kv_cache.hpp): half the bytes that every step reads back; F32 checkpoints keep them in F32.
  std::unique_ptr<float[]> cache;
  std::unique_ptr<uint16_t[]> cache16;
  const size_t cache_floats = size_t(long(B) * C * L * cache_block);
  auto cross_at = [&](int b, int c, int l) { return cross.data() + ((long(b) * C + c) * L + l) * kv_block; };
  std::vector<float> kv_rows(size_t(Wmax) * 2 * d);
  for (int b = 0; b < B; ++b) {
    const RowMat M = forward_memory(m, *ipus[size_t(b)]);
    const int W = int(M.rows());
    for (int c = 0; c < C; ++c)
      for (int l = 0; l < L; ++l) {
        float* dst = cross_at(b, c, l);
        nn::packed_linear_forward(kv_rows.data(), 2 * d, M.data(), d, W,
                                  pk->layers[size_t(c)][size_t(l)].cross_kv);
        nn::block_keys(dst, 16L * d, kv_rows.data(), 2 * d, W, d);
        for (int j = 0; j < W; ++j)
          std::copy(kv_rows.data() + long(j) * 2 * d + d, kv_rows.data() + long(j + 1) * 2 * d,
                    dst + long(W16) * d + long(j) * d);
      }
    out[size_t(b)] = Tokens::Zero(C, ipus[size_t(b)]->frames);
  }
  if (probs) {
    probs->resize(size_t(B));
    for (int b = 0; b < B; ++b) (*probs)[size_t(b)] = RowMat::Zero(long(C) * ipus[size_t(b)]->frames, V);
  }

  if (!opt.f32_cache && decode_cache_f16(cfg, *pk))
    cache16.reset(new uint16_t[cache_floats]);
  else
    cache.reset(new float[cache_floats]);
  // PE rows of every step, once.
  RowMat pe = RowMat::Zero(Tmax, d);
  for (int t = 0; t < Tmax; ++t) {
    const float pos = float(t);
    nn::add_positional_encoding(pe.data() + long(t) * d, &pos, 1, d);
  }

  // A channel decoder whose token repeated at the last step also runs the next steps with that token
  // as their input, as many as the token has held already and at most K (rows of the same products:
  // each weight is read once for all of them). The
  // row of step t + j is exactly the one step t + j computes when the inputs of steps t + 1 .. t + j
  // are that token again (the same operations on the same inputs, its cache rows included), so those
  // steps take the rows as they are and skip the channel's weights; the first other token drops the
  // rest, and the steps they stood for write their cache rows again before anything reads them.
  const int K = run_ahead_steps(opt, Tmax);
  // Step buffers: up to 1 + K rows per IPU in the channel decoders, one per active IPU after them.
  const long R = long(B) * (1 + K);
  RowMat x(R, d), qkv(R, 3 * d), a(R, d), o(R, d), hidden(R, cfg.d_ff), Hc(B, Cd), cols(B, 3 * Cd);
  RowMat y0(B, A), y1(B, A), y2(B, A), logits(B, V);
  // Conv histories per IPU: the inputs at t-2 and t-1 of each causal conv (zeros before t = 0).
  RowMat hist0 = RowMat::Zero(B, 2 * Cd), hist1 = RowMat::Zero(B, 2 * A), hist2 = RowMat::Zero(B, 2 * A);
  std::vector<int32_t> prev(size_t(B) * C, int32_t(cfg.bos()));
  // Per IPU and channel (b * C + c): the token of the step before (prev2), and the rows run ahead:
  // spec_n rows for the steps spec_t0 .., all with the input spec_in (spec rows bc * K + j).
  std::vector<int32_t> prev2(size_t(B) * C, -1), spec_in(size_t(B) * C, -1);
  std::vector<int> spec_t0(size_t(B) * C, 0), spec_n(size_t(B) * C, 0);
  // How many steps in a row each channel's token has repeated: a channel runs ahead at most that far
  // (a token that has held long tends to hold on; one that just repeated may not).
  std::vector<int> held(size_t(B) * C, 0);
  RowMat spec(long(B) * C * std::max(K, 1), d);
  std::vector<int> rb, rt;
  // Attention weights: H rows for each of up to 2 queries at once (nn::attend_rows_f16).
  std::vector<float> scratch(2 * size_t(H) * size_t(std::max(Tmax, Wmax)) + 16);
  std::vector<int> act;
  Chooser choose;
  const float emb_scale = std::sqrt(float(d));
  const LockstepState state{ipus,
                            rb,
                            rt,
                            C,
                            L,
                            H,
                            d,
                            dh,
                            Tmax,
                            scale,
                            T16,
                            W16,
                            kv_block,
                            cache_block,
                            cross.data(),
                            cache.get(),
                            cache16.get(),
                            qkv,
                            a,
                            o,
                            hidden,
                            scratch};

  // conv step: rows r of `in_now` (Ba, IC) with history (B, 2*IC) -> relu(conv) in res (Ba, A), then
  // the history shifts.
  auto conv_step = [&](const float* in_now, int IC, RowMat& hist, const nn::PackedLinear& cw, RowMat& res,
                       int Ba) {
    for (int r = 0; r < Ba; ++r) {
      const int b = act[size_t(r)];
      float* col = cols.data() + long(r) * 3 * IC;  // the inputs at t-2, t-1, t (tap-major weights)
      const float* h2 = hist.data() + long(b) * 2 * IC;  // t-2, then t-1
      const float* h1 = h2 + IC;
      const float* h0 = in_now + long(r) * IC;  // t
      std::copy(h2, h2 + 2 * IC, col);
      std::copy(h0, h0 + IC, col + 2 * IC);
      std::copy(h1, h1 + IC, hist.data() + long(b) * 2 * IC);
      std::copy(h0, h0 + IC, hist.data() + long(b) * 2 * IC + IC);
    }
    nn::packed_linear_forward(res.data(), A, cols.data(), 3 * IC, Ba, cw, true);
  };

  int t = 0;
  // Tokens of channel c at step t from logits (Ba, V).
  auto choose_channel = [&](int c, int Ba) {
    for (int r = 0; r < Ba; ++r) {
      const int b = act[size_t(r)];
      const uint64_t stream = streams.empty() ? uint64_t(b) : streams[size_t(b)];
      const int k = choose(logits.data() + long(r) * V, V, opt, stream, t, c);
      out[size_t(b)](c, t) = k;
      const size_t bc = size_t(b) * C + size_t(c);
      held[bc] = k == prev[bc] ? held[bc] + 1 : 0;
      prev2[bc] = prev[bc];
      prev[bc] = k;
      if (probs)
        softmax_row((*probs)[size_t(b)].row(long(c) * ipus[size_t(b)]->frames + t).data(),
                    logits.data() + long(r) * V, V);
    }
  };

  for (; t < Tmax; ++t) {
    act.clear();
    for (int b = 0; b < B; ++b)
      if (t < ipus[size_t(b)]->frames) act.push_back(b);
    const int Ba = int(act.size());
    for (int c = 0; c < C; ++c) {
      const auto& D = w.decoders[size_t(c)];
      rb.clear();
      rt.clear();
      for (int r = 0; r < Ba; ++r) {
        const int b = act[size_t(r)];
        const size_t bc = size_t(b) * C + size_t(c);
        if (spec_n[bc] > 0 && spec_in[bc] == prev[bc] && t < spec_t0[bc] + spec_n[bc]) {
          Hc.block(r, c * d, 1, d) = spec.row(long(bc) * K + (t - spec_t0[bc]));  // run ahead: H_c(t) as is
          continue;
        }
        spec_n[bc] = 0;
        rb.push_back(b);
        rt.push_back(t);
        if (prev[bc] == prev2[bc]) {  // and steps t + 1 .. t + K with the same token
          const int k = std::min({K, held[bc], ipus[size_t(b)]->frames - 1 - t});
          for (int j = 1; j <= k; ++j) {
            rb.push_back(b);
            rt.push_back(t + j);
          }
        }
      }
      const int n = int(rb.size());
      for (int r = 0; r < n; ++r) {
        float* xr = x.data() + long(r) * d;
        nn::embedding_forward(xr, &prev[size_t(rb[size_t(r)]) * C + size_t(c)], D.embed, 1, V + 1, d,
                              emb_scale);
        const float* pr = pe.data() + long(rt[size_t(r)]) * d;
        for (int e = 0; e < d; ++e) xr[e] += pr[e];
      }
      if (n > 0)
        for (int l = 0; l < L; ++l)
          decoder_layer_step(state, x, D.layers[size_t(l)], pk->layers[size_t(c)][size_t(l)], c, l, n);
      for (int r = 0, k = 0; r < Ba; ++r) {
        const int b = act[size_t(r)];
        const size_t bc = size_t(b) * C + size_t(c);
        if (k >= n || rb[size_t(k)] != b) continue;  // taken from spec above
        Hc.block(r, c * d, 1, d) = x.row(k);
        ++k;
        int j = 0;
        for (; k < n && rb[size_t(k)] == b; ++k, ++j) spec.row(long(bc) * K + j) = x.row(k);  // steps t + 1 ..
        if (j > 0) {
          spec_in[bc] = prev[bc];
          spec_t0[bc] = t + 1;
          spec_n[bc] = j;
        }
      }
      if (cfg.ablate_aur) {  // the channel's own head on H_c; its token feeds only its own next step
        for (int r = 0; r < Ba; ++r) x.row(r) = Hc.block(r, c * d, 1, d);
        nn::packed_linear_forward(logits.data(), V, x.data(), d, Ba, pk->heads[size_t(c)]);
        choose_channel(c, Ba);
      }
    }
    if (cfg.ablate_aur) continue;
    // AU/R decoder, one step.
    conv_step(Hc.data(), Cd, hist0, pk->aur_conv[0], y0, Ba);
    conv_step(y0.data(), A, hist1, pk->aur_conv[1], y1, Ba);
    conv_step(y1.data(), A, hist2, pk->aur_conv[2], y2, Ba);
    for (int c = 0; c < C; ++c) {
      nn::packed_linear_forward(logits.data(), V, y2.data(), A, Ba, pk->heads[size_t(c)]);
      choose_channel(c, Ba);
    }
  }
  return out;
}

std::string Model::decode_cache_dtype() const {
  return pack_ && decode_cache_f16(cfg_, *pack_) ? "F16" : "F32";
}

Tokens decode(const Model& m, const IpuInputs& in, const DecodeOptions& opt, uint64_t stream) {
  return decode_batch(m, {&in}, opt, {stream})[0];
}

Tokens decode_naive(const Model& m, const IpuInputs& in, const DecodeOptions& opt, uint64_t stream) {
  check_options(opt);
  if (m.config().frame_decoder()) return decode(m, in, opt, stream);  // nothing to re-run
  const auto& cfg = m.config();
  const int C = kNumChannels, T = in.frames, V = cfg.bins;
  const RowMat M = forward_memory(m, in);
  Tokens out = Tokens::Zero(C, T);
  Tokens prefix = Tokens::Constant(C, 1, cfg.bos());
  Chooser choose;
  for (int t = 0; t < T; ++t) {
    const RowMat lg = forward_logits(m, in, M, prefix);  // (C*(t+1), V): the whole prefix again
    Tokens next(C, t + 2);
    next.leftCols(t + 1) = prefix;
    for (int c = 0; c < C; ++c) {
      const int k = choose(lg.data() + (long(c) * (t + 1) + t) * V, V, opt, stream, t, c);
      out(c, t) = k;
      next(c, t + 1) = k;
    }
    prefix = std::move(next);
  }
  return out;
}

}  // namespace upperface
