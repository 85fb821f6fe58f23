// Batch shape helpers, and which word each output frame falls in.
#include "upperface/model/batch.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"

namespace upperface {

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

void word_of_frames(int32_t* word_of, const Batch& bt) {
  for (int b = 0; b < bt.B; ++b) {
    const int nw = bt.words(b), nt = bt.frames(b);
    int w = 0;
    for (int t = 0; t < bt.T; ++t) {
      if (t >= nt || nw == 0) {
        word_of[size_t(b) * bt.T + t] = -1;
        continue;
      }
      while (w + 1 < nw && bt.word_pos[size_t(b) * bt.W + w + 1] <= float(t)) ++w;
      word_of[size_t(b) * bt.T + t] = w;
    }
  }
}

}  // namespace upperface
