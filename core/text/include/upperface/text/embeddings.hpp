// Word embeddings: one interface, two sources (a built-in table, or per-word vectors from the data).
#pragma once
#include <Eigen/Core>
#include <memory>
#include <string>
#include <vector>

namespace upperface {

// A word as the model sees it. `index` is the word's position among the non-empty intervals of
// the recording's word tier (what a per-word vector file is indexed by), or -1 for a "," pause
// word inserted by IPU segmentation.
struct WordRef {
  std::string text;
  long index = -1;
};

class WordEmbeddings {
 public:
  virtual ~WordEmbeddings() = default;
  // The source's name as a checkpoint's `text_embedding` key spells it ("precomputed" for
  // vectors that come with the data); a model trained on another source refuses this one.
  virtual std::string name() const = 0;
  virtual int dim() const = 0;
  // One row per word, dim() columns. Throws upperface::Error naming the word on failure.
  virtual Eigen::MatrixXf embed(const std::vector<WordRef>& words) const = 0;
};

}  // namespace upperface
