// Overflow-safe size arithmetic for parsers: counts and shapes read from a file are multiplied and
// summed here, and compared with the bytes actually present, before anything is allocated.
#pragma once
#include <cstdint>
#include <initializer_list>
#include <optional>

namespace upperface {

// a * b, or nothing when it does not fit in 64 bits.
inline std::optional<uint64_t> checked_mul(uint64_t a, uint64_t b) {
  uint64_t r = 0;
  if (__builtin_mul_overflow(a, b, &r)) return std::nullopt;
  return r;
}

// a + b, or nothing when it does not fit in 64 bits.
inline std::optional<uint64_t> checked_add(uint64_t a, uint64_t b) {
  uint64_t r = 0;
  if (__builtin_add_overflow(a, b, &r)) return std::nullopt;
  return r;
}

// The product of all factors, or nothing when it overflows (an empty list is 1).
template <class Range>
std::optional<uint64_t> checked_product(const Range& factors) {
  uint64_t r = 1;
  for (auto f : factors) {
    auto next = checked_mul(r, uint64_t(f));
    if (!next) return std::nullopt;
    r = *next;
  }
  return r;
}
inline std::optional<uint64_t> checked_product(std::initializer_list<uint64_t> factors) {
  return checked_product<std::initializer_list<uint64_t>>(factors);
}

// True when `count` elements of `elem_bytes` each fit in `available` bytes (no overflow on the way).
inline bool fits_bytes(uint64_t count, uint64_t elem_bytes, uint64_t available) {
  auto need = checked_mul(count, elem_bytes);
  return need && *need <= available;
}

}  // namespace upperface
