// The portable RNG (xoshiro256** seeded through splitmix64).
#include "upperface/base/rng.hpp"

#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {
uint64_t splitmix(uint64_t& x) {
  uint64_t z = (x += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}
}  // namespace

void Rng::reseed(uint64_t seed) {
  uint64_t x = seed;
  for (auto& s : s_) s = splitmix(x);
}

Rng::Rng(uint64_t seed, uint64_t a, uint64_t b) {
  uint64_t x = seed;
  uint64_t h = splitmix(x) ^ a;
  h = splitmix(h) ^ b;
  reseed(splitmix(h));
}

double Rng::uniform() { return double(next() >> 11) * 0x1.0p-53; }

float Rng::normal() {
  double u1 = uniform(), u2 = uniform();
  if (u1 < 1e-300) u1 = 1e-300;
  return float(std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2));
}

uint64_t Rng::below(uint64_t n) { return n ? next() % n : 0; }

std::string Rng::state() const {
  char buf[80];
  std::snprintf(buf, sizeof buf, "%016" PRIx64 "%016" PRIx64 "%016" PRIx64 "%016" PRIx64, s_[0], s_[1], s_[2],
                s_[3]);
  return buf;
}

void Rng::set_state(const std::string& s) {
  if (s.size() != 64 || s.find_first_not_of("0123456789abcdef") != std::string::npos)
    throw Error("RNG state '" + s + "' is not 64 hex digits");
  for (int i = 0; i < 4; ++i) s_[i] = std::stoull(s.substr(size_t(i) * 16, 16), nullptr, 16);
}

}  // namespace upperface
