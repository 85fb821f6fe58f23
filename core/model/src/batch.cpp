// Batch shape helpers and the trainer's portable RNG.
#include <algorithm>
#include <cinttypes>
#include <cmath>
#include <cstdio>

#include "upperface/base/error.hpp"
#include "upperface/model/batch.hpp"

namespace upperface::train {

void Batch::resize(int b, int w, int l, int e, int t, int c) {
  B = b, W = w, L = l, E = e, T = t, C = c;
  const size_t bw = size_t(b) * w;
  f0.assign(bw * l, 0.f);
  f0_mask.assign(bw * l, 0.f);
  text.assign(bw * e, 0.f);
  word_pos.assign(bw, 0.f);
  word_mask.assign(bw, 0.f);
  tokens_in.assign(size_t(b) * c * t, 0);
  targets.assign(size_t(b) * c * t, 0);
  frame_mask.assign(size_t(b) * t, 0.f);
}

int Batch::words(int b) const {
  int n = 0;
  for (int w = 0; w < W; ++w) n += word_mask[size_t(b) * W + w] != 0.f;
  return n;
}

int Batch::frames(int b) const {
  int n = 0;
  for (int t = 0; t < T; ++t) n += frame_mask[size_t(b) * T + t] != 0.f;
  return n;
}

double Batch::loss_terms() const {
  double n = 0;
  for (float m : frame_mask) n += m;
  return n * C;
}

Batch Batch::slice(int begin, int end) const {
  Batch s;
  int w = 1, t = 1;
  for (int b = begin; b < end; ++b) w = std::max(w, words(b)), t = std::max(t, frames(b));
  s.resize(end - begin, w, L, E, t, C);
  for (int b = begin; b < end; ++b) {
    const int o = b - begin;
    for (int i = 0; i < w; ++i) {
      const size_t src = size_t(b) * W + i, dst = size_t(o) * w + i;
      s.word_pos[dst] = word_pos[src];
      s.word_mask[dst] = word_mask[src];
      std::copy_n(f0.begin() + long(src * L), L, s.f0.begin() + long(dst * L));
      std::copy_n(f0_mask.begin() + long(src * L), L, s.f0_mask.begin() + long(dst * L));
      std::copy_n(text.begin() + long(src * E), E, s.text.begin() + long(dst * E));
    }
    for (int c = 0; c < C; ++c) {
      std::copy_n(tokens_in.begin() + long((size_t(b) * C + c) * T), t,
                  s.tokens_in.begin() + long((size_t(o) * C + c) * t));
      std::copy_n(targets.begin() + long((size_t(b) * C + c) * T), t,
                  s.targets.begin() + long((size_t(o) * C + c) * t));
    }
    std::copy_n(frame_mask.begin() + long(size_t(b) * T), t, s.frame_mask.begin() + long(size_t(o) * t));
  }
  return s;
}

void Batch::validate() const {
  auto need = [](const char* what, size_t got, size_t want) {
    if (got != want)
      throw Error(std::string("batch: ") + what + " has " + std::to_string(got) + " values, expected " +
                  std::to_string(want));
  };
  if (B < 0 || W < 1 || L < 1 || E < 0 || T < 1 || C < 1) throw Error("batch: bad shape");
  const size_t bw = size_t(B) * W;
  need("f0", f0.size(), bw * L);
  need("f0_mask", f0_mask.size(), bw * L);
  need("text", text.size(), bw * E);
  need("word_pos", word_pos.size(), bw);
  need("word_mask", word_mask.size(), bw);
  need("tokens_in", tokens_in.size(), size_t(B) * C * T);
  need("targets", targets.size(), size_t(B) * C * T);
  need("frame_mask", frame_mask.size(), size_t(B) * T);
  for (int b = 0; b < B; ++b) {
    const int nw = words(b), nt = frames(b);
    for (int w = 0; w < W; ++w)
      if ((word_mask[size_t(b) * W + w] != 0.f) != (w < nw)) throw Error("batch: word_mask is not a prefix");
    for (int t = 0; t < T; ++t)
      if ((frame_mask[size_t(b) * T + t] != 0.f) != (t < nt))
        throw Error("batch: frame_mask is not a prefix");
  }
}

void Batch::check_fits(int f0_frames_per_word, int text_dim, int bins) const {
  validate();
  if (L != f0_frames_per_word)
    throw Error("batch has " + std::to_string(L) + " F0 frames per word, the model expects " +
                std::to_string(f0_frames_per_word));
  if (E != text_dim)
    throw Error("batch has text_dim " + std::to_string(E) + ", the model expects " +
                std::to_string(text_dim));
  if (C != kNumChannels) throw Error("batch has " + std::to_string(C) + " channels, expected 9");
  for (int i = 0; i < B; ++i) {
    if (words(i) < 1) throw Error("batch IPU " + std::to_string(i) + " has no words");
    const int nt = frames(i);
    for (int c = 0; c < C; ++c)
      for (int t = 0; t < nt; ++t) {
        const int32_t v = targets[(size_t(i) * C + c) * T + t];
        if (v < 0 || v >= bins)
          throw Error("batch target token " + std::to_string(v) + " is outside 0.." +
                      std::to_string(bins - 1));
      }
  }
}

namespace {
uint64_t splitmix(uint64_t& x) {
  uint64_t z = (x += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}
uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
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

uint64_t Rng::next() {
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

}  // namespace upperface::train
