// F0 (pitch) tracking at a 5 ms hop, and the interpolated/normalised form the model reads.
//
//   upperface::F0Track t = upperface::track_f0(upperface::read_audio("speech.wav"));
//   std::vector<float> hz = upperface::interpolate_f0(t);   // model input, Hz in [50, 550]
//   std::vector<float> x = upperface::normalise_f0(hz);     // (hz - 50) / 500, in [0, 1]
//
// Method (pYIN-style, Mauch & Dixon 2014): per frame, the YIN cumulative mean normalised
// difference (CMND, de Cheveigne & Kawahara 2002, computed with FFTs) gives pitch candidates at
// its troughs; a beta prior over YIN thresholds turns them into probabilities; a Viterbi path over
// the candidates plus an unvoiced state, with pitch-continuity and voicing-switch costs, picks one
// per frame. Frame energy relative to the loudest part of the recording backs the voicing choice.
#pragma once
#include <filesystem>
#include <vector>

#include "upperface/base/progress.hpp"
#include "upperface/base/types.hpp"

namespace upperface {

// The F0 range of the model contract (MODEL.md): clip and normalisation bounds.
inline constexpr double kF0MinHz = 50.0;
inline constexpr double kF0MaxHz = 550.0;

struct F0Options {
  double hop_s = 0.005;      // frame i is centred at t = i * hop_s
  double min_hz = kF0MinHz;  // search range
  double max_hz = kF0MaxHz;
  // Analysis: audio above this rate is resampled down first. 8 kHz keeps the F0 band with room
  // to spare and halves the FFT size (a 512-point FFT per frame); on FDA-UE it was as accurate
  // as 16 kHz (docs/audio-f0.md).
  int analysis_rate = 8000;
  double window_s = 0.012;  // YIN window at the longest lag (the frame spans window + 1 / min_hz)
  // Voicing and path costs, tuned on half of FDA-UE and checked on the other half (docs/audio-f0.md).
  double beta_a = 2.0, beta_b = 8.0;  // beta prior over YIN thresholds (mean 0.2; pYIN offers 0.1-0.2)
  double voiced_bias = 2.0;           // log-score added to every voiced candidate
  double switch_cost = 4.6;           // cost of a voiced <-> unvoiced change (-log 0.01, as pYIN)
  double jump_cost = 8.0;             // cost per octave of F0 change between frames
  double level_percentile = 95.0;     // reference loudness: this percentile of the audible frames
  double silence_rel_db = -20.0;      // frames this far below the reference lean unvoiced
  double silence_cost = 0.3;          // unvoiced bonus per dB below silence_rel_db
};

// Raw F0 and voicing per frame; f0_hz is 0 where unvoiced. Frames: floor(duration / hop) + 1.
// Throws Error on an empty audio or bad options; Interrupted when progress.stop is set.
F0Track track_f0(const Audio& audio, const F0Options& options = {}, const Progress& progress = {});

// The model's input form: linear interpolation across unvoiced frames, the first/last voiced value
// held before/after, everything clipped to [min_hz, max_hz]. With no voiced frame: min_hz everywhere.
std::vector<float> interpolate_f0(const F0Track& track, double min_hz = kF0MinHz, double max_hz = kF0MaxHz);

// (hz - kF0MinHz) / (kF0MaxHz - kF0MinHz), as MODEL.md specifies: [50, 550] Hz -> [0, 1], clipped
// (the scalar normalise_f0 of normalise.hpp at its defaults).
std::vector<float> normalise_f0(const std::vector<float>& hz);

// The raw F0 (Hz) of the voiced frames, in frame order (what the f0_relative reference is the
// median of).
std::vector<float> voiced_f0_hz(const F0Track& track);
// The f0_relative extension's reference for one recording: the median raw F0 over its voiced
// frames; kF0RefFallbackHz (150 Hz) when none is voiced (normalise.hpp's f0_reference_hz).
double f0_reference_hz(const F0Track& track);

// ---- Accuracy against a reference track (benchmark and tests) ----

// A reference F0 file: one value per line in Hz, 0 = unvoiced (FDA-UE's `*.f0ref`).
// Throws FileError on a missing/empty file or a line that is not a non-negative number.
std::vector<float> read_f0_reference(const std::filesystem::path& path);

// Frame counts behind the two standard pitch-tracking error rates.
struct F0Errors {
  long frames = 0;         // reference frames compared
  long both_voiced = 0;    // voiced in the reference and the estimate
  long gross = 0;          // of those, |est - ref| > 20 % of ref
  long voicing_wrong = 0;  // voicing disagrees
  double gpe_pct() const { return both_voiced ? 100.0 * double(gross) / double(both_voiced) : 0.0; }
  double vde_pct() const { return frames ? 100.0 * double(voicing_wrong) / double(frames) : 0.0; }
  F0Errors& operator+=(const F0Errors& o);
};

// Compares `est` with a reference whose frame i is at t = i * ref_hop_s (0 = unvoiced), taking the
// estimate's nearest frame. Reference frames beyond the estimate's end count as unvoiced estimates.
F0Errors compare_f0(const F0Track& est, const std::vector<float>& ref_hz, double ref_hop_s);

}  // namespace upperface
