// Praat-style spectrograms (wide-band and narrow-band), computed column by column and cached as
// tiles, and Praat's intensity curve.
//
//   upperface::SpectrogramAnalyzer a(audio, upperface::kWideBand);     // 5 ms Gaussian, 0-5000 Hz
//   std::vector<float> col(size_t(a.bins()));
//   a.column(1.25, col.data());                                         // dB/Hz at t = 1.25 s
//   upperface::SpectrogramTiles tiles(audio, upperface::kWideBand);
//   auto tile = tiles.get(tiles.level_for(seconds_per_pixel), 3);      // computed once, then cached
//   upperface::IntensityTrack in = upperface::compute_intensity(audio); // dB, Praat's To Intensity
//
// The analysis is Praat's Sound: To Spectrogram with a Gaussian window, step by step: the window
// length L is the Gaussian's effective length and the physical window is 2L long; the FFT is long
// enough for the window and the bins; a bin (band) is a whole number of FFT bins (at 16 kHz and a
// 20 Hz step, one FFT bin of 15.625 Hz); its value is the band's |X|^2 / (sum w^2 * FFT bins per
// band), Praat's power spectral density, in dB re (2e-5 Pa)^2 / Hz with the samples taken as Pa
// (the same numbers as Praat's Get power at). Drawing follows Praat's Spectrogram: Paint: 6 dB/octave
// pre-emphasis about 1000 Hz, and a grey scale from white at (maximum - dynamic range) to black at the
// maximum. Wide-band (5 ms) shows formants and glottal pulses, narrow-band (30 ms) the harmonics.
#pragma once
#include <cstdint>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface {

struct SpectrogramOptions {
  double window_s = 0.005;     // effective Gaussian length (Praat's "window length")
  double max_hz = 5000.0;      // highest frequency analysed (clipped to the Nyquist frequency)
  double freq_step_hz = 20.0;  // spacing of the frequency bins, rounded down to whole FFT bins
};
inline constexpr SpectrogramOptions kWideBand{0.005, 5000.0, 20.0};
inline constexpr SpectrogramOptions kNarrowBand{0.030, 5000.0, 20.0};

// dB value of silence (no power) and of times outside the recording.
inline constexpr float kSpectrogramFloorDb = -100.0f;

// One analyser per thread (it owns FFT buffers). Keeps a reference to `audio`.
class SpectrogramAnalyzer {
 public:
  // Throws Error for an empty audio or options out of range (window 1 ms..1 s, max_hz > 0,
  // freq_step_hz in (0, max_hz]).
  SpectrogramAnalyzer(const Audio& audio, const SpectrogramOptions& options);
  ~SpectrogramAnalyzer();
  SpectrogramAnalyzer(const SpectrogramAnalyzer&) = delete;
  SpectrogramAnalyzer& operator=(const SpectrogramAnalyzer&) = delete;

  int bins() const { return bins_; }  // bin b covers [first + b * bin_hz, first + (b + 1) * bin_hz)
  double bin_hz() const { return bin_hz_; }
  double bin_centre_hz(int b) const { return first_hz_ + b * bin_hz_; }
  double max_hz() const { return bins_ * bin_hz_; }
  const SpectrogramOptions& options() const { return opt_; }
  // Power spectral density (dB/Hz) of the frame centred at t, bins() values into `db`; samples
  // outside the recording count as zero.
  void column(double t, float* db);
  // The mean power of `n` frames spread evenly over [t - span/2, t + span/2], as dB (a column
  // that stands for `span` seconds when zoomed out).
  void column_mean(double t, double span, int n, float* db);

 private:
  struct Fft;
  const Audio& audio_;
  SpectrogramOptions opt_;
  int bins_ = 0, nfft_ = 0, half_ = 0, band_ = 1, half_window_ = 0;
  double bin_hz_ = 0, first_hz_ = 0, psd_scale_ = 0;
  std::vector<float> window_, frame_;
  std::vector<double> power_, acc_;
  std::unique_ptr<Fft> fft_;
};

// A block of kSpectrogramTileColumns columns at one zoom level: column c of tile i of level L is
// at t = (i * kSpectrogramTileColumns + c + 0.5) * spectrogram_level_dt(L).
inline constexpr int kSpectrogramTileColumns = 256;
struct SpectrogramTile {
  int level = 0;
  long index = 0;
  int bins = 0;
  double t0 = 0, dt = 0;  // start time of the tile, seconds per column
  std::vector<float> db;  // [columns][bins], column-major in time: db[c * bins + b]
  float at(int column, int bin) const { return db[size_t(column) * size_t(bins) + size_t(bin)]; }
};

// Level L columns are 2^L ms apart.
double spectrogram_level_dt(int level);
// The finest level whose columns are no closer than `seconds_per_pixel` (one column per pixel or
// more), 0 for very close zooms, at most 20.
int spectrogram_level_for(double seconds_per_pixel);

// Tiles computed on demand and kept in a least-recently-used cache of `max_tiles`. get() is
// thread-safe: the viewer computes on a worker thread and draws from the UI thread (peek()).
class SpectrogramTiles {
 public:
  SpectrogramTiles(const Audio& audio, const SpectrogramOptions& options, size_t max_tiles = 192);
  ~SpectrogramTiles();
  const SpectrogramOptions& options() const { return opt_; }
  int bins() const { return bins_; }
  double bin_hz() const { return bin_hz_; }
  double bin_centre_hz(int b) const { return analyzer_->bin_centre_hz(b); }
  double duration_s() const { return duration_; }
  // The tile, computing it if needed (each column the mean of up to 8 frames over its span).
  std::shared_ptr<const SpectrogramTile> get(int level, long index);
  // The tile if cached, else null (never computes).
  std::shared_ptr<const SpectrogramTile> peek(int level, long index) const;
  // Tiles of a level covering [t0, t1] (indices clipped to the recording).
  std::pair<long, long> tile_range(int level, double t0, double t1) const;
  size_t cached() const;
  long computed() const;  // tiles computed so far (misses)

 private:
  const Audio& audio_;
  SpectrogramOptions opt_;
  int bins_ = 0;
  double bin_hz_ = 0, duration_ = 0;
  size_t max_tiles_;
  mutable std::mutex mu_;
  std::mutex compute_mu_;  // one analyser, used by one thread at a time
  std::unique_ptr<SpectrogramAnalyzer> analyzer_;
  std::list<std::pair<std::int64_t, std::shared_ptr<const SpectrogramTile>>> lru_;  // front: newest
  std::map<std::int64_t, decltype(lru_)::iterator> index_;
  long computed_ = 0;
};

// Praat's painting of a spectrogram value: 0 (white) at or below max_db - dynamic_range_db, 1
// (black) at max_db, linear in dB between; pre-emphasis adds preemphasis_db_per_octave * log2(f /
// 1000 Hz) to the value first (Praat's default 6 dB/octave).
struct SpectrogramShading {
  float max_db = 0;
  float dynamic_range_db = 50;
  float preemphasis_db_per_octave = 6;
  float darkness(float db, double freq_hz) const;
  // The two steps of darkness(), for shading many values of one frequency: the pre-emphasis at
  // freq_hz (dB), and the darkness of a value it was already added to.
  double preemphasis_db(double freq_hz) const;
  float darkness_emphasised(double v) const;
};
// The maximum, pre-emphasised as shading does, over `probes` columns spread evenly over the
// recording: Praat's autoscaling maximum, estimated (what the shading's max_db is set to).
float spectrogram_max_db(SpectrogramAnalyzer& a, double duration_s, float preemphasis_db_per_octave = 6,
                         int probes = 2000);

// Praat's Sound: To Intensity (minimum pitch, time step 0 = 0.8 / minimum pitch, mean pressure
// subtracted): a Kaiser-Bessel window of 6.4 / minimum pitch, frames centred in the recording.
struct IntensityOptions {
  double min_pitch_hz = 100.0;
  double time_step_s = 0.0;  // 0: 0.8 / min_pitch_hz
  bool subtract_mean = true;
};
struct IntensityTrack {
  double t0 = 0, dt = 0;  // frame i at t0 + i * dt
  std::vector<float> db;  // dB re (2e-5 Pa)^2; -300 where the window is silent (Praat's value)
  double time_s(size_t i) const { return t0 + double(i) * dt; }
  // Linear between frames; the first / last value outside them.
  float at(double t) const;
};
// Throws Error for an empty audio, a recording shorter than one window, or options out of range.
IntensityTrack compute_intensity(const Audio& audio, const IntensityOptions& options = {});

}  // namespace upperface
