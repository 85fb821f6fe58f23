// `upperface f0`: track F0 in an audio file and write it as CSV (time_s,f0_hz,voiced).
#include <cstdio>
#include <filesystem>

#include "command.hpp"
#include "progress_line.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

namespace upperface::cli {

namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: upperface f0 IN.wav -o OUT.csv [--interpolate] [--min-hz HZ] [--max-hz HZ]\n"
    "  Tracks F0 every 5 ms (pYIN-style: YIN candidates + Viterbi path) in a WAV/FLAC file and\n"
    "  writes CSV with the header time_s,f0_hz,voiced (frame i at t = 0.005 * i s).\n"
    "  f0_hz is 0 where unvoiced (voiced = 0).\n"
    "  -o, --output FILE  the CSV to write (written to a temporary file, then renamed)\n"
    "  --interpolate      write the model's input form instead: F0 linearly interpolated across\n"
    "                     unvoiced frames, held before the first and after the last voiced frame,\n"
    "                     clipped to the search range; the voiced column keeps the raw decision\n"
    "  --min-hz HZ        lowest F0 searched (default 50)\n"
    "  --max-hz HZ        highest F0 searched (default 550)\n";

void write_csv(const fs::path& path, const F0Track& t, const std::vector<float>& hz) {
  std::string csv = "time_s,f0_hz,voiced\n";
  char line[64];
  for (size_t i = 0; i < t.size(); ++i) {
    std::snprintf(line, sizeof line, "%.3f,%.2f,%d\n", t.time_s(i), double(hz[i]), int(t.voiced[i]));
    csv += line;
  }
  write_file_atomic(path, csv);
}

int run_f0(Args& args) {
  const std::string out = args.required({"-o", "--output"});
  const bool interpolate = args.flag({"--interpolate"});
  F0Options o;
  o.min_hz = args.number({"--min-hz"}, o.min_hz);
  o.max_hz = args.number({"--max-hz"}, o.max_hz);
  const auto in = args.positionals(1, 1)[0];
  if (!(o.min_hz >= 20 && o.min_hz < o.max_hz && o.max_hz <= 2000))
    throw UsageError("need 20 <= --min-hz < --max-hz <= 2000");

  const Audio audio = read_audio(in);
  if (audio.sample_rate < 4 * o.max_hz)
    throw FileError(in, "sample rate " + std::to_string(audio.sample_rate) + " Hz is too low for --max-hz " +
                            std::to_string(int(o.max_hz)) + " (needs at least 4x)");
  ProgressLine line("f0 " + fs::path(in).filename().string());
  install_stop_handler();
  Progress progress = audio.duration_s() > 60 ? line.sink() : Progress{{}, &stop_flag()};
  F0Track track;
  try {
    track = track_f0(audio, o, progress);
  } catch (const Interrupted&) {
    throw Error("stopped before the end of " + in + "; nothing was written");
  }
  write_csv(out, track, interpolate ? interpolate_f0(track, o.min_hz, o.max_hz) : track.f0_hz);
  return 0;
}

const Registration reg{
    {"f0", "track F0 (5 ms hop) in a WAV/FLAC file and write time_s,f0_hz,voiced CSV", kUsage, &run_f0}};

}  // namespace

}  // namespace upperface::cli
