// `upperface gt`: the rule-based generator's SYNTHETIC ground truth for any recording (audio + words).
#include <charconv>
#include <cstdio>
#include <filesystem>

#include "command.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/audio.hpp"

namespace upperface::cli {

namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: upperface gt --audio A.wav --words W.TextGrid [--tier words] --style S --speaker N\n"
    "                    --seed N [--draws K] -o GT.csv\n"
    "  Writes the SYNTHETIC ground truth the rule-based generator (upperface-rules-v1) makes for a\n"
    "  recording: its F0 tracked as `say` tracks it (5 ms hop), its words, the gesture speaker\n"
    "  (--style neutral|expressive|reserved|nodder|frowner, --speaker SEED) and the gesture --seed.\n"
    "  The curves CSV (24 fps, synthetic = 1) lasts as long as the audio. With the style, speaker and\n"
    "  seed a demo-corpus ground truth names in its `source` column, --draws 1 writes that file again.\n"
    "  --draws K (1..1000, default 1): the mean of K draws with seeds N .. N+K-1, the generator's\n"
    "  expectation for these words, F0 and speaker (the ceiling reference of `upperface eval`, which\n"
    "  uses the seeds S+1 .. S+K of a ground truth with seed S). Real speech is scored the same way.\n"
    "  --audio FILE   WAV or FLAC\n"
    "  --words FILE   TextGrid or words CSV; --tier NAME picks the tier (default words)\n"
    "  -o, --output   the curves CSV to write (temporary file, then renamed)\n";

uint64_t unsigned_arg(Args& args, std::string_view flag) {
  const std::string v = args.required({flag});
  uint64_t x = 0;
  const auto r = std::from_chars(v.data(), v.data() + v.size(), x);
  if (r.ec != std::errc() || r.ptr != v.data() + v.size())
    throw UsageError(std::string(flag) + " must be a non-negative integer, got '" + v + "'");
  return x;
}

int run_gt(Args& args) {
  const fs::path audio_path = args.required({"--audio"});
  const fs::path words_path = args.required({"--words"});
  const std::string tier = args.value_or({"--tier"}, "words");
  GeneratorTruthOptions o;
  o.style = args.required({"--style"});
  o.speaker_seed = unsigned_arg(args, "--speaker");
  o.seed = unsigned_arg(args, "--seed");
  o.draws = int(args.integer({"--draws"}, 1));
  const fs::path out = args.required({"-o", "--output"});
  args.positionals(0, 0);
  if (o.draws < 1 || o.draws > 1000) throw UsageError("--draws must be 1..1000");
  const auto styles = speaker_styles();
  if (std::find(styles.begin(), styles.end(), o.style) == styles.end()) {
    std::string all;
    for (const auto& s : styles) all += (all.empty() ? "" : ", ") + s;
    throw UsageError("--style must be one of " + all + ", got '" + o.style + "'");
  }
  const Tier words = read_words(words_path, tier);
  if (words.items.empty()) throw FileError(words_path, "tier '" + tier + "' has no intervals");
  const Audio audio = read_audio(audio_path);
  Curves gt;
  try {
    gt = generator_truth(audio, words.items, o);
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(words_path, e.what());
  }
  write_curves_csv(gt, out);
  std::fprintf(stderr, "gt: %ld frames (%.2f s, SYNTHETIC: %s) -> %s\n", long(gt.frames()),
               audio.duration_s(), gt.source.c_str(), out.string().c_str());
  return 0;
}

const Registration reg{
    {"gt", "write the rule-based generator's SYNTHETIC ground truth for a recording (audio + words)", kUsage,
     &run_gt}};

}  // namespace

}  // namespace upperface::cli
