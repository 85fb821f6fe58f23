// The trainer's and the models' portable RNG (dropout, shuffling, initialisation).
#pragma once
#include <cstdint>
#include <string>

namespace upperface {

// xoshiro256** seeded through splitmix64: small state, identical on every platform, serialisable.
class Rng {
 public:
  explicit Rng(uint64_t seed = 0) { reseed(seed); }
  // A stream that is a pure function of (seed, a, b): the trainer derives dropout and shuffle
  // streams from (seed, step, shard) so that resuming needs no hidden state.
  Rng(uint64_t seed, uint64_t a, uint64_t b);
  void reseed(uint64_t seed);
  uint64_t next();
  double uniform();                      // [0, 1)
  float normal();                        // standard normal (Box-Muller)
  uint64_t below(uint64_t n);            // [0, n)
  std::string state() const;             // 4 hex words
  void set_state(const std::string& s);  // throws upperface::Error on malformed text

 private:
  uint64_t s_[4];
};

namespace train {
using upperface::Rng;  // the trainer's name for it
}

}  // namespace upperface
