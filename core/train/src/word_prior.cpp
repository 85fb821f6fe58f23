// The word_prior extension's fit: per-type responses, cross-validated ridge, out-of-fold predictions.
#include "upperface/train/word_prior.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#include "text_rows.hpp"
#include "upperface/base/error.hpp"
#include "upperface/text/embedding_table.hpp"

namespace upperface::train {

namespace {
constexpr int C = kNumChannels;
constexpr double kPenalties[] = {0.1, 0.3, 1, 3, 10, 30, 100, 300, 1000};
constexpr double kMaxWeight = 20;
// The folds' hash: FNV-1a over the embedding bytes from this basis (the folds of the recorded runs).
constexpr uint64_t kFoldHashBasis = 1469598103934665603ULL;

bool nonzero(const float* row, int E) {
  for (int j = 0; j < E; ++j)
    if (row[j] != 0.f) return true;
  return false;
}

double pearson(const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
  const Eigen::VectorXd x = a.array() - a.mean(), y = b.array() - b.mean();
  const double d = std::sqrt(x.squaredNorm() * y.squaredNorm());
  return d > 0 ? x.dot(y) / d : 0.0;
}
}  // namespace

void word_responses(float* out, const float* values, int T, const float* word_pos, int W, double fps) {
  std::fill_n(out, long(W) * C, std::nanf(""));
  if (T <= 0) return;
  std::vector<float> col(static_cast<size_t>(T));
  for (int c = 0; c < C; ++c) {
    for (int t = 0; t < T; ++t) col[size_t(t)] = values[long(t) * C + c];
    std::nth_element(col.begin(), col.begin() + T / 2, col.end());
    double median = col[size_t(T / 2)];
    if (T % 2 == 0) median = 0.5 * (median + *std::max_element(col.begin(), col.begin() + T / 2));
    for (int w = 0; w < W; ++w) {
      const double start = word_pos[w];
      const double next = w + 1 < W ? double(word_pos[w + 1]) : double(T);
      const int t0 = std::max(0, int(std::ceil(start - 1e-9)));
      const int t1 = std::min(T - 1, int(std::floor(next + WordPrior::kTailS * fps + 1e-9)));
      if (t0 > t1) continue;
      double s = 0;
      for (int t = t0; t <= t1; ++t) s += values[long(t) * C + c];
      out[long(w) * C + c] = float(s / (t1 - t0 + 1) - median);
    }
  }
}

WordPrior WordPrior::fit(const Corpus& corpus, std::span<const IpuRef> ipus) {
  const int E = corpus.config().text_dim;
  const double fps = corpus.config().fps;
  std::vector<float> text, resp, r;
  for (const auto& ref : ipus) {
    const IpuFeatures& f = corpus.ipu(ref);
    const int W = f.num_words(), T = f.num_frames();
    r.resize(size_t(W) * C);
    word_responses(r.data(), f.values.data(), T, f.word_pos.data(), W, fps);
    text.insert(text.end(), f.text.begin(), f.text.begin() + long(W) * E);
    resp.insert(resp.end(), r.begin(), r.end());
  }
  return fit(text, resp, E);
}

WordPrior WordPrior::fit(std::span<const float> text, std::span<const float> response, int E) {
  if (E < 1) throw Error("word prior: the text has no dimensions");
  if (text.size() % size_t(E) != 0 || response.size() != text.size() / size_t(E) * C)
    throw Error("word prior: " + std::to_string(text.size()) + " text floats and " +
                std::to_string(response.size()) + " responses do not make whole words of " + std::to_string(E) +
                " dimensions and 9 channels");
  WordPrior wp;
  wp.E_ = E;
  const long n = long(text.size() / size_t(E));
  // Per type: the unit embedding, the response sums and counts per channel, the occurrences.
  std::vector<const float*> rows;
  std::vector<std::array<double, C>> sum, cnt;
  std::vector<double> occ;
  for (long i = 0; i < n; ++i) {
    const float* row = text.data() + i * E;
    if (!nonzero(row, E)) continue;
    const auto [it, added] = wp.index_.emplace(row_key(row, E), long(rows.size()));
    if (added) rows.push_back(row), sum.push_back({}), cnt.push_back({}), occ.push_back(0);
    const long t = it->second;
    occ[size_t(t)] += 1;
    ++wp.occurrences_;
    for (int c = 0; c < C; ++c) {
      const float v = response[size_t(i * C + c)];
      if (std::isfinite(v)) sum[size_t(t)][size_t(c)] += v, cnt[size_t(t)][size_t(c)] += 1;
    }
  }
  const long N = long(rows.size());
  if (N < 2 * kFolds)
    throw Error("word prior: the training IPUs hold " + std::to_string(N) + " word types; the fit needs at least " +
                std::to_string(2 * kFolds));
  Eigen::MatrixXd X(N, E);
  std::vector<int> fold(static_cast<size_t>(N));
  for (long t = 0; t < N; ++t) {
    double n2 = 0;
    for (int j = 0; j < E; ++j) n2 += double(rows[size_t(t)][j]) * rows[size_t(t)][j];
    const double inv = 1 / std::sqrt(n2);
    for (int j = 0; j < E; ++j) X(t, j) = rows[size_t(t)][j] * inv;
    fold[size_t(t)] = int(fnv1a64(rows[size_t(t)], size_t(E) * sizeof(float), kFoldHashBasis) % kFolds);
  }
  wp.vocab_.resize(size_t(N) * size_t(E));
  for (long t = 0; t < N; ++t)
    for (int j = 0; j < E; ++j) wp.vocab_[size_t(t * E + j)] = float(X(t, j));
  wp.oof_.assign(size_t(N) * C, 0.f);
  wp.weight_.assign(size_t(C) * E, 0.f);
  wp.bias_.assign(C, 0.f);
  for (int c = 0; c < C; ++c) {
    // The types with a response on this channel, their mean response and weight.
    std::vector<long> have;
    for (long t = 0; t < N; ++t)
      if (cnt[size_t(t)][size_t(c)] > 0) have.push_back(t);
    const long m = long(have.size());
    Eigen::VectorXd y(m), wt(m);
    Eigen::MatrixXd Xc(m, E);
    for (long i = 0; i < m; ++i) {
      const long t = have[size_t(i)];
      y(i) = sum[size_t(t)][size_t(c)] / cnt[size_t(t)][size_t(c)];
      wt(i) = std::min(cnt[size_t(t)][size_t(c)], kMaxWeight);
      Xc.row(i) = X.row(t);
    }
    // The weighted Gram matrix, right-hand side and mean of the types in a set (fold k left out, or
    // all with k = -1), made once per set; each penalty then only adds lam * I and solves.
    struct Normal {
      Eigen::MatrixXd A;
      Eigen::VectorXd rhs;
      double mu = 0;
      Eigen::VectorXd solve(double lam) const {
        return (A + lam * Eigen::MatrixXd::Identity(A.rows(), A.cols())).ldlt().solve(rhs);
      }
    };
    auto normal = [&](int k) {
      Normal ne{Eigen::MatrixXd::Zero(E, E), Eigen::VectorXd::Zero(E), 0.0};
      double sw = 0, swy = 0;
      for (long i = 0; i < m; ++i)
        if (fold[size_t(have[size_t(i)])] != k) sw += wt(i), swy += wt(i) * y(i);
      ne.mu = sw > 0 ? swy / sw : 0.0;
      for (long i = 0; i < m; ++i) {
        if (fold[size_t(have[size_t(i)])] == k) continue;
        ne.A.selfadjointView<Eigen::Lower>().rankUpdate(Xc.row(i).transpose(), wt(i));
        ne.rhs += wt(i) * (y(i) - ne.mu) * Xc.row(i).transpose();
      }
      ne.A.triangularView<Eigen::StrictlyUpper>() = ne.A.transpose();
      return ne;
    };
    double best_r = -2, best_lam = kPenalties[0];
    Eigen::VectorXd best_pred = Eigen::VectorXd::Zero(m);
    if (m >= 2 * kFolds) {
      std::vector<Normal> folds;
      for (int k = 0; k < kFolds; ++k) folds.push_back(normal(k));
      for (double lam : kPenalties) {
        Eigen::VectorXd pred(m);
        for (int k = 0; k < kFolds; ++k) {
          const Eigen::VectorXd w = folds[size_t(k)].solve(lam);
          for (long i = 0; i < m; ++i)
            if (fold[size_t(have[size_t(i)])] == k) pred(i) = Xc.row(i).dot(w) + folds[size_t(k)].mu;
        }
        const double r = pearson(pred, y);
        if (r > best_r) best_r = r, best_lam = lam, best_pred = pred;
      }
    }
    const Normal all = m > 0 ? normal(-1) : Normal{};
    const double mu = all.mu;
    const Eigen::VectorXd w = m > 0 ? all.solve(best_lam) : Eigen::VectorXd(Eigen::VectorXd::Zero(E));
    // Standardise by the out-of-fold predictions over the occurrences.
    double so = 0, s1 = 0, s2 = 0;
    for (long i = 0; i < m; ++i) {
      const double o = occ[size_t(have[size_t(i)])];
      so += o, s1 += o * best_pred(i), s2 += o * best_pred(i) * best_pred(i);
    }
    const double mean = so > 0 ? s1 / so : 0.0;
    const double var = so > 0 ? s2 / so - mean * mean : 0.0;
    const double sd = var > 1e-24 ? std::sqrt(var) : 1.0;
    for (long i = 0; i < m; ++i) wp.oof_[size_t(have[size_t(i)] * C + c)] = float((best_pred(i) - mean) / sd);
    // A type without a response on this channel reads the full fit's prediction.
    for (long t = 0; t < N; ++t)
      if (cnt[size_t(t)][size_t(c)] == 0) wp.oof_[size_t(t * C + c)] = float((X.row(t).dot(w) + mu - mean) / sd);
    for (int j = 0; j < E; ++j) wp.weight_[size_t(c * E + j)] = float(w(j) / sd);
    wp.bias_[size_t(c)] = float((mu - mean) / sd);
    wp.cv_r_[size_t(c)] = m >= 2 * kFolds ? best_r : 0.0;
  }
  return wp;
}

const float* WordPrior::out_of_fold(const float* row) const {
  if (E_ == 0) return nullptr;
  const auto it = index_.find(row_key(row, E_));
  return it == index_.end() ? nullptr : oof_.data() + it->second * C;
}

}  // namespace upperface::train
