// The multi-resolution min/max summary behind MinMaxEnvelope.
#include "upperface/base/envelope.hpp"

#include <algorithm>
#include <cmath>

namespace upperface {

MinMaxEnvelope::MinMaxEnvelope(const float* values, size_t n, size_t stride)
    : values_(values), n_(values ? n : 0), stride_(std::max<size_t>(1, stride)) {
  constexpr size_t kBlock = size_t(1) << kBaseLevel;
  const size_t nb = n_ / kBlock;  // whole blocks only: the tail is read sample by sample
  if (nb == 0) return;
  std::vector<MinMax> base(nb);
  for (size_t j = 0; j < nb; ++j)
    for (size_t i = j * kBlock; i < (j + 1) * kBlock; ++i) base[j].add(at(i));
  levels_.push_back(std::move(base));
  while (levels_.back().size() > 1) {
    const auto& below = levels_.back();
    std::vector<MinMax> up((below.size() + 1) / 2);
    for (size_t j = 0; j < up.size(); ++j) {
      up[j] = below[2 * j];
      if (2 * j + 1 < below.size()) up[j].add(below[2 * j + 1]);
    }
    levels_.push_back(std::move(up));
  }
}

MinMax MinMaxEnvelope::range(long i0, long i1) const {
  MinMax r;
  const long n = long(n_);
  i0 = std::max(0L, i0);
  i1 = std::min(n, i1);
  if (i1 <= i0) return r;
  constexpr long kBlock = 1L << kBaseLevel;
  // Block-aligned middle [a, b), read from the summary; the ends sample by sample.
  const long a = (i0 + kBlock - 1) / kBlock * kBlock, b = i1 / kBlock * kBlock;
  if (levels_.empty() || b <= a) {
    for (long i = i0; i < i1; ++i) r.add(at(size_t(i)));
    return r;
  }
  for (long i = i0; i < a; ++i) r.add(at(size_t(i)));
  for (long i = b; i < i1; ++i) r.add(at(size_t(i)));
  // Bottom-up over the levels: an odd left end or right end is read here, the rest goes up.
  size_t ja = size_t(a / kBlock), jb = size_t(b / kBlock);
  for (size_t l = 0; l < levels_.size() && ja < jb; ++l, ja /= 2, jb /= 2) {
    const auto& lv = levels_[l];
    if (l + 1 == levels_.size()) {
      for (size_t j = ja; j < jb; ++j) r.add(lv[j]);
      break;
    }
    if (ja & 1) r.add(lv[ja++]);
    if (jb & 1) r.add(lv[--jb]);
  }
  return r;
}

std::vector<MinMax> MinMaxEnvelope::columns(double first, double per_column, int columns) const {
  std::vector<MinMax> out(size_t(std::max(0, columns)));
  if (!(per_column > 0)) return out;
  for (int c = 0; c < columns; ++c) {
    const long i0 = long(std::floor(first + double(c) * per_column));
    const long i1 = long(std::floor(first + double(c + 1) * per_column)) + 1;
    out[size_t(c)] = range(i0, i1);
  }
  return out;
}

}  // namespace upperface
