// The rule-based visual-prosody generator: F0 analysis, the gesture rules, and curve synthesis.
#include "upperface/prosody/prosody_gen.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kIpuGapS = 0.2;           // MODEL.md: IPUs break at silences longer than 0.2 s
constexpr double kAccentMinSt = 1.5;       // an F0 peak this far above the register is an accent
constexpr double kPeakHalfWindowS = 0.06;  // a peak is the maximum within +-60 ms
constexpr double kPeakMinSepS = 0.2;       // at most one peak per 200 ms
constexpr double kRegisterHalfWindowS = 1.0;

// [SECTION] deterministic random numbers (splitmix64; the same on every platform)
class Rng {
 public:
  explicit Rng(uint64_t seed) : s_(seed) {}
  uint64_t next() {
    uint64_t z = (s_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  double uniform() { return double(next() >> 11) * (1.0 / 9007199254740992.0); }  // [0, 1)
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  double normal() {  // Box-Muller
    double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2 * kPi * u2);
  }

 private:
  uint64_t s_;
};

// A separate stream per purpose, so one rule's draws never shift another's.
uint64_t stream(uint64_t seed, std::string_view purpose) {
  uint64_t h = 0xcbf29ce484222325ull ^ seed;
  for (unsigned char c : purpose) h = (h ^ c) * 0x100000001b3ull;
  return h;
}

// [SECTION] word lists
std::string normalise(std::string_view w) {
  std::string s;
  for (size_t i = 0; i < w.size(); ++i) {
    if (w.substr(i, 3) == "\u2019") {
      s += '\'';
      i += 2;
      continue;
    }
    char c = w[i];
    s += (c >= 'A' && c <= 'Z') ? char(c - 'A' + 'a') : c;
  }
  size_t b = 0, e = s.size();
  auto punct = [](unsigned char c) { return c < 0x80 && std::ispunct(c); };
  while (b < e && punct((unsigned char)s[b])) ++b;
  while (e > b && punct((unsigned char)s[e - 1])) --e;
  return s.substr(b, e - b);
}

template <size_t N>
bool in_list(std::string_view w, const std::string_view (&list)[N]) {
  return std::find(std::begin(list), std::end(list), w) != std::end(list);
}

// English function words (closed classes: articles, pronouns, prepositions, conjunctions,
// auxiliaries, a few adverbs): they carry no pitch accent in neutral read speech.
constexpr std::string_view kFunction[] = {
    "a",        "an",      "the",     "and",      "or",     "but",        "if",     "then",    "so",
    "as",       "of",      "to",      "in",       "on",     "at",         "by",     "for",     "with",
    "from",     "into",    "onto",    "upon",     "about",  "over",       "under",  "after",   "before",
    "than",     "through", "between", "against",  "during", "without",    "within", "among",   "around",
    "off",      "out",     "up",      "down",     "i",      "me",         "my",     "mine",    "myself",
    "you",      "your",    "yours",   "yourself", "he",     "him",        "his",    "himself", "she",
    "her",      "hers",    "herself", "it",       "its",    "itself",     "we",     "us",      "our",
    "ours",     "they",    "them",    "their",    "theirs", "themselves", "this",   "that",    "these",
    "those",    "who",     "whom",    "whose",    "which",  "what",       "when",   "where",   "why",
    "how",      "is",      "am",      "are",      "was",    "were",       "be",     "been",    "being",
    "have",     "has",     "had",     "having",   "do",     "does",       "did",    "will",    "would",
    "shall",    "should",  "can",     "could",    "may",    "might",      "must",   "there",   "here",
    "also",     "just",    "very",    "too",      "each",   "some",       "any",    "all",     "such",
    "own",      "same",    "other",   "only",     "while",  "because",    "until",  "since",   "though",
    "although", "whether", "yet",     "both",     "either", "once",       "again",  "further", "more",
    "most",     "'s",      "s",       "let",      "oh",     "etc"};
constexpr std::string_view kNegation[] = {
    "no",        "not",     "never",  "none",    "nobody",  "nothing",  "nowhere",
    "neither",   "nor",     "cannot", "can't",   "don't",   "doesn't",  "didn't",
    "isn't",     "aren't",  "wasn't", "weren't", "won't",   "wouldn't", "couldn't",
    "shouldn't", "haven't", "hasn't", "hadn't",  "mustn't", "ain't",    "n't"};
constexpr std::string_view kHesitation[] = {"uh",  "um", "er", "erm", "uhm",
                                            "hmm", "mm", "ah", "eh",  "uh-huh"};
constexpr std::string_view kPositive[] = {
    "good",      "great",     "happy",      "happiness", "love",       "loved",    "lovely",   "loving",
    "wonderful", "beautiful", "nice",       "glad",      "joy",        "joyful",   "fun",      "funny",
    "smile",     "smiled",    "laugh",      "laughed",   "laughter",   "best",     "better",   "excellent",
    "amazing",   "fantastic", "delight",    "delighted", "delightful", "pleasure", "pleased",  "pleasant",
    "enjoy",     "enjoyed",   "friend",     "friends",   "friendly",   "kind",     "warm",     "sweet",
    "thank",     "thanks",    "hope",       "win",       "won",        "success",  "perfect",  "welcome",
    "brilliant", "proud",     "lucky",      "charming",  "bright",     "cheerful", "merry",    "gentle",
    "beloved",   "treasure",  "gift",       "celebrate", "triumph",    "splendid", "glorious", "fine",
    "yes",       "free",      "safe",       "dear",      "darling",    "pretty",   "kiss",     "peace",
    "calm",      "grand",     "marvellous", "marvelous"};
constexpr std::string_view kNegative[] = {
    "bad",      "hard",    "difficult", "pain",    "painful",   "hurt",     "angry",     "anger",
    "hate",     "hated",   "terrible",  "awful",   "horrible",  "sad",      "sorrow",    "fear",
    "afraid",   "danger",  "dangerous", "die",     "died",      "dead",     "death",     "kill",
    "killed",   "wrong",   "worse",     "worst",   "problem",   "struggle", "struggled", "effort",
    "tired",    "heavy",   "push",      "pull",    "fight",     "fought",   "war",       "enemy",
    "cruel",    "fierce",  "grim",      "bitter",  "dark",      "strain",   "sick",      "suffer",
    "suffered", "trouble", "worry",     "worried", "disaster",  "threat",   "attack",    "blood",
    "storm",    "tough",   "harsh",     "grief",   "lost",      "lose",     "fail",      "failed",
    "ugly",     "evil",    "crime",     "guilty",  "desperate", "furious",  "savage",    "hunger",
    "starving", "cold",    "alone",     "weary",   "exhausted", "labor",    "labour",    "toil",
    "grave",    "wounded", "lie",       "lied"};

// [SECTION] F0 analysis (reads F0 only)
struct F0Peak {
  double t = 0;           // seconds
  double st = 0;          // smoothed semitones re 100 Hz
  double prominence = 0;  // semitones above the local register
};

struct F0Analysis {
  std::vector<F0Peak> peaks;        // sorted by time
  std::vector<double> register_st;  // per F0 frame, interpolated over unvoiced frames; empty if none
  double register_median = 0;
  double hop = 0.005;
};

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  size_t k = size_t(q * double(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + long(k), v.end());
  return v[k];
}

F0Analysis analyse_f0(const F0Track& f0) {
  F0Analysis a;
  a.hop = f0.hop_s;
  const long n = long(f0.size());
  std::vector<double> st(size_t(n), NAN);
  long voiced = 0;
  for (long i = 0; i < n; ++i) {
    bool v = f0.f0_hz[size_t(i)] > 0 && (f0.voiced.empty() || f0.voiced[size_t(i)]);
    if (v) st[size_t(i)] = 12.0 * std::log2(double(f0.f0_hz[size_t(i)]) / 100.0), ++voiced;
  }
  if (voiced == 0) return a;
  // 25 ms mean over voiced neighbours: removes frame jitter, keeps accent peaks.
  std::vector<double> sm(size_t(n), NAN);
  for (long i = 0; i < n; ++i) {
    if (std::isnan(st[size_t(i)])) continue;
    double s = 0;
    int c = 0;
    for (long j = std::max(0L, i - 2); j <= std::min(n - 1, i + 2); ++j)
      if (!std::isnan(st[size_t(j)])) s += st[size_t(j)], ++c;
    sm[size_t(i)] = s / c;
  }
  // The local register: the 20th percentile of voiced F0 within +-1 s (a floor that declines
  // with the phrase; peaks stand out of it).
  const long w = std::lround(kRegisterHalfWindowS / f0.hop_s);
  std::vector<double> reg(size_t(n), NAN);
  for (long i = 0; i < n; ++i) {
    if (std::isnan(sm[size_t(i)])) continue;
    std::vector<double> win;
    for (long j = std::max(0L, i - w); j <= std::min(n - 1, i + w); ++j)
      if (!std::isnan(sm[size_t(j)])) win.push_back(sm[size_t(j)]);
    reg[size_t(i)] = percentile(std::move(win), 0.2);
  }
  // Peaks: local maxima within +-60 ms that clear the register, one per 200 ms (highest wins).
  const long pw = std::max(1L, std::lround(kPeakHalfWindowS / f0.hop_s));
  std::vector<F0Peak> cand;
  for (long i = 0; i < n; ++i) {
    if (std::isnan(sm[size_t(i)])) continue;
    bool is_max = true;
    for (long j = std::max(0L, i - pw); j <= std::min(n - 1, i + pw) && is_max; ++j)
      if (j != i && !std::isnan(sm[size_t(j)]) &&
          (sm[size_t(j)] > sm[size_t(i)] || (sm[size_t(j)] == sm[size_t(i)] && j < i)))
        is_max = false;
    double prom = sm[size_t(i)] - reg[size_t(i)];
    if (is_max && prom >= kAccentMinSt) cand.push_back({f0.time_s(size_t(i)), sm[size_t(i)], prom});
  }
  std::stable_sort(cand.begin(), cand.end(),
                   [](const F0Peak& x, const F0Peak& y) { return x.prominence > y.prominence; });
  for (const auto& c : cand) {
    bool close = false;
    for (const auto& p : a.peaks) close = close || std::abs(p.t - c.t) < kPeakMinSepS;
    if (!close) a.peaks.push_back(c);
  }
  std::sort(a.peaks.begin(), a.peaks.end(), [](const F0Peak& x, const F0Peak& y) { return x.t < y.t; });
  // Register on every frame: linear across unvoiced stretches, held at the ends.
  a.register_st.assign(size_t(n), 0.0);
  long prev = -1;
  for (long i = 0; i <= n; ++i) {
    if (i < n && std::isnan(reg[size_t(i)])) continue;
    for (long j = prev + 1; j < i; ++j) {
      if (prev < 0)
        a.register_st[size_t(j)] = reg[size_t(i)];
      else if (i == n)
        a.register_st[size_t(j)] = reg[size_t(prev)];
      else
        a.register_st[size_t(j)] =
            reg[size_t(prev)] + (reg[size_t(i)] - reg[size_t(prev)]) * double(j - prev) / double(i - prev);
    }
    if (i < n) a.register_st[size_t(i)] = reg[size_t(i)], prev = i;
  }
  std::vector<double> voiced_reg;
  for (long i = 0; i < n; ++i)
    if (!std::isnan(reg[size_t(i)])) voiced_reg.push_back(reg[size_t(i)]);
  a.register_median = percentile(voiced_reg, 0.5);
  return a;
}

// [SECTION] curve shapes
double bump(const GestureEvent& e, double t) {
  if (t <= e.onset_s || t >= e.offset_s) return 0.0;
  if (e.oscillation_hz > 0) {
    double u = (t - e.onset_s) / (e.offset_s - e.onset_s);
    return std::sin(2 * kPi * e.oscillation_hz * (t - e.onset_s)) * 0.5 * (1 - std::cos(2 * kPi * u));
  }
  if (t < e.apex_s) return 0.5 * (1 - std::cos(kPi * (t - e.onset_s) / (e.apex_s - e.onset_s)));
  if (t <= e.hold_end_s) return 1.0;
  return 0.5 * (1 + std::cos(kPi * (t - e.hold_end_s) / (e.offset_s - e.hold_end_s)));
}

// Gaussian noise through two one-pole low-pass filters at `cutoff_hz`, scaled to `sd`. (frames)
std::vector<double> lowpass_noise(Rng& rng, long frames, double fps, double cutoff_hz, double sd) {
  std::vector<double> y(size_t(frames), 0.0);
  if (frames <= 0 || sd <= 0) return y;
  const double a = std::exp(-2 * kPi * cutoff_hz / fps);
  // Unit-variance white input: the cascade's output variance is the energy of its impulse response.
  double h1 = 1 - a, h2 = 0, energy = 0;
  for (int k = 0; k < 100000 && (k < 10 || h2 > 1e-12 || h1 > 1e-12); ++k) {
    h2 = a * h2 + (1 - a) * h1;
    energy += h2 * h2;
    h1 *= a;
  }
  const double gain = sd / std::sqrt(energy);
  // Start the filters in their stationary state (burn-in) so the first frames are not quieter.
  double s1 = 0, s2 = 0;
  const long burn = long(5 * fps / std::max(cutoff_hz, 0.05));
  for (long k = -burn; k < frames; ++k) {
    s1 = a * s1 + (1 - a) * rng.normal();
    s2 = a * s2 + (1 - a) * s1;
    if (k >= 0) y[size_t(k)] = s2 * gain;
  }
  return y;
}

struct SpeakerBase {
  const char* name;
  double brow, brow_lead, brow_prob, spont, frown, lid, emph, cheek, tighten, nod, nod_prob, drift, shake,
      shake_hz, tilt, au_noise, rot_noise;
};
constexpr SpeakerBase kStyles[] = {
    // name        brow lead  prob  spont frown lid  emph cheek tight nod   nodp drift  shake shz tilt  aun
    // rotn
    {"neutral", 2.6, 0.15, 0.85, 0.12, 2.2, 1.6, 4.5, 2.0, 1.8, 0.060, 0.7, 0.008, 0.08, 2.2, 0.05, 0.12,
     0.010},
    {"expressive", 3.4, 0.17, 0.95, 0.20, 2.8, 2.2, 4.0, 2.8, 2.2, 0.080, 0.8, 0.012, 0.11, 2.5, 0.07, 0.15,
     0.012},
    {"reserved", 1.8, 0.12, 0.65, 0.05, 1.6, 1.0, 5.5, 1.2, 1.2, 0.035, 0.5, 0.005, 0.05, 2.0, 0.03, 0.08,
     0.006},
    {"nodder", 2.2, 0.14, 0.75, 0.10, 2.0, 1.4, 4.5, 1.8, 1.6, 0.100, 0.95, 0.010, 0.07, 2.3, 0.05, 0.10,
     0.012},
    {"frowner", 2.0, 0.16, 0.80, 0.08, 3.2, 1.4, 4.5, 1.2, 2.8, 0.050, 0.6, 0.008, 0.09, 2.1, 0.04, 0.12,
     0.010},
};

}  // namespace

// [SECTION] public helpers

bool word_in_class(std::string_view word, WordClass cls) {
  const std::string w = normalise(word);
  switch (cls) {
    case WordClass::function:
      return in_list(w, kFunction);
    case WordClass::negation:
      return in_list(w, kNegation) || (w.size() > 3 && w.substr(w.size() - 3) == "n't");
    case WordClass::hesitation:
      return in_list(w, kHesitation);
    case WordClass::positive:
      return in_list(w, kPositive);
    case WordClass::negative:
      return in_list(w, kNegative);
  }
  return false;
}

bool is_content_word(std::string_view word) {
  const std::string w = normalise(word);
  if (w.size() < 2 || w == kPauseWord) return false;
  if (!std::any_of(w.begin(), w.end(), [](unsigned char c) { return std::isalpha(c); })) return false;
  return !word_in_class(w, WordClass::function) && !word_in_class(w, WordClass::negation) &&
         !word_in_class(w, WordClass::hesitation);
}

std::vector<std::string> speaker_styles() {
  std::vector<std::string> out;
  for (const auto& s : kStyles) out.emplace_back(s.name);
  return out;
}

SpeakerStyle make_speaker(std::string_view style, uint64_t speaker_seed) {
  const SpeakerBase* b = nullptr;
  for (const auto& s : kStyles)
    if (style == s.name) b = &s;
  if (!b) {
    std::string names;
    for (const auto& n : speaker_styles()) names += (names.empty() ? "" : ", ") + n;
    throw Error("unknown speaker style '" + std::string(style) + "' (styles: " + names + ")");
  }
  Rng r(stream(speaker_seed, b->name));
  auto j = [&](double v) { return v * r.uniform(0.85, 1.15); };
  SpeakerStyle s;
  s.style = b->name;
  s.speaker_seed = speaker_seed;
  s.brow_raise = j(b->brow);
  s.brow_lead_s = std::clamp(b->brow_lead + r.uniform(-0.03, 0.03), 0.11, 0.19);
  s.brow_hold_s = r.uniform(0.1, 0.25);
  s.outer_brow_ratio = r.uniform(0.65, 0.95);
  s.brow_prob = std::clamp(j(b->brow_prob), 0.0, 1.0);
  s.spontaneous_brow_hz = j(b->spont);
  s.frown = j(b->frown);
  s.lid_raise = j(b->lid);
  s.emphasis_st = j(b->emph);
  s.cheek_raise = j(b->cheek);
  s.lid_tighten = j(b->tighten);
  s.nod_rad = j(b->nod);
  s.nod_prob = std::clamp(j(b->nod_prob), 0.0, 1.0);
  s.drift_rad_per_st = j(b->drift);
  s.shake_rad = j(b->shake);
  s.shake_hz = j(b->shake_hz);
  s.tilt_rad = j(b->tilt);
  s.tilt_right = r.uniform(0.2, 0.8);
  s.au_noise = j(b->au_noise);
  s.rot_noise_rad = j(b->rot_noise);
  const double rest_au[kNumAUs] = {0.3, 0.2, 0.4, 0.3, 0.2, 0.5};
  for (int c = 0; c < kNumAUs; ++c) s.rest[c] = rest_au[c] * r.uniform(0.5, 1.5);
  s.rest[index(Channel::RX)] = r.uniform(-0.05, 0.15);  // head pose relative to the camera
  s.rest[index(Channel::RY)] = r.uniform(-0.08, 0.08);
  s.rest[index(Channel::RZ)] = r.uniform(-0.05, 0.05);
  return s;
}

// [SECTION] the generator

namespace {

// The words that speak (labels other than "" and ","), in order; checks every interval.
std::vector<Interval> speaking_words(const std::vector<Interval>& words_in) {
  std::vector<Interval> words;
  double last_start = -1e300;
  for (const auto& w : words_in) {
    if (!(w.start_s >= 0) || !(w.end_s >= w.start_s))
      throw Error("prosody generator: word '" + w.label + "' has a bad interval [" +
                  std::to_string(w.start_s) + ", " + std::to_string(w.end_s) + "]");
    if (w.start_s < last_start)
      throw Error("prosody generator: words are not in time order at '" + w.label + "'");
    last_start = w.start_s;
    if (!w.label.empty() && w.label != kPauseWord) words.push_back(w);
  }
  return words;
}

// What the rules share: the speaker's style, the options, the gate and jitter random streams (drawn
// from in rule order, so the order of the rules below is part of the output) and the events.
struct Rules {
  const SpeakerStyle& sp;
  const ProsodyGenOptions& opt;
  Rng gate, jit;
  std::vector<GestureEvent>& ev;

  bool chance(double p) { return !opt.noise || gate.uniform() < p; }
  double jitter(double lo, double hi) { return opt.noise ? jit.uniform(lo, hi) : 0.5 * (lo + hi); }
  void add(Channel c, double onset, double apex, double hold_end, double offset, double amp, const char* rule,
           const std::string& word, RuleInput in, double peak = -1, double osc = 0) {
    GestureEvent e{
        c,  onset, apex, std::max(apex, hold_end), std::max(offset, hold_end + 1e-3), amp, rule, word,
        in, peak,  osc};
    ev.push_back(std::move(e));
  }
};

// Rule 1 (words + F0): brow raise on accented content words, onset 100-200 ms before the F0 peak.
// Each F0 peak belongs to one word: the one containing it, else the nearest within 30 ms.
void accent_brows(Rules& R, const std::vector<Interval>& words, const F0Analysis& fa) {
  const SpeakerStyle& sp = R.sp;
  std::vector<long> peak_word(fa.peaks.size(), -1);
  for (size_t p = 0; p < fa.peaks.size(); ++p) {
    double best_d = 0.03 + 1e-9;
    for (size_t i = 0; i < words.size(); ++i) {
      const double t = fa.peaks[p].t;
      const double d =
          t < words[i].start_s ? words[i].start_s - t : (t >= words[i].end_s ? t - words[i].end_s : -1.0);
      if (d < best_d) best_d = d, peak_word[p] = long(i);
      if (d < 0) break;
    }
  }
  for (size_t i = 0; i < words.size(); ++i) {
    const auto& w = words[i];
    if (!is_content_word(w.label)) continue;
    const F0Peak* best = nullptr;
    for (size_t p = 0; p < fa.peaks.size(); ++p)
      if (peak_word[p] == long(i) && (!best || fa.peaks[p].prominence > best->prominence))
        best = &fa.peaks[p];
    if (!best || !R.chance(sp.brow_prob)) continue;
    const double lead = std::clamp(sp.brow_lead_s + R.jitter(-0.02, 0.02), 0.10, 0.20);
    const double gain = std::clamp(0.55 + 0.15 * (best->prominence - kAccentMinSt), 0.55, 1.25);
    const double amp = sp.brow_raise * gain * R.jitter(0.9, 1.1);
    const double hold = sp.brow_hold_s * R.jitter(0.8, 1.2), rel = R.jitter(0.25, 0.4);
    const double on = best->t - lead;
    R.add(Channel::AU01, on, best->t, best->t + hold, best->t + hold + rel, amp, "accent-brow", w.label,
          RuleInput::words_and_f0, best->t);
    R.add(Channel::AU02, on + 0.02, best->t + 0.02, best->t + hold + 0.02, best->t + hold + rel + 0.03,
          amp * sp.outer_brow_ratio, "accent-brow", w.label, RuleInput::words_and_f0, best->t);
  }
}

// Rules 2-4, 6 (words only) on one word; `first_content` and `last_nod` carry across the IPU.
void word_gestures(Rules& R, const Interval& w, bool& first_content, double& last_nod) {
  const SpeakerStyle& sp = R.sp;
  const double s = w.start_s, e = std::max(w.end_s, w.start_s + 0.05);
  const bool neg = word_in_class(w.label, WordClass::negation);
  if (neg || word_in_class(w.label, WordClass::hesitation)) {
    R.add(Channel::AU04, s - 0.1, s + 0.12, e, e + 0.35, sp.frown * R.jitter(0.9, 1.1),
          neg ? "negation-frown" : "hesitation-frown", w.label, RuleInput::words);
  }
  if (neg) {  // a lateral head shake of about two cycles around the negation
    const double on = s - 0.1, off = std::max(e + 0.5, on + 2.0 / sp.shake_hz);
    const double hz = std::round((off - on) * sp.shake_hz) / (off - on);  // whole cycles: ends at rest
    R.add(Channel::RY, on, on, on, off, sp.shake_rad * R.jitter(0.85, 1.15), "negation-shake", w.label,
          RuleInput::words, -1, hz);
  }
  if (word_in_class(w.label, WordClass::positive))
    R.add(Channel::AU06, s - 0.15, s + 0.2, std::max(e, s + 0.2), std::max(e, s + 0.2) + 0.6,
          sp.cheek_raise * R.jitter(0.9, 1.1), "positive-cheek", w.label, RuleInput::words);
  if (word_in_class(w.label, WordClass::negative))
    R.add(Channel::AU07, s - 0.1, s + 0.15, std::max(e, s + 0.15), std::max(e, s + 0.15) + 0.4,
          sp.lid_tighten * R.jitter(0.9, 1.1), "negative-tighten", w.label, RuleInput::words);
  if (is_content_word(w.label)) {
    // Stressed words: the first content word of the IPU and polysyllabic-looking ones.
    size_t letters = normalise(w.label).size();
    const bool stressed = first_content || letters >= 5;
    first_content = false;
    const double apex = s + 0.3 * (e - s);
    if (stressed && apex - last_nod >= 0.35 && R.chance(sp.nod_prob)) {
      R.add(Channel::RX, apex - 0.15, apex, apex + 0.05, apex + 0.35, sp.nod_rad * R.jitter(0.8, 1.2),
            "stress-nod", w.label, RuleInput::words);
      last_nod = apex;
    }
  }
}

// Rules 2-4, 6 per word and rule 8 (words only) per IPU: a roll tilt at the IPU's end, released
// into the pause. IPUs from the word timings (MODEL.md's 0.2 s threshold).
void word_rules(Rules& R, const std::vector<Interval>& words) {
  std::vector<std::pair<size_t, size_t>> ipus;  // [first, last] word indices
  for (size_t i = 0; i < words.size(); ++i) {
    if (i == 0 || words[i].start_s - words[i - 1].end_s > kIpuGapS) ipus.push_back({i, i});
    ipus.back().second = i;
  }
  double last_nod = -1e9;
  for (size_t ip = 0; ip < ipus.size(); ++ip) {
    bool first_content = true;
    for (size_t i = ipus[ip].first; i <= ipus[ip].second; ++i)
      word_gestures(R, words[i], first_content, last_nod);
    const auto& lw = words[ipus[ip].second];
    const double end = std::max(lw.end_s, lw.start_s + 0.05);
    const double side = (R.opt.noise ? R.gate.uniform() < R.sp.tilt_right : (ip % 2 == 0)) ? 1.0 : -1.0;
    R.add(Channel::RZ, std::max(lw.start_s, end - 0.4), end, end + 0.1, end + 0.7,
          side * R.sp.tilt_rad * R.jitter(0.8, 1.2), "ipu-end-tilt", lw.label, RuleInput::words);
  }
}

// Rule 5 (F0 only): upper-lid raise on emphatic F0 peaks, whatever the words.
void emphasis_lids(Rules& R, const F0Analysis& fa) {
  for (const auto& p : fa.peaks) {
    if (p.prominence < R.sp.emphasis_st) continue;
    const double gain = std::clamp(0.6 + (p.prominence - R.sp.emphasis_st) / 3.0, 0.6, 1.3);
    R.add(Channel::AU05, p.t - 0.12, p.t, p.t + 0.08, p.t + 0.38, R.sp.lid_raise * gain * R.jitter(0.9, 1.1),
          "emphasis-lid", "", RuleInput::f0, p.t);
  }
}

// Base rate (no input): spontaneous brow flashes while speaking, on their own random stream.
void spontaneous_brows(Rules& R, const std::vector<Interval>& words, uint64_t seed) {
  const SpeakerStyle& sp = R.sp;
  if (!R.opt.noise || words.empty() || !(sp.spontaneous_brow_hz > 0)) return;
  Rng r(stream(seed, "spontaneous"));
  double t = words.front().start_s;
  while (true) {
    t += -std::log(std::max(r.uniform(), 1e-12)) / sp.spontaneous_brow_hz;
    if (t >= words.back().end_s) break;
    const double amp = sp.brow_raise * r.uniform(0.3, 0.6);
    R.add(Channel::AU01, t - 0.12, t, t + 0.1, t + 0.4, amp, "spontaneous-brow", "", RuleInput::none);
    R.add(Channel::AU02, t - 0.1, t + 0.02, t + 0.12, t + 0.42, amp * sp.outer_brow_ratio, "spontaneous-brow",
          "", RuleInput::none);
  }
}

// The gestures per frame and channel, [frames][C]: AUs take the strongest gesture at each frame
// (gestures of one muscle do not add up); rotations add up (nod + shake + tilt).
std::vector<double> gesture_frames(const std::vector<GestureEvent>& ev, long frames, double fps) {
  std::vector<double> peak(size_t(frames) * kNumChannels, 0.0);
  for (const auto& e : ev) {
    const int c = index(e.channel);
    const long k0 = std::max(0L, long(std::floor(e.onset_s * fps))),
               k1 = std::min(frames - 1, long(std::ceil(e.offset_s * fps)));
    for (long k = k0; k <= k1; ++k) {
      const double v = e.amplitude * bump(e, double(k) / fps);
      double& slot = peak[size_t(k) * kNumChannels + size_t(c)];
      if (is_au(e.channel))
        slot = std::max(slot, v);
      else
        slot += v;
    }
  }
  return peak;
}

// Rule 7 (F0 only): RX drift with the F0 register per frame: higher register, head up (negative
// RX), through a 0.6 s moving average (the head follows the register slowly).
std::vector<double> register_drift(const F0Analysis& fa, const SpeakerStyle& sp, long frames, double fps) {
  std::vector<double> drift(size_t(frames), 0.0);
  if (fa.register_st.empty()) return drift;
  const long n = long(fa.register_st.size());
  for (long k = 0; k < frames; ++k) {
    long i = std::clamp(long(std::lround(double(k) / fps / fa.hop)), 0L, n - 1);
    drift[size_t(k)] = -sp.drift_rad_per_st * (fa.register_st[size_t(i)] - fa.register_median);
  }
  const long half = std::max(1L, long(0.3 * fps));
  std::vector<double> sm(drift.size());
  for (long k = 0; k < frames; ++k) {
    double s = 0;
    long c = 0;
    for (long j = std::max(0L, k - half); j <= std::min(frames - 1, k + half); ++j)
      s += drift[size_t(j)], ++c;
    sm[size_t(k)] = s / double(c);
  }
  return sm;
}

// Synthesis: rest + gestures + drift (RX) + noise (AU: 1.5 Hz; rotations: 0.3 Hz sway and 3 Hz
// tremor), AUs clipped to OpenFace's 0..5.
void synthesise(Curves& cv, const std::vector<double>& peak, const std::vector<double>& drift,
                const SpeakerStyle& sp, uint64_t seed, const ProsodyGenOptions& opt, long frames) {
  cv.values.resize(frames, kNumChannels);
  for (long k = 0; k < frames; ++k)
    for (int c = 0; c < kNumChannels; ++c) cv.values(k, c) = float(sp.rest[c]);
  Rng noise_rng(stream(seed ^ (sp.speaker_seed * 0x9e3779b97f4a7c15ull), "noise"));
  for (int c = 0; c < kNumChannels; ++c) {
    const Channel ch = channel_at(c);
    std::vector<double> nz;
    if (opt.noise) {
      if (is_au(ch)) {
        nz = lowpass_noise(noise_rng, frames, opt.fps, 1.5, sp.au_noise);
      } else {
        auto sway = lowpass_noise(noise_rng, frames, opt.fps, 0.3, sp.rot_noise_rad);
        auto tremor = lowpass_noise(noise_rng, frames, opt.fps, 3.0, 0.2 * sp.rot_noise_rad);
        nz.resize(size_t(frames));
        for (long k = 0; k < frames; ++k) nz[size_t(k)] = sway[size_t(k)] + tremor[size_t(k)];
      }
    }
    for (long k = 0; k < frames; ++k) {
      double v = sp.rest[c] + peak[size_t(k) * kNumChannels + size_t(c)];
      if (ch == Channel::RX) v += drift[size_t(k)];
      if (opt.noise) v += nz[size_t(k)];
      if (is_au(ch)) v = std::clamp(v, 0.0, 5.0);
      cv.values(k, c) = float(v);
    }
  }
}

}  // namespace

ProsodyGen generate_visual_prosody(const std::vector<Interval>& words_in, const F0Track& f0,
                                   const SpeakerStyle& sp, uint64_t seed, const ProsodyGenOptions& opt) {
  if (!(opt.fps > 0 && opt.fps <= 1000)) throw Error("prosody generator: fps must be in (0, 1000]");
  if (!(f0.hop_s > 0) && f0.size() > 0) throw Error("prosody generator: F0 hop must be positive");
  if (!f0.voiced.empty() && f0.voiced.size() != f0.f0_hz.size())
    throw Error("prosody generator: F0 track has " + std::to_string(f0.f0_hz.size()) + " values but " +
                std::to_string(f0.voiced.size()) + " voicing flags");
  const std::vector<Interval> words = speaking_words(words_in);
  double duration = opt.duration_s;
  if (duration <= 0) {
    duration = double(f0.size()) * f0.hop_s;
    if (!words.empty()) duration = std::max(duration, words.back().end_s + 0.5);
  }
  if (duration > 4 * 3600.0)
    throw Error("prosody generator: duration of " + std::to_string(duration) + " s is absurd");
  const long frames = std::max(1L, long(std::ceil(duration * opt.fps - 1e-9)));

  ProsodyGen out;
  const F0Analysis fa = analyse_f0(f0);
  Rules rules{sp, opt, Rng(stream(seed, "gate")), Rng(stream(seed, "jitter")), out.events};
  accent_brows(rules, words, fa);
  word_rules(rules, words);
  emphasis_lids(rules, fa);
  spontaneous_brows(rules, words, seed);

  Curves& cv = out.curves;
  cv.fps = opt.fps;
  cv.synthetic = true;
  cv.source = std::string("synthetic:") + kProsodyGeneratorName + " style=" + sp.style +
              " speaker=" + std::to_string(sp.speaker_seed) + " seed=" + std::to_string(seed);
  synthesise(cv, gesture_frames(out.events, frames, opt.fps), register_drift(fa, sp, frames, opt.fps), sp,
             seed, opt, frames);
  std::stable_sort(out.events.begin(), out.events.end(),
                   [](const GestureEvent& a, const GestureEvent& b) { return a.onset_s < b.onset_s; });
  return out;
}

}  // namespace upperface
