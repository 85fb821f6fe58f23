// IPU segmentation: long silences cut, short ones become ",", over-long units split recursively.
#include "upperface/text/ipu.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {
constexpr double kPauseEps = 1e-6;  // a gap shorter than this is float noise, not a pause
constexpr double kCmpEps = 1e-9;    // "longer than 0.2 s" tolerates float noise in the times

std::string fmt(double s) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3f", s);
  return b;
}

bool is_pause(const Interval& w) { return w.label == kPauseWord; }

void split_into(std::vector<Interval> tokens, const IpuOptions& opt, std::vector<Ipu>& out) {
  const double start = tokens.front().start_s, end = tokens.back().end_s;
  if (ipu_frames(end - start, opt.fps) <= opt.max_frames && long(tokens.size()) <= opt.max_words) {
    out.push_back(Ipu{start, end, std::move(tokens)});
    return;
  }
  // The longest pause, if any (pauses are always internal: they lie between two words).
  long best = -1;
  for (size_t i = 0; i < tokens.size(); ++i)
    if (is_pause(tokens[i]) && (best < 0 || tokens[i].duration_s() > tokens[size_t(best)].duration_s()))
      best = long(i);
  std::vector<Interval> left, right;
  if (best >= 0) {
    left.assign(tokens.begin(), tokens.begin() + best);
    right.assign(tokens.begin() + best + 1, tokens.end());
  } else if (tokens.size() >= 2) {
    // No pause: cut at the word boundary nearest the middle in time.
    const double mid = 0.5 * (start + end);
    size_t cut = 1;
    double best_d = INFINITY;
    for (size_t i = 1; i < tokens.size(); ++i) {
      double d = std::abs(tokens[i].start_s - mid);
      if (d < best_d) {
        best_d = d;
        cut = i;
      }
    }
    left.assign(tokens.begin(), tokens.begin() + long(cut));
    right.assign(tokens.begin() + long(cut), tokens.end());
  } else {
    const Interval& w = tokens.front();
    throw Error("word \"" + w.label + "\" at " + fmt(w.start_s) + "-" + fmt(w.end_s) + " s lasts " +
                fmt(w.duration_s()) + " s, longer than max_frames " + std::to_string(opt.max_frames) +
                " at " + fmt(opt.fps) + " fps: the IPU cannot be split (check the alignment)");
  }
  split_into(std::move(left), opt, out);
  split_into(std::move(right), opt, out);
}
}  // namespace

bool is_silence_label(std::string_view label) {
  while (!label.empty() && (label.front() == ' ' || label.front() == '\t')) label.remove_prefix(1);
  while (!label.empty() && (label.back() == ' ' || label.back() == '\t' || label.back() == '\r'))
    label.remove_suffix(1);
  std::string l(label);
  for (char& c : l)
    if (c >= 'A' && c <= 'Z') c = char(c - 'A' + 'a');
  static const char* kSilence[] = {"", "sil", "sp", "pau", "<sil>", "<sp>", "<p:>", "#", "_", "silence"};
  return std::any_of(std::begin(kSilence), std::end(kSilence), [&](const char* s) { return l == s; });
}

long ipu_frames(double duration_s, double fps) {
  const long n = long(std::ceil(duration_s * fps - 1e-6));
  return std::max(1L, n);
}

std::vector<Ipu> segment_ipus(const Tier& words, const IpuOptions& opt) {
  if (words.is_point)
    throw Error("tier \"" + words.name + "\" is a point tier; IPU segmentation needs word intervals");
  if (!(opt.min_pause_s >= 0) || !std::isfinite(opt.min_pause_s))
    throw Error("min_pause_s must be >= 0, got " + fmt(opt.min_pause_s));
  if (!(opt.fps > 0) || !std::isfinite(opt.fps)) throw Error("fps must be > 0, got " + fmt(opt.fps));
  if (opt.max_frames < 1) throw Error("max_frames must be >= 1, got " + std::to_string(opt.max_frames));
  if (opt.max_words < 1) throw Error("max_words must be >= 1, got " + std::to_string(opt.max_words));

  std::vector<Ipu> out;
  std::vector<Interval> cur;
  const Interval* prev = nullptr;
  for (const auto& w : words.items) {
    if (is_silence_label(w.label)) continue;
    if (!(w.end_s >= w.start_s) || !std::isfinite(w.start_s) || !std::isfinite(w.end_s))
      throw Error("tier \"" + words.name + "\": word \"" + w.label + "\" has bad times " + fmt(w.start_s) +
                  "-" + fmt(w.end_s));
    if (prev) {
      const double gap = w.start_s - prev->end_s;
      if (gap < -kPauseEps)
        throw Error("tier \"" + words.name + "\": word \"" + w.label + "\" at " + fmt(w.start_s) +
                    " s starts before the previous word ends");
      if (gap > opt.min_pause_s + kCmpEps) {
        split_into(std::move(cur), opt, out);
        cur.clear();
      } else if (gap > kPauseEps) {
        cur.push_back(Interval{prev->end_s, w.start_s, kPauseWord});
      }
    }
    cur.push_back(w);
    prev = &w;
  }
  if (!cur.empty()) split_into(std::move(cur), opt, out);
  return out;
}

std::vector<WordRef> word_refs(const Ipu& ipu, const Tier& words) {
  std::vector<const Interval*> real;
  for (const auto& w : words.items)
    if (!is_silence_label(w.label)) real.push_back(&w);
  std::vector<WordRef> out;
  out.reserve(ipu.words.size());
  for (const auto& w : ipu.words) {
    if (is_pause(w) && std::none_of(real.begin(), real.end(), [&](const Interval* r) {
          return r->start_s == w.start_s && r->label == w.label;
        })) {
      out.push_back(WordRef{w.label, -1});
      continue;
    }
    auto it = std::lower_bound(real.begin(), real.end(), w.start_s,
                               [](const Interval* r, double t) { return r->start_s < t; });
    while (it != real.end() && (*it)->start_s == w.start_s && (*it)->label != w.label) ++it;
    if (it == real.end() || (*it)->start_s != w.start_s)
      throw Error("word \"" + w.label + "\" at " + fmt(w.start_s) + " s is not in tier \"" + words.name +
                  "\"");
    out.push_back(WordRef{w.label, long(it - real.begin())});
  }
  return out;
}

}  // namespace upperface
