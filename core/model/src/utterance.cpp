// Whole utterances: lockstep batches of IPUs, their curves joined with rest gaps.
#include "upperface/model/utterance.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"

namespace upperface {

void fill_rest_gaps(Curves& curves, const std::vector<uint8_t>& covered, const RotationCentre& centre,
                    double rest_ramp_s) {
  const long N = curves.frames();
  auto rest = [&](int c) { return c < kNumAUs ? 0.0f : float(centre.rad[size_t(c - kNumAUs)]); };
  const long ramp_max = std::max<long>(1, std::lround(rest_ramp_s * curves.fps));
  long k = 0;
  while (k < N) {
    if (covered[size_t(k)]) {
      ++k;
      continue;
    }
    const long g0 = k;  // gap [g0, g1)
    while (k < N && !covered[size_t(k)]) ++k;
    const long g1 = k, len = g1 - g0;
    const bool has_prev = g0 > 0, has_next = g1 < N;
    // Each ramp gets at most half of a gap between two IPUs; a leading/trailing gap gives one ramp all.
    const long ramp = std::min(ramp_max, (has_prev && has_next) ? len / 2 : len);
    for (long f = g0; f < g1; ++f)
      for (int c = 0; c < kNumChannels; ++c) {
        const float r = rest(c);
        float v = r;
        const long from_prev = f - g0 + 1;  // 1.. frames after the previous IPU's last frame
        const long to_next = g1 - f;        // 1.. frames before the next IPU's first frame
        if (has_prev && from_prev <= ramp) {
          const double w = 0.5 * (1.0 + std::cos(M_PI * double(from_prev) / double(ramp + 1)));
          v += float(w) * (curves.values(g0 - 1, c) - r);
        }
        if (has_next && to_next <= ramp) {
          const double w = 0.5 * (1.0 + std::cos(M_PI * double(to_next) / double(ramp + 1)));
          v += float(w) * (curves.values(g1, c) - r);
        }
        curves.values(f, c) = v;
      }
  }
}

std::vector<std::vector<int>> lockstep_batches(const std::vector<PlacedIpu>& ipus,
                                               const UtteranceOptions& opt) {
  const int n = int(ipus.size());
  std::vector<int> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
    return ipus[size_t(a)].inputs.frames > ipus[size_t(b)].inputs.frames;
  });
  std::vector<std::vector<int>> tasks;
  if (opt.batch > 0) {
    for (int i = 0; i < n; i += opt.batch)
      tasks.emplace_back(order.begin() + i, order.begin() + std::min(n, i + opt.batch));
    return tasks;
  }
  if (n == 0) return tasks;
  // A batch costs about the sum of its IPUs' frames (an IPU's rows leave the products when it ends),
  // so the IPUs go longest first to the batch with the fewest frames so far: every thread gets the
  // same work and none idles at the end. As many batches as threads, more when that puts more than
  // kMaxLockstepBatch IPUs in one (each holds ~1.2 MB of F16 KV cache at the default size), in a
  // multiple of the threads.
  const int threads = std::max(1, opt.threads);
  int nb = std::max(threads, (n + kMaxLockstepBatch - 1) / kMaxLockstepBatch);
  nb = std::min(n, (nb + threads - 1) / threads * threads);
  tasks.resize(size_t(nb));
  std::vector<long> load(size_t(nb), 0);
  for (int i : order) {
    int best = -1;
    for (int k = 0; k < nb; ++k)
      if (int(tasks[size_t(k)].size()) < kMaxLockstepBatch && (best < 0 || load[size_t(k)] < load[size_t(best)]))
        best = k;
    tasks[size_t(best)].push_back(i);
    load[size_t(best)] += ipus[size_t(i)].inputs.frames;
  }
  // Then swaps between the heaviest and the lightest batch while one brings them closer (or a move,
  // when the lightest has room): the first pass leaves up to one IPU's frames between them.
  auto frames = [&](int i) { return long(ipus[size_t(i)].inputs.frames); };
  for (int iter = 0; iter < 4 * n; ++iter) {
    const int h = int(std::max_element(load.begin(), load.end()) - load.begin());
    const int l = int(std::min_element(load.begin(), load.end()) - load.begin());
    const long gap = load[size_t(h)] - load[size_t(l)];
    auto& H = tasks[size_t(h)];
    auto& Lo = tasks[size_t(l)];
    long best = 0;  // the frames moved from h to l: 0 < delta < gap, closest to gap / 2
    int bi = -1, bj = -1;
    auto consider = [&](long delta, int i, int j) {
      if (delta > 0 && delta < gap && std::abs(2 * delta - gap) < std::abs(2 * best - gap)) best = delta, bi = i, bj = j;
    };
    for (int i = 0; i < int(H.size()); ++i) {
      for (int j = 0; j < int(Lo.size()); ++j) consider(frames(H[size_t(i)]) - frames(Lo[size_t(j)]), i, j);
      if (int(Lo.size()) < kMaxLockstepBatch) consider(frames(H[size_t(i)]), i, -1);
    }
    if (bi < 0) break;
    const int moved = H[size_t(bi)];
    if (bj >= 0) {
      H[size_t(bi)] = Lo[size_t(bj)];
      Lo[size_t(bj)] = moved;
    } else {
      H.erase(H.begin() + bi);
      Lo.push_back(moved);
    }
    load[size_t(h)] -= best;
    load[size_t(l)] += best;
  }
  for (auto& t : tasks)  // each batch longest first
    std::stable_sort(t.begin(), t.end(), [&](int a, int b) { return frames(a) > frames(b); });
  // The heaviest batches first: the thread pool hands them out in order.
  std::stable_sort(tasks.begin(), tasks.end(), [&](const std::vector<int>& a, const std::vector<int>& b) {
    long la = 0, lb = 0;
    for (int i : a) la += ipus[size_t(i)].inputs.frames;
    for (int i : b) lb += ipus[size_t(i)].inputs.frames;
    return la > lb;
  });
  return tasks;
}

Curves expected_curves(const ModelConfig& cfg, const nn::RowMat& probs, long T, const RotationCentre& centre) {
  const int V = cfg.bins;
  if (probs.rows() != long(kNumChannels) * T || probs.cols() != V)
    throw Error("expected_curves: probabilities are not (9*T, bins)");
  Curves out;
  out.fps = cfg.fps;
  out.values.resize(T, kNumChannels);
  const NormParams np = norm_params(cfg);
  for (int c = 0; c < kNumChannels; ++c) {
    const Channel ch = channel_at(c);
    const double ctr = is_au(ch) ? 0.0 : centre.rad[size_t(c - kNumAUs)];
    for (long t = 0; t < T; ++t) {
      const float* p = probs.row(long(c) * T + t).data();
      double x = 0, mass = 0;
      for (int k = 0; k < V; ++k) x += p[k] * (k + 0.5), mass += p[k];
      out.values(t, c) = float(denormalise(ch, mass > 0 ? x / (mass * V) : 0.5, ctr, np));
    }
  }
  return out;
}

Curves join_ipus(const ModelConfig& cfg, const std::vector<PlacedIpu>& ipus,
                 const std::vector<Tokens>& tokens, long total_frames, const UtteranceOptions& opt,
                 const std::vector<nn::RowMat>* ipu_probs, BinProbabilities* probs) {
  if (tokens.size() != ipus.size()) throw Error("join_ipus: one token matrix per IPU is needed");
  if ((probs || opt.expected) && (!ipu_probs || ipu_probs->size() != ipus.size()))
    throw Error("join_ipus: one probability matrix per IPU is needed");
  const int n = int(ipus.size());
  Curves out;
  out.fps = cfg.fps;
  out.values = decltype(out.values)::Zero(total_frames, kNumChannels);
  std::vector<uint8_t> covered(static_cast<size_t>(total_frames), 0);
  for (int i = 0; i < n; ++i) {
    const auto& p = ipus[size_t(i)];
    const Curves c = opt.expected
                         ? expected_curves(cfg, (*ipu_probs)[size_t(i)], p.inputs.frames, opt.centre)
                         : tokens_to_curves(cfg, tokens[size_t(i)], opt.centre);
    for (long f = 0; f < c.frames(); ++f) {
      const long g = p.start_frame + f;
      if (g < 0 || g >= total_frames) continue;
      if (covered[size_t(g)])
        throw Error("decode_utterance: IPU " + std::to_string(i) + " overlaps another at frame " +
                    std::to_string(g));
      covered[size_t(g)] = 1;
      out.values.row(g) = c.values.row(f);
    }
  }
  fill_rest_gaps(out, covered, opt.centre, opt.rest_ramp_s);
  if (probs) {
    const int V = cfg.bins;
    probs->fps = cfg.fps;
    probs->frames = total_frames;
    probs->bins = V;
    probs->p.assign(size_t(kNumChannels) * size_t(total_frames) * size_t(V), 0.0f);
    for (int c = 0; c < kNumChannels; ++c) {
      const bool au = c < kNumAUs;
      const double centre = au ? 0.0 : opt.centre.rad[size_t(c - kNumAUs)];
      probs->lo[size_t(c)] = float(au ? 0.0 : centre - cfg.rot_range_rad);
      probs->hi[size_t(c)] = float(au ? cfg.au_max : centre + cfg.rot_range_rad);
    }
    for (int i = 0; i < n; ++i) {
      const auto& p = ipus[size_t(i)];
      const long T = p.inputs.frames;
      for (int c = 0; c < kNumChannels; ++c)
        for (long f = 0; f < T; ++f) {
          const long g = p.start_frame + f;
          if (g < 0 || g >= total_frames) continue;
          const float* src = (*ipu_probs)[size_t(i)].row(long(c) * T + f).data();
          std::copy(src, src + V, probs->row(channel_at(c), g));
        }
    }
  }
  out.source = "model";
  return out;
}

}  // namespace upperface
