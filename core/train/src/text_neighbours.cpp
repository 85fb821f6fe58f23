#include "upperface/train/text_neighbours.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cctype>
#include <cstring>
#include <numeric>

#include "text_rows.hpp"
#include "upperface/base/error.hpp"

namespace upperface::train {
namespace {

bool has_letter(const std::string& w) {
  return std::any_of(w.begin(), w.end(), [](unsigned char c) { return std::isalpha(c) != 0; });
}

bool is_word(const std::string& w) {
  return has_letter(w) &&
         std::all_of(w.begin(), w.end(), [](unsigned char c) { return std::isalpha(c) != 0 || c == '\''; });
}

}  // namespace

TextNeighbours TextNeighbours::build(const EmbeddingTable& table, const Corpus& corpus,
                                     std::span<const IpuRef> ipus, int k, long vocab) {
  const int E = corpus.config().text_dim;
  if (E != table.dim())
    throw Error("the corpus's text has " + std::to_string(E) + " dimensions, the embedding table '" +
                table.name() + "' " + std::to_string(table.dim()));
  std::vector<float> rows;
  std::vector<std::string> labels;
  std::unordered_map<std::string, int> seen;
  for (const auto& r : ipus) {
    const IpuFeatures& f = corpus.ipu(r);
    for (int w = 0; w < f.num_words(); ++w) {
      const float* row = f.text.data() + size_t(w) * size_t(E);
      if (!seen.emplace(row_key(row, E), 0).second) continue;
      rows.insert(rows.end(), row, row + E);
      labels.push_back(f.words[size_t(w)]);
    }
  }
  return build(table, rows, labels, k, vocab);
}

TextNeighbours TextNeighbours::build(const EmbeddingTable& table, std::span<const float> rows,
                                     std::span<const std::string> labels, int k, long vocab) {
  if (k < 1 || k > 100) throw UsageError("--text-swap-k must be in [1, 100]");
  if (vocab < k + 1) throw UsageError("the neighbour vocabulary must hold more than k words");
  const int D = table.dim();
  if (D < 1 || rows.size() != labels.size() * size_t(D))
    throw Error("TextNeighbours: " + std::to_string(rows.size()) + " floats for " +
                std::to_string(labels.size()) + " words of " + std::to_string(D) + " dimensions");
  // The candidate words: the most frequent table words made of letters, unit length.
  std::vector<long> cand;
  for (long i = 0; i < table.size() && long(cand.size()) < vocab; ++i)
    if (is_word(table.word(i))) cand.push_back(i);
  const long V = long(cand.size());
  if (V < k + 1) throw Error("the embedding table '" + table.name() + "' has too few words for k");
  Eigen::MatrixXf cv(D, V), raw(D, V);
  for (long j = 0; j < V; ++j) {
    raw.col(j) = table.row(cand[size_t(j)]);
    const float n = raw.col(j).norm();
    cv.col(j) = n > 0 ? Eigen::VectorXf(raw.col(j) / n) : Eigen::VectorXf::Zero(D);
  }
  TextNeighbours nb;
  nb.k_ = k;
  nb.dim_ = D;
  const long n = long(labels.size());
  std::vector<long> order(static_cast<size_t>(V));
  constexpr long kBlock = 256;
  for (long b0 = 0; b0 < n; b0 += kBlock) {
    const long nbk = std::min(kBlock, n - b0);
    Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor>> q(
        rows.data() + size_t(b0) * size_t(D), D, nbk);
    const Eigen::MatrixXf sims = q.transpose() * cv;  // (nbk, V), unnormalised in the query
    for (long i = 0; i < nbk; ++i) {
      const float* row = rows.data() + size_t(b0 + i) * size_t(D);
      if (!has_letter(labels[size_t(b0 + i)])) continue;
      auto [it, fresh] = nb.index_.emplace(row_key(row, D), long(nb.words_.size()));
      if (!fresh) continue;
      std::iota(order.begin(), order.end(), 0L);
      // Ties broken by frequency rank, so that the result does not depend on the sort.
      auto closer = [&](long a, long c) {
        const float sa = sims(i, a), sc = sims(i, c);
        return sa != sc ? sa > sc : a < c;
      };
      const Eigen::Map<const Eigen::VectorXf> self(row, D);
      int taken = 0;
      long scanned = 0;
      while (taken < k && scanned < V) {
        const long want = std::min(V, scanned + 4L * k);
        std::partial_sort(order.begin() + scanned, order.begin() + want, order.end(), closer);
        for (; scanned < want && taken < k; ++scanned) {
          const long j = order[size_t(scanned)];
          if (raw.col(j) == self) continue;  // the word itself
          nb.vectors_.insert(nb.vectors_.end(), raw.col(j).data(), raw.col(j).data() + D);
          nb.words_.push_back(table.word(cand[size_t(j)]));
          ++taken;
        }
      }
      if (taken < k) throw Error("the embedding table '" + table.name() + "' has too few words for k");
    }
  }
  return nb;
}

const float* TextNeighbours::neighbour(const float* row, int j) const {
  if (j < 0 || j >= k_) return nullptr;
  const auto it = index_.find(row_key(row, dim_));
  if (it == index_.end()) return nullptr;
  return vectors_.data() + size_t(it->second + j) * size_t(dim_);
}

std::vector<std::string> TextNeighbours::neighbour_words(const float* row) const {
  const auto it = index_.find(row_key(row, dim_));
  if (it == index_.end()) return {};
  return {words_.begin() + it->second, words_.begin() + it->second + k_};
}

}  // namespace upperface::train
