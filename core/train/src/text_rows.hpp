// Word-embedding rows as hash keys: a row's bytes, so that a map finds exactly the vectors it was
// built from (text_neighbours.cpp, word_prior.cpp).
#pragma once
#include <string>

namespace upperface::train {

inline std::string row_key(const float* row, int dim) {
  return std::string(reinterpret_cast<const char*>(row), size_t(dim) * sizeof(float));
}

}  // namespace upperface::train
