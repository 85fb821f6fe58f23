// Audio files: read WAV/FLAC (any common rate and sample format) to mono, resample, write 16-bit WAV.
//
//   upperface::Audio a = upperface::read_audio("speech.flac");    // mono, samples in [-1, 1]
//   upperface::Audio b = upperface::resample(a, 16000);
//   upperface::write_wav("speech16k.wav", b);                     // temp file + rename
//
// Every failure is a FileError naming the file: missing, empty, unsupported format, truncated
// (the header promises more audio than the file holds), no samples, or longer than the limit.
#pragma once
#include <filesystem>
#include <string>
#include <string_view>

#include "upperface/base/error.hpp"
#include "upperface/base/types.hpp"

namespace upperface {

struct AudioReadOptions {
  // Files longer than this are refused before their samples are read (a guard against
  // corrupt headers and accidental multi-hour inputs). Default: 4 hours.
  double max_duration_s = 4.0 * 3600.0;
};

// The FileError of a recording longer than AudioReadOptions::max_duration_s.
class AudioTooLong : public FileError {
 public:
  using FileError::FileError;
};

// Reads any file libsndfile decodes (WAV incl. RF64/WAVEX, FLAC, AIFF, ...; 8/16/24/32-bit
// integer, float, double) and mixes all channels to mono by averaging.
Audio read_audio(const std::filesystem::path& path, const AudioReadOptions& options = {});
// The same from a file's bytes already in memory (an upload); `name` only names the source in errors.
Audio decode_audio(std::string_view bytes, const std::filesystem::path& name,
                   const AudioReadOptions& options = {});

enum class ResampleQuality { kBest, kMedium, kFastest };  // libsamplerate's sinc converters

// Band-limited sample-rate conversion (libsamplerate). Returns a copy when the rate is unchanged.
// Output length is round(n * rate / input_rate). Throws Error on a bad rate.
Audio resample(const Audio& audio, int rate, ResampleQuality quality = ResampleQuality::kBest);

// Writes mono 16-bit PCM WAV (samples are clipped to [-1, 1]) to a temporary file in the same
// folder, then renames it over `path`, so a reader never sees a half-written file.
void write_wav(const std::filesystem::path& path, const Audio& audio);
// The bytes of the same mono 16-bit PCM WAV, in memory (non-finite samples become 0).
std::string wav_bytes(const Audio& audio);

}  // namespace upperface
