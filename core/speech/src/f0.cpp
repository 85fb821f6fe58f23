// pYIN-style F0 tracker: FFT-based YIN CMND candidates, beta-prior probabilities, Viterbi path.
#include "upperface/speech/f0.hpp"

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <complex>
#include <fstream>
#include <numbers>
#include <numeric>
#include <string>
#include <unsupported/Eigen/FFT>

#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/speech/audio.hpp"

namespace upperface {

namespace {

constexpr int kMaxCandidates = 6;       // troughs kept per frame (the most probable ones)
constexpr int kThresholds = 100;        // YIN thresholds 0.01, 0.02, ..., 1.00 (pYIN)
constexpr double kNoTroughProb = 0.01;  // pYIN: mass given to the global minimum when no trough passes
constexpr float kSilentDb = -100.0f;    // frames below this (dB re full scale) have no pitch

// Cumulative beta prior over the YIN thresholds: cum[k] = P(threshold <= k / 100).
std::array<double, kThresholds + 1> beta_cumulative(double a, double b) {
  std::array<double, kThresholds + 1> cum{};
  double total = 0;
  std::array<double, kThresholds> w{};
  for (int k = 0; k < kThresholds; ++k) {
    const double s = (k + 1) / double(kThresholds);
    w[size_t(k)] = s >= 1.0 ? 0.0 : std::pow(s, a - 1) * std::pow(1 - s, b - 1);
    total += w[size_t(k)];
  }
  for (int k = 0; k < kThresholds; ++k) cum[size_t(k) + 1] = cum[size_t(k)] + w[size_t(k)] / total;
  return cum;
}

// Per-frame YIN analysis over a frame b[0, L), L = W + tau_max + 2, centred on the frame time.
// d(tau) = sum_{j < L - tau} (b[j] - b[j + tau])^2 pairs samples symmetrically about the centre
// for every lag (the fixed-window form of YIN drifts by tau / 2), so the estimate belongs to
// the frame's own time. Its cross term is the autocorrelation IFFT(|FFT(b)|^2), zero-padded to
// N >= L + tau_max + 1 so that no lag wraps around.
class Yin {
 public:
  Yin(int window, int tau_max) : tmax_(tau_max), span_(window + tau_max + 2) {
    n_ = 1;
    while (n_ < span_ + tau_max + 1) n_ *= 2;
    fft_.SetFlag(Eigen::FFT<float>::HalfSpectrum);
    fft_.SetFlag(Eigen::FFT<float>::Unscaled);
    b_.assign(size_t(n_), 0.0f);
    fb_.resize(size_t(n_ / 2 + 1));
    r_.resize(size_t(n_));
    cs_.resize(size_t(span_ + 1));
    cmnd_.resize(size_t(tau_max + 2));
  }
  int span() const { return span_; }
  float* frame() { return b_.data(); }  // fill b[0, span) before analyse(); the rest stays 0

  // CMND d'(tau) for tau in [0, tau_max + 1]; cmnd()[tau].
  const std::vector<float>& analyse() {
    fft_.fwd(fb_.data(), b_.data(), n_);
    for (auto& z : fb_) z = std::norm(z);
    fft_.inv(r_.data(), fb_.data(), n_);
    const double scale = 1.0 / n_;
    cs_[0] = 0;
    for (int j = 0; j < span_; ++j)
      cs_[size_t(j) + 1] = cs_[size_t(j)] + double(b_[size_t(j)]) * b_[size_t(j)];
    const double total = cs_[size_t(span_)];
    double running = 0;
    cmnd_[0] = 1.0f;
    for (int tau = 1; tau <= tmax_ + 1; ++tau) {
      const double energy = cs_[size_t(span_ - tau)] + (total - cs_[size_t(tau)]);
      // At lags longer than the window the pairs skip the middle of the frame; if that is where
      // the energy is (a click, a burst), the lag holds no evidence: score it as uncorrelated.
      const double expected = 2.0 * total * double(span_ - tau) / span_;
      const double d =
          energy < 0.3 * expected ? expected : std::max(0.0, energy - 2.0 * r_[size_t(tau)] * scale);
      running += d;
      cmnd_[size_t(tau)] = running > 1e-12 * (energy + 1e-30) * tau ? float(d * tau / running) : 1.0f;
    }
    return cmnd_;
  }

 private:
  int tmax_, span_, n_;
  Eigen::FFT<float> fft_;
  std::vector<float> b_, r_;
  std::vector<std::complex<float>> fb_;
  std::vector<double> cs_;
  std::vector<float> cmnd_;
};

// Decimation for the analysis only: a polyphase windowed-sinc low-pass (cut-off at 0.4 of the new
// rate, Blackman window over +-12 output samples) for rational rate ratios L/M with few phases.
// It does the job of libsamplerate's fastest converter at about a fifth of its cost, which was
// half of the tracker's time; it needs no more (F0 and its first harmonics sit far below the band
// edge). Output sample n is at input time n * M / L, as libsamplerate's (no delay).
// Returns false (and leaves `out` alone) when the ratio needs too many phases.
bool decimate(const Audio& in, int rate, Audio& out) {
  const int g = std::gcd(in.sample_rate, rate);
  const long up = rate / g, down = in.sample_rate / g;  // output n <-> input n * down / up
  if (up > 1024 || rate >= in.sample_rate) return false;
  const double step = double(down) / double(up);  // input samples per output sample
  const int half = int(std::ceil(12.0 * step));   // kernel half-width in input samples
  const double fc = 0.4 * rate / in.sample_rate;  // cut-off, cycles per input sample
  const int taps = 2 * half;
  // table[p][j]: kernel at input offset (j - half + 1) - p / up, for phase p.
  std::vector<float> table(size_t(up) * size_t(taps));
  for (long p = 0; p < up; ++p) {
    double sum = 0;
    for (int j = 0; j < taps; ++j) {
      const double t = double(j - half + 1) - double(p) / double(up);
      const double w = std::abs(t) >= half ? 0.0
                                           : 0.42 + 0.5 * std::cos(std::numbers::pi * t / half) +
                                                 0.08 * std::cos(2 * std::numbers::pi * t / half);
      const double x = 2 * fc * t;
      const double sinc = std::abs(x) < 1e-12 ? 1.0 : std::sin(std::numbers::pi * x) / (std::numbers::pi * x);
      table[size_t(p) * size_t(taps) + size_t(j)] = float(2 * fc * sinc * w);
      sum += 2 * fc * sinc * w;
    }
    for (int j = 0; j < taps; ++j) table[size_t(p) * size_t(taps) + size_t(j)] /= float(sum);  // unit DC gain
  }
  const long n_in = long(in.samples.size());
  const long n_out = long(std::llround(double(n_in) * double(up) / double(down)));
  out.sample_rate = rate;
  out.samples.assign(size_t(n_out), 0.0f);
  const float* x = in.samples.data();
  for (long n = 0; n < n_out; ++n) {
    const long pos = n * down;  // input time of output n, in units of 1 / up samples
    const long c = pos / up, p = pos % up;
    const float* h = &table[size_t(p) * size_t(taps)];
    const long k0 = c - half + 1;
    float acc = 0;
    if (k0 >= 0 && k0 + taps <= n_in) {
      for (int j = 0; j < taps; ++j) acc += x[k0 + j] * h[j];
    } else {
      for (int j = 0; j < taps; ++j)
        if (k0 + j >= 0 && k0 + j < n_in) acc += x[k0 + j] * h[j];
    }
    out.samples[size_t(n)] = acc;
  }
  return true;
}

struct Trough {
  float tau, value;
};

}  // namespace

namespace {

// The analysis signal: the audio at no more than analysis_rate (the fastest sinc converter keeps
// 80 % of the band, far above F0). Points into `audio` or holds the converted copy in `low`.
const Audio& analysis_audio(const Audio& audio, const F0Options& o, Audio& low) {
  if (audio.sample_rate <= o.analysis_rate) return audio;
  if (!decimate(audio, o.analysis_rate, low))
    low = resample(audio, o.analysis_rate, ResampleQuality::kFastest);
  return low;
}

// Frame t's centre in samples of the analysis signal.
struct FrameClock {
  double hop_s;
  int fs;
  long centre(long t) const { return long(std::lround(double(t) * hop_s * fs)); }
};

// Loudness per frame (mean square over the integration window around the centre: short, so it
// follows onsets), and a robust reference level: a high percentile of the non-silent frames
// rather than the maximum, so that one click or bump does not make all the speech "quiet".
std::vector<float> frame_levels_db(const std::vector<float>& x, const FrameClock& clock, long n_frames,
                                   int window, double percentile, float& ref_db) {
  const long n_samples = long(x.size());
  std::vector<float> level_db(static_cast<size_t>(n_frames));
  std::vector<float> audible;
  for (long t = 0; t < n_frames; ++t) {
    const long lo = std::max(0L, clock.centre(t) - window / 2),
               hi = std::min(n_samples, clock.centre(t) + window / 2);
    double e = 0;
    for (long k = lo; k < hi; ++k) e += double(x[size_t(k)]) * x[size_t(k)];
    level_db[size_t(t)] = float(10.0 * std::log10(e / window + 1e-12));
    if (level_db[size_t(t)] > kSilentDb) audible.push_back(level_db[size_t(t)]);
  }
  ref_db = 0;
  if (!audible.empty()) {
    auto at = audible.begin() + long(double(audible.size() - 1) * percentile / 100.0);
    std::nth_element(audible.begin(), at, audible.end());
    ref_db = *at;
  }
  return level_db;
}

// The pitch candidates of every frame (flat, kMaxCandidates slots): frequency and log-probability,
// and the log-probability of the frame being unvoiced.
struct Candidates {
  std::vector<float> hz, lp;
  std::vector<uint8_t> n;
  std::vector<float> unvoiced_lp;
};

// One voiced frame's candidates from YIN's difference function `d` (pYIN: trough j is YIN's choice
// for thresholds in (v_j, min_{i<j} v_i]). Returns the probability mass of the candidates kept.
template <class PriorLe>
double frame_candidates(const std::vector<float>& d, int tau_min, int tau_max, int fs, const F0Options& o,
                        const PriorLe& prior_le, std::vector<Trough>& troughs,
                        std::vector<std::pair<float, float>>& scored, Candidates& c, long t) {
  troughs.clear();
  for (int tau = tau_min; tau <= tau_max; ++tau) {
    if (d[size_t(tau)] < d[size_t(tau) - 1] && d[size_t(tau)] <= d[size_t(tau) + 1]) {
      const double l = d[size_t(tau) - 1], m = d[size_t(tau)], r = d[size_t(tau) + 1];
      const double den = l - 2 * m + r;
      double delta = den > 0 ? 0.5 * (l - r) / den : 0.0;
      delta = std::clamp(delta, -1.0, 1.0);
      troughs.push_back({float(tau + delta), float(m - 0.25 * (l - r) * delta)});
    }
  }
  scored.clear();  // (prob, hz)
  double running_min = 2.0;
  int argmin = -1;
  for (size_t j = 0; j < troughs.size(); ++j) {
    const double v = troughs[j].value;
    const double p = running_min > v ? prior_le(running_min) - prior_le(v) : 0.0;
    if (v < running_min) {
      running_min = v;
      argmin = int(j);
    }
    scored.push_back({float(p), float(fs / troughs[j].tau)});
  }
  if (argmin >= 0) scored[size_t(argmin)].first += float(kNoTroughProb * prior_le(running_min));
  std::sort(scored.begin(), scored.end(), [](auto& p, auto& q) { return p.first > q.first; });
  double voiced_p = 0;
  int n = 0;
  for (const auto& [p, hz] : scored) {
    if (n == kMaxCandidates || p < 1e-5f) break;
    if (hz < o.min_hz || hz > o.max_hz) continue;
    c.hz[size_t(t) * kMaxCandidates + size_t(n)] = hz;
    c.lp[size_t(t) * kMaxCandidates + size_t(n)] = float(std::log(p) + o.voiced_bias);
    voiced_p += p;
    ++n;
  }
  c.n[size_t(t)] = uint8_t(n);
  return voiced_p;
}

// Viterbi over (candidates + unvoiced) per frame into `out`. Scores are log-probabilities (higher
// is better).
void viterbi(const Candidates& cd, const F0Options& o, long n_frames, F0Track& out) {
  constexpr int U = kMaxCandidates;  // slot of the unvoiced state
  std::vector<int8_t> back(size_t(n_frames) * (kMaxCandidates + 1), -1);
  std::array<double, kMaxCandidates + 1> prev{}, cur{};
  prev.fill(-1e300);
  prev[U] = 0;
  int prev_n = 0;
  const float* prev_hz = nullptr;
  for (long t = 0; t < n_frames; ++t) {
    const int n = cd.n[size_t(t)];
    const float* hz = &cd.hz[size_t(t) * kMaxCandidates];
    const float* lp = &cd.lp[size_t(t) * kMaxCandidates];
    int8_t* bp = &back[size_t(t) * (kMaxCandidates + 1)];
    cur.fill(-1e300);
    for (int c = 0; c < n; ++c) {
      double best = prev[U] - o.switch_cost;
      int8_t arg = U;
      for (int k = 0; k < prev_n; ++k) {
        const double sc = prev[size_t(k)] - o.jump_cost * std::abs(std::log2(hz[c] / prev_hz[k]));
        if (sc > best) best = sc, arg = int8_t(k);
      }
      cur[size_t(c)] = best + lp[c];
      bp[c] = arg;
    }
    double best = prev[U];
    int8_t arg = U;
    for (int k = 0; k < prev_n; ++k)
      if (prev[size_t(k)] - o.switch_cost > best) best = prev[size_t(k)] - o.switch_cost, arg = int8_t(k);
    cur[U] = best + cd.unvoiced_lp[size_t(t)];
    bp[U] = arg;
    prev = cur;
    prev_n = n;
    prev_hz = hz;
  }
  int state = U;
  for (int k = 0; k < prev_n; ++k)
    if (prev[size_t(k)] > prev[size_t(state)]) state = k;
  for (long t = n_frames - 1; t >= 0; --t) {
    if (state != U) {
      out.f0_hz[size_t(t)] = cd.hz[size_t(t) * kMaxCandidates + size_t(state)];
      out.voiced[size_t(t)] = 1;
    }
    state = back[size_t(t) * (kMaxCandidates + 1) + size_t(state)];
  }
}

}  // namespace

F0Track track_f0(const Audio& audio, const F0Options& o, const Progress& progress) {
  if (audio.sample_rate <= 0 || audio.samples.empty()) throw Error("track_f0: the audio is empty");
  if (!(o.hop_s > 0) || !(o.min_hz > 0) || !(o.max_hz > o.min_hz) || !(o.window_s > 0))
    throw Error("track_f0: need hop > 0 and 0 < min_hz < max_hz");
  if (o.analysis_rate < 4 * o.max_hz) throw Error("track_f0: analysis rate too low for max_hz");

  Audio low;
  const Audio& src = analysis_audio(audio, o, low);
  const int fs = src.sample_rate;
  if (fs < 4 * o.max_hz)
    throw Error("track_f0: a sample rate of " + std::to_string(fs) + " Hz is too low for max_hz " +
                std::to_string(o.max_hz));
  const std::vector<float>& x = src.samples;
  const long n_samples = long(x.size());

  const int tau_min = std::max(2, int(std::floor(fs / o.max_hz)));
  const int tau_max = int(std::ceil(fs / o.min_hz));
  const int window = std::max(8, int(std::lround(o.window_s * fs)));
  Yin yin(window, tau_max);
  const int span = yin.span();
  const int half = span / 2;  // the frame centre sits at b[half]

  F0Track out;
  out.hop_s = o.hop_s;
  const long n_frames = long(std::floor(audio.duration_s() / o.hop_s + 1e-9)) + 1;
  out.f0_hz.assign(size_t(n_frames), 0.0f);
  out.voiced.assign(size_t(n_frames), 0);

  const FrameClock clock{o.hop_s, fs};
  float ref_db = 0;
  const std::vector<float> level_db = frame_levels_db(x, clock, n_frames, window, o.level_percentile, ref_db);

  const auto cum = beta_cumulative(o.beta_a, o.beta_b);
  auto prior_le = [&](double v) {  // P(threshold <= v)
    const int k = int(std::floor(v * kThresholds + 1e-9));
    return k <= 0 ? 0.0 : k >= kThresholds ? 1.0 : cum[size_t(k)];
  };

  Candidates cd;
  cd.hz.resize(size_t(n_frames) * kMaxCandidates);
  cd.lp.resize(size_t(n_frames) * kMaxCandidates);
  cd.n.assign(size_t(n_frames), 0);
  cd.unvoiced_lp.resize(size_t(n_frames));
  std::vector<Trough> troughs;
  std::vector<std::pair<float, float>> scored;
  for (long t = 0; t < n_frames; ++t) {
    if ((t & 4095) == 0) {
      if (progress.stop_requested()) throw Interrupted{};
      progress(t, n_frames, "F0");
    }
    float* b = yin.frame();
    const long s = clock.centre(t) - half;
    for (int j = 0; j < span; ++j) {
      const long k = s + j;
      b[j] = (k >= 0 && k < n_samples) ? x[size_t(k)] : 0.0f;
    }
    double voiced_p = 0;
    const float rel_db = level_db[size_t(t)] - ref_db;
    if (level_db[size_t(t)] > kSilentDb)
      voiced_p = frame_candidates(yin.analyse(), tau_min, tau_max, fs, o, prior_le, troughs, scored, cd, t);
    double ulp = std::log(std::max(1e-6, 1.0 - std::min(voiced_p, 1.0)));
    if (rel_db < o.silence_rel_db) ulp += o.silence_cost * (o.silence_rel_db - rel_db);
    cd.unvoiced_lp[size_t(t)] = float(ulp);
  }
  viterbi(cd, o, n_frames, out);
  progress(n_frames, n_frames, "F0");
  return out;
}

std::vector<float> interpolate_f0(const F0Track& track, double min_hz, double max_hz) {
  const size_t n = track.size();
  std::vector<float> out(n, float(min_hz));
  auto clip = [&](float v) { return float(std::clamp(double(v), min_hz, max_hz)); };
  long last = -1;  // previous voiced frame
  for (size_t i = 0; i < n; ++i) {
    if (!track.voiced[i] || !(track.f0_hz[i] > 0)) continue;
    const float v = clip(track.f0_hz[i]);
    out[i] = v;
    if (last < 0) {
      for (size_t k = 0; k < i; ++k) out[k] = v;  // held before the first voiced frame
    } else {
      const float a = out[size_t(last)];
      for (size_t k = size_t(last) + 1; k < i; ++k)
        out[k] = a + (v - a) * float(k - size_t(last)) / float(i - size_t(last));
    }
    last = long(i);
  }
  if (last >= 0)
    for (size_t k = size_t(last) + 1; k < n; ++k) out[k] = out[size_t(last)];  // held after the last
  return out;
}

std::vector<float> normalise_f0(const std::vector<float>& hz) {
  NormParams p;
  p.f0_min_hz = kF0MinHz;
  p.f0_max_hz = kF0MaxHz;
  std::vector<float> out(hz.size());
  for (size_t i = 0; i < hz.size(); ++i) out[i] = float(normalise_f0(hz[i], p));
  return out;
}

std::vector<float> voiced_f0_hz(const F0Track& track) {
  std::vector<float> out;
  for (size_t i = 0; i < track.size(); ++i)
    if (track.voiced[i] && track.f0_hz[i] > 0) out.push_back(track.f0_hz[i]);
  return out;
}

double f0_reference_hz(const F0Track& track) { return f0_reference_hz(voiced_f0_hz(track)); }

std::vector<float> read_f0_reference(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw FileError(path, std::filesystem::exists(path) ? "cannot open" : "no such file");
  std::vector<float> out;
  std::string line;
  long no = 0;
  while (std::getline(in, line)) {
    ++no;
    while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t'))
      line.pop_back();
    size_t b = line.find_first_not_of(" \t");
    if (b == std::string::npos) continue;  // blank line
    double v = 0;
    auto [p, ec] = std::from_chars(line.data() + b, line.data() + line.size(), v);
    if (ec != std::errc() || p != line.data() + line.size() || !std::isfinite(v) || v < 0)
      throw FileError(
          path, "line " + std::to_string(no) + ": expected a non-negative F0 in Hz, got '" + line + "'");
    out.push_back(float(v));
  }
  if (out.empty()) throw FileError(path, "no F0 values (empty file)");
  return out;
}

F0Errors& F0Errors::operator+=(const F0Errors& o) {
  frames += o.frames;
  both_voiced += o.both_voiced;
  gross += o.gross;
  voicing_wrong += o.voicing_wrong;
  return *this;
}

F0Errors compare_f0(const F0Track& est, const std::vector<float>& ref_hz, double ref_hop_s) {
  F0Errors e;
  for (size_t i = 0; i < ref_hz.size(); ++i) {
    const long k = long(std::lround(double(i) * ref_hop_s / est.hop_s));
    const bool ev = k >= 0 && size_t(k) < est.size() && est.voiced[size_t(k)];
    const bool rv = ref_hz[i] > 0;
    ++e.frames;
    if (ev != rv) ++e.voicing_wrong;
    if (ev && rv) {
      ++e.both_voiced;
      if (std::abs(est.f0_hz[size_t(k)] - ref_hz[i]) > 0.2 * ref_hz[i]) ++e.gross;
    }
  }
  return e;
}

}  // namespace upperface
