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
  // Inline: dropout draws one per activation, millions per training step.
  uint64_t next() {
    const uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  double uniform();                      // [0, 1)
  float normal();                        // standard normal (Box-Muller)
  uint64_t below(uint64_t n);            // [0, n)
  std::string state() const;             // 4 hex words
  void set_state(const std::string& s);  // throws upperface::Error on malformed text
  // The four state words themselves (bulk dropout steps copies of the generator and sets the
  // state it would have reached one draw at a time).
  const uint64_t* words() const { return s_; }
  void set_words(const uint64_t w[4]) {
    for (int i = 0; i < 4; ++i) s_[i] = w[i];
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
};

namespace train {
using upperface::Rng;  // the trainer's name for it
}

}  // namespace upperface
