// Per-word vectors that come with the data (e.g. BERT's), read from a NumPy .npy file.
//
//   upperface::PrecomputedEmbeddings emb("talk.words.npy", n_words);  // n_words: non-empty words
//   Eigen::MatrixXf x = emb.embed(words);   // row i = file row words[i].index
//
// The file holds one row per non-empty interval of the recording's word tier, in tier order
// (WordRef::index). It may hold one extra, last row: the vector of the "," pause word that IPU
// segmentation inserts (WordRef::index == -1); without it a pause word gets the zero vector.
#pragma once
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/text/embeddings.hpp"

namespace upperface {

// A 2-D float array as numpy.save writes it: format versions 1.0, 2.0 and 3.0, dtype '<f4' or
// '<f8' (converted to float), C order, shape (rows, cols). Anything else is a FileError.
struct NpyMatrix {
  long rows = 0, cols = 0;
  std::vector<float> data;   // (rows, cols) row-major
  std::string dtype;         // as the header spelled it, e.g. "<f4"
  int major = 0, minor = 0;  // format version
};
NpyMatrix read_npy_matrix(const std::filesystem::path& path);
// The same from the file's bytes in memory; `path` only names the source in errors.
NpyMatrix parse_npy_matrix(std::string_view bytes, const std::filesystem::path& path);
// Writes '<f4' (version 1.0), through a temporary file and a rename. (rows, cols) row-major.
void write_npy_matrix(const std::filesystem::path& path, const float* data, long rows, long cols);

class PrecomputedEmbeddings final : public WordEmbeddings {
 public:
  // `words`: how many non-empty word intervals the recording has; the file must have that many
  // rows, or one more (the "," row). Throws FileError otherwise.
  PrecomputedEmbeddings(const std::filesystem::path& npy, long words);
  // From a matrix already read (an upload); `npy` names it in errors.
  PrecomputedEmbeddings(NpyMatrix m, const std::filesystem::path& npy, long words);

  std::string name() const override { return "precomputed"; }
  int dim() const override { return int(m_.cols); }
  // A word with index >= 0 takes that row; a "," pause word (index -1) takes the extra row or
  // zeros; any other index is an Error naming the word.
  Eigen::MatrixXf embed(const std::vector<WordRef>& words) const override;
  bool has_pause_row() const { return pause_row_; }
  long words() const { return words_; }

 private:
  std::filesystem::path path_;
  NpyMatrix m_;
  long words_ = 0;
  bool pause_row_ = false;
};

}  // namespace upperface
