// The word_prior extension's fit (docs/model.md, "Extensions"): a ridge regression from a word's
// unit-length embedding to the nine channels' mean response to it in the training corpus, and the
// out-of-fold predictions that training reads in its place.
//
// A word occurrence's response on channel c is the mean of the normalised ground-truth value over the
// frames from the word's start to 0.3 s after the next word's start (the IPU's end for the last
// word), minus the IPU's median of that channel. The responses are averaged per word type (a distinct
// embedding row). Per channel, a weighted ridge regression (weight: the type's occurrences, at most
// 20; intercept: the weighted mean) is fitted over the types, its penalty chosen from 0.1 ... 1000 by
// 5-fold cross-validation over types (the Pearson r of the out-of-fold predictions). The types are
// split into folds by a hash of their embedding bytes, so a fit is deterministic.
//
// What training reads for a training word is its out-of-fold prediction (the fit without its fold),
// so that it looks as a word the fit has never seen looks at inference; what the checkpoint stores
// (word_prior.weight, word_prior.bias) is the fit on all types. Both are standardised per channel by
// the mean and standard deviation of the out-of-fold predictions over the training occurrences.
//
//   const WordPrior wp = WordPrior::fit(corpus, split.train);
//   const float* p = wp.out_of_fold(row);  // 9 floats, or nullptr for a row the fit did not see
#pragma once
#include <array>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "upperface/base/channels.hpp"
#include "upperface/train/corpus.hpp"

namespace upperface::train {

class WordPrior {
 public:
  static constexpr int kFolds = 5;
  static constexpr double kTailS = 0.3;  // seconds after the next word's start

  // From the listed IPUs of a corpus. Throws Error when they hold fewer than 2 * kFolds word types.
  static WordPrior fit(const Corpus& corpus, std::span<const IpuRef> ipus);
  // From word occurrences: text (n, E) rows, response (n, 9) and their count n.
  static WordPrior fit(std::span<const float> text, std::span<const float> response, int E);

  int dim() const { return E_; }
  long types() const { return long(index_.size()); }
  long occurrences() const { return occurrences_; }
  // The stored fit: (9, E) applied to a unit-length embedding, and (9).
  const std::vector<float>& weight() const { return weight_; }
  const std::vector<float>& bias() const { return bias_; }
  // The fitted word types' unit-length embeddings (types, E), in the order the fit met them.
  const std::vector<float>& vocab() const { return vocab_; }
  // Per channel: the cross-validated r over types at the chosen penalty.
  const std::array<double, kNumChannels>& cv_r() const { return cv_r_; }
  // The standardised out-of-fold prior (9 floats) of a row of dim() floats bit-equal to a fitted
  // type's; nullptr for any other row.
  const float* out_of_fold(const float* row) const;

 private:
  int E_ = 0;
  long occurrences_ = 0;
  std::unordered_map<std::string, long> index_;  // row bytes -> type
  std::vector<float> oof_;                       // (types, 9)
  std::vector<float> weight_, bias_, vocab_;
  std::array<double, kNumChannels> cv_r_{};
};

// The responses (W, 9) of one IPU's words (see above): values (T, 9), word_pos (W), fps.
void word_responses(float* out, const float* values, int T, const float* word_pos, int W, double fps);

}  // namespace upperface::train
