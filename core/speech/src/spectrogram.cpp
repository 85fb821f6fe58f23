// Spectrogram columns over Eigen's FFT (the F0 tracker's), the tile cache, and Praat's intensity.
#include "upperface/speech/spectrogram.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <unsupported/Eigen/FFT>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {
constexpr double kRefPowerPa2 = 4e-10;  // (2e-5 Pa)^2, the 0 dB of sound pressure level
constexpr int kMaxSubFrames = 8;

float to_db(double power) {
  return power > 0 ? std::max(kSpectrogramFloorDb, float(10.0 * std::log10(power / kRefPowerPa2)))
                   : kSpectrogramFloorDb;
}
}  // namespace

struct SpectrogramAnalyzer::Fft {
  Eigen::FFT<float> fft;
  std::vector<std::complex<float>> out;
};

SpectrogramAnalyzer::SpectrogramAnalyzer(const Audio& audio, const SpectrogramOptions& options)
    : audio_(audio), opt_(options), fft_(std::make_unique<Fft>()) {
  if (audio.sample_rate <= 0 || audio.samples.empty()) throw Error("spectrogram: the audio is empty");
  if (!(opt_.window_s >= 0.001 && opt_.window_s <= 1.0))
    throw Error("spectrogram: the window length must be 1 ms .. 1 s");
  if (!(opt_.max_hz > 0) || !(opt_.freq_step_hz > 0) || opt_.freq_step_hz > opt_.max_hz)
    throw Error("spectrogram: max_hz must be > 0 and the frequency step in (0, max_hz]");
  // Praat's Sound_to_Spectrogram, step by step: the Gaussian's physical width is twice the
  // effective one; an even number of window samples; the FFT long enough for the window and the
  // requested bins; bands of whole FFT bins (the frequency step becomes a multiple of fs / nfft).
  const double fs = audio.sample_rate, dx = 1.0 / fs;
  const double nyquist = fs / 2;
  const double fmax = std::min(opt_.max_hz, nyquist);
  const double physical = 2.0 * opt_.window_s;
  const int half = std::max(1, int(std::floor(physical / dx)) / 2 - 1);
  const int n = 2 * half;
  half_window_ = half;
  window_.resize(size_t(n));
  double sumsq = 0;
  const double edge = std::exp(-12.0), imid = 0.5 * (n + 1), per_window = physical / dx;
  for (int i = 1; i <= n; ++i) {
    const double phase = (i - imid) / per_window;
    const double v = (std::exp(-48.0 * phase * phase) - edge) / (1.0 - edge);
    window_[size_t(i - 1)] = float(v);
    sumsq += v * v;
  }
  const int wanted = std::max(1, int(std::floor(fmax / opt_.freq_step_hz)));
  nfft_ = 1;
  while (nfft_ < n || nfft_ < 2.0 * wanted * (nyquist / fmax)) nfft_ *= 2;
  half_ = nfft_ / 2 + 1;
  band_ = std::max(1, int(std::floor(opt_.freq_step_hz * dx * nfft_)));
  bin_hz_ = band_ * fs / nfft_;
  bins_ = std::max(1, int(std::floor(fmax / bin_hz_)));
  first_hz_ = 0.5 * (bin_hz_ - fs / nfft_);
  psd_scale_ = 1.0 / (sumsq * band_);
  frame_.assign(size_t(nfft_), 0.0f);
  power_.resize(size_t(half_));
  acc_.resize(size_t(bins_));
  fft_->fft.SetFlag(Eigen::FFT<float>::HalfSpectrum);
  fft_->fft.SetFlag(Eigen::FFT<float>::Unscaled);
  fft_->out.resize(size_t(half_));
}

SpectrogramAnalyzer::~SpectrogramAnalyzer() = default;

void SpectrogramAnalyzer::column_mean(double t, double span, int n, float* db) {
  n = std::clamp(n, 1, kMaxSubFrames);
  std::fill(acc_.begin(), acc_.end(), 0.0);
  const double fs = audio_.sample_rate;
  const long total = long(audio_.samples.size());
  const int w = int(window_.size());
  for (int k = 0; k < n; ++k) {
    const double tk = n == 1 ? t : t - 0.5 * span + (k + 0.5) * span / n;
    // Sample j (0-based) sits at (j + 0.5) / fs, as in Praat; the frame is the window's samples
    // around the two samples on either side of tk.
    const long left = long(std::floor(tk * fs - 0.5));
    const long first = left + 1 - half_window_;
    bool any = false;
    for (int i = 0; i < w; ++i) {
      const long j = first + i;
      const bool in = j >= 0 && j < total;
      frame_[size_t(i)] = in ? audio_.samples[size_t(j)] * window_[size_t(i)] : 0.0f;
      any = any || in;
    }
    if (!any) continue;
    std::fill(frame_.begin() + w, frame_.end(), 0.0f);
    fft_->fft.fwd(fft_->out.data(), frame_.data(), nfft_);
    for (int b = 0; b < half_; ++b) power_[size_t(b)] = double(std::norm(fft_->out[size_t(b)]));
    for (int b = 0; b < bins_; ++b) {
      double p = 0;
      for (int i = b * band_; i < (b + 1) * band_ && i < half_; ++i) p += power_[size_t(i)];
      acc_[size_t(b)] += p * psd_scale_;
    }
  }
  for (int b = 0; b < bins_; ++b) db[b] = to_db(acc_[size_t(b)] / n);
}

void SpectrogramAnalyzer::column(double t, float* db) { column_mean(t, 0.0, 1, db); }

double spectrogram_level_dt(int level) { return 0.001 * std::ldexp(1.0, level); }

int spectrogram_level_for(double seconds_per_pixel) {
  int level = 0;
  while (level < 20 && spectrogram_level_dt(level + 1) <= seconds_per_pixel) ++level;
  return level;
}

SpectrogramTiles::SpectrogramTiles(const Audio& audio, const SpectrogramOptions& options, size_t max_tiles)
    : audio_(audio),
      opt_(options),
      duration_(audio.duration_s()),
      max_tiles_(std::max<size_t>(max_tiles, 4)),
      analyzer_(std::make_unique<SpectrogramAnalyzer>(audio, options)) {
  bins_ = analyzer_->bins();
  bin_hz_ = analyzer_->bin_hz();
}

SpectrogramTiles::~SpectrogramTiles() = default;

namespace {
std::int64_t tile_key(int level, long index) { return (std::int64_t(level) << 48) + std::int64_t(index); }
}  // namespace

std::shared_ptr<const SpectrogramTile> SpectrogramTiles::peek(int level, long index) const {
  std::lock_guard<std::mutex> lock(mu_);
  const auto it = index_.find(tile_key(level, index));
  return it == index_.end() ? nullptr : it->second->second;
}

std::shared_ptr<const SpectrogramTile> SpectrogramTiles::get(int level, long index) {
  const std::int64_t key = tile_key(level, index);
  {
    std::lock_guard<std::mutex> lock(mu_);
    const auto it = index_.find(key);
    if (it != index_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second);
      return it->second->second;
    }
  }
  auto tile = std::make_shared<SpectrogramTile>();
  tile->level = level;
  tile->index = index;
  tile->bins = bins_;
  tile->dt = spectrogram_level_dt(level);
  tile->t0 = double(index) * kSpectrogramTileColumns * tile->dt;
  tile->db.resize(size_t(kSpectrogramTileColumns) * size_t(bins_));
  {
    std::lock_guard<std::mutex> lock(compute_mu_);
    // A column stands for dt seconds: the mean of frames one window length apart (at most 8).
    const int sub = std::clamp(int(std::ceil(tile->dt / opt_.window_s)), 1, kMaxSubFrames);
    for (int c = 0; c < kSpectrogramTileColumns; ++c) {
      const double t = tile->t0 + (c + 0.5) * tile->dt;
      float* out = tile->db.data() + size_t(c) * size_t(bins_);
      if (t - tile->dt > duration_ + opt_.window_s)
        std::fill(out, out + bins_, kSpectrogramFloorDb);
      else
        analyzer_->column_mean(t, tile->dt, sub, out);
    }
  }
  std::lock_guard<std::mutex> lock(mu_);
  const auto it = index_.find(key);
  if (it != index_.end()) return it->second->second;  // another thread was faster
  lru_.emplace_front(key, tile);
  index_[key] = lru_.begin();
  ++computed_;
  while (lru_.size() > max_tiles_) {
    index_.erase(lru_.back().first);
    lru_.pop_back();
  }
  return tile;
}

std::pair<long, long> SpectrogramTiles::tile_range(int level, double t0, double t1) const {
  const double span = kSpectrogramTileColumns * spectrogram_level_dt(level);
  const long last_tile = std::max(0L, long(std::floor(duration_ / span)));
  const long a = std::clamp(long(std::floor(std::max(0.0, t0) / span)), 0L, last_tile);
  const long b = std::clamp(long(std::floor(std::max(0.0, t1) / span)), 0L, last_tile);
  return {a, b};
}

size_t SpectrogramTiles::cached() const {
  std::lock_guard<std::mutex> lock(mu_);
  return lru_.size();
}

long SpectrogramTiles::computed() const {
  std::lock_guard<std::mutex> lock(mu_);
  return computed_;
}

float SpectrogramShading::darkness(float db, double freq_hz) const {
  return darkness_emphasised(double(db) + preemphasis_db(freq_hz));
}

double SpectrogramShading::preemphasis_db(double freq_hz) const {
  return freq_hz > 0 ? preemphasis_db_per_octave * std::log2(freq_hz / 1000.0) : -1e9;
}

float SpectrogramShading::darkness_emphasised(double v) const {
  const double lo = double(max_db) - dynamic_range_db;
  if (!(dynamic_range_db > 0)) return v >= max_db ? 1.0f : 0.0f;
  return float(std::clamp((v - lo) / dynamic_range_db, 0.0, 1.0));
}

float spectrogram_max_db(SpectrogramAnalyzer& a, double duration_s, float preemphasis_db_per_octave,
                         int probes) {
  std::vector<float> col(size_t(a.bins()));
  float best = kSpectrogramFloorDb;
  probes = std::max(1, probes);
  for (int k = 0; k < probes; ++k) {
    a.column((k + 0.5) * duration_s / probes, col.data());
    for (int b = 1; b < a.bins(); ++b) {
      const double pre = preemphasis_db_per_octave * std::log2(a.bin_centre_hz(b) / 1000.0);
      best = std::max(best, float(col[size_t(b)] + pre));
    }
  }
  return best;
}

namespace {
// Modified Bessel function of the first kind, order 0 (power series; converges for every x here).
double bessel_i0(double x) {
  double sum = 1, term = 1;
  const double q = 0.25 * x * x;
  for (int k = 1; k < 200; ++k) {
    term *= q / (double(k) * k);
    sum += term;
    if (term < sum * 1e-16) break;
  }
  return sum;
}
}  // namespace

IntensityTrack compute_intensity(const Audio& audio, const IntensityOptions& opt) {
  if (audio.sample_rate <= 0 || audio.samples.empty()) throw Error("intensity: the audio is empty");
  if (!(opt.min_pitch_hz > 0) || !(opt.time_step_s >= 0))
    throw Error("intensity: the minimum pitch must be > 0 and the time step >= 0");
  const double dx = 1.0 / audio.sample_rate;
  const long nx = long(audio.samples.size());
  const double step = opt.time_step_s > 0 ? opt.time_step_s : 0.8 / opt.min_pitch_hz;
  const double window_dur = 6.4 / opt.min_pitch_hz;
  const double duration = nx * dx;
  if (window_dur > duration)
    throw Error("intensity: the recording (" + std::to_string(duration) + " s) is shorter than the window (" +
                std::to_string(window_dur) + " s at a minimum pitch of " + std::to_string(opt.min_pitch_hz) +
                " Hz)");
  // Praat's Sampled_shortTermAnalysis: frames centred in the sound; sample i at (i + 0.5) dx.
  const long frames = long(std::floor((duration - window_dur) / step)) + 1;
  IntensityTrack out;
  out.dt = step;
  out.t0 = 0.5 * dx + 0.5 * ((nx - 1) * dx - (frames - 1) * step);
  const double half_dur = 0.5 * window_dur;
  const long half_n = long(std::floor(half_dur / dx));
  std::vector<double> w(size_t(2 * half_n + 1));
  for (long i = -half_n; i <= half_n; ++i) {
    const double x = i * dx / half_dur, root = 1 - x * x;
    w[size_t(i + half_n)] = root <= 0 ? 0.0 : bessel_i0((2 * M_PI * M_PI + 0.5) * std::sqrt(root));
  }
  out.db.resize(size_t(frames));
  for (long f = 0; f < frames; ++f) {
    const double mid_t = out.t0 + f * step;
    const long mid = long(std::lround((mid_t - 0.5 * dx) / dx));  // nearest sample
    const long left = std::max(0L, mid - half_n), right = std::min(nx - 1, mid + half_n);
    double mean = 0;
    if (opt.subtract_mean) {
      for (long i = left; i <= right; ++i) mean += audio.samples[size_t(i)];
      mean /= double(right - left + 1);
    }
    double sxw = 0, sw = 0;
    for (long i = left; i <= right; ++i) {
      const double x = audio.samples[size_t(i)] - mean, wi = w[size_t(i - mid + half_n)];
      sxw += x * x * wi;
      sw += wi;
    }
    const double intensity = sw > 0 ? sxw / sw : 0;
    out.db[size_t(f)] = intensity > 0 ? float(10.0 * std::log10(intensity / kRefPowerPa2)) : -300.0f;
  }
  return out;
}

float IntensityTrack::at(double t) const {
  if (db.empty()) return -300.0f;
  const double x = (t - t0) / dt;
  if (x <= 0) return db.front();
  const size_t i = size_t(x);
  if (i + 1 >= db.size()) return db.back();
  const double f = x - double(i);
  return float((1 - f) * db[i] + f * db[i + 1]);
}

}  // namespace upperface
