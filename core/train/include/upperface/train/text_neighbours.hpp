// Nearest neighbours of a corpus's words in a word-embedding table, for neighbour substitution in
// training (`train --text-swap P`): a training word's embedding is replaced, with probability P, by
// the embedding of one of its K nearest words in the table, while its target gestures stay. The
// model then answers the words around a training word as it answers the word itself, so that a word
// it never trained on gets what its nearest trained words get (Kobayashi 2018's contextual
// augmentation and Wei & Zou 2019's synonym replacement, with neighbours in the embedding space).
//
//   auto table = upperface::EmbeddingTable::load("assets/wink-glove-100d-50k.ufemb");
//   auto nb = TextNeighbours::build(table, corpus, split.train, /*k=*/10, /*vocab=*/20000);
//   const float* v = nb.neighbour(row, 3);   // the 4th nearest word's vector, or nullptr
#pragma once
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "upperface/text/embedding_table.hpp"
#include "upperface/train/corpus.hpp"

namespace upperface::train {

class TextNeighbours {
 public:
  // For every distinct text row of the listed IPUs whose word label holds a letter, the k rows of
  // `table` among its `vocab` most frequent words (words made of letters and apostrophes only) with
  // the highest cosine similarity to it; a table row equal to the word's own vector is skipped.
  // Throws UsageError when k or vocab is out of range, Error when the corpus's text_dim is not the
  // table's dimension.
  static TextNeighbours build(const EmbeddingTable& table, const Corpus& corpus, std::span<const IpuRef> ipus,
                              int k, long vocab);
  // The same from explicit rows (n x dim, row-major) with their word labels.
  static TextNeighbours build(const EmbeddingTable& table, std::span<const float> rows,
                              std::span<const std::string> labels, int k, long vocab);

  int k() const { return k_; }
  int dim() const { return dim_; }
  long size() const { return long(index_.size()); }
  // The j-th nearest neighbour (0 = nearest) of a row of dim() floats, bit-equal to a built row;
  // nullptr for a row that was not built (padding, punctuation, a word not in the listed IPUs).
  const float* neighbour(const float* row, int j) const;
  // The table words of a built row's neighbours, nearest first (empty when not built).
  std::vector<std::string> neighbour_words(const float* row) const;

 private:
  int k_ = 0, dim_ = 0;
  std::unordered_map<std::string, long> index_;  // row bytes -> first neighbour's slot
  std::vector<float> vectors_;                   // (size * k, dim)
  std::vector<std::string> words_;               // (size * k)
};

}  // namespace upperface::train
