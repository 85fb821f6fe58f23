// `upperface ipus`: prints the inter-pausal units of a word tier (text table or JSON).
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "command.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface::cli {
namespace {

int run_ipus(Args& args) {
  auto tier_opt = args.value({"--tier"});
  IpuOptions opt;
  opt.min_pause_s = args.number({"--min-pause"}, opt.min_pause_s);
  opt.fps = args.number({"--fps"}, opt.fps);
  opt.max_frames = args.integer({"--max-frames"}, opt.max_frames);
  opt.max_words = args.integer({"--max-words"}, opt.max_words);
  const bool json = args.flag({"--json"});
  auto pos = args.positionals(1, 1);
  if (!(opt.min_pause_s >= 0)) throw UsageError("--min-pause must be >= 0");
  if (!(opt.fps > 0) || opt.fps > 1000) throw UsageError("--fps must be in (0, 1000]");
  if (opt.max_frames < 1 || opt.max_frames > 1000000) throw UsageError("--max-frames must be 1..1000000");
  if (opt.max_words < 1 || opt.max_words > 1000000) throw UsageError("--max-words must be 1..1000000");

  // A session file names the words file and tier itself.
  std::filesystem::path words_path = pos[0];
  std::string tier = tier_opt.value_or("words");
  if (words_path.extension() == ".json") {
    Session s = load_session(words_path, SessionLoadOptions{false});
    words_path = s.words.path;
    if (!tier_opt) tier = s.words.tier;
  }
  const Tier words = read_words(words_path, tier);
  std::vector<Ipu> ipus;
  try {
    ipus = segment_ipus(words, opt);
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(words_path, e.what());
  }
  long n_words = 0;
  for (const auto& w : words.items) n_words += !is_silence_label(w.label);

  if (json) {
    nlohmann::ordered_json out;
    out["file"] = words_path.string();
    out["tier"] = words.name;
    out["min_pause_s"] = opt.min_pause_s;
    out["fps"] = opt.fps;
    out["max_frames"] = opt.max_frames;
    out["max_words"] = opt.max_words;
    out["words"] = n_words;
    out["ipus"] = nlohmann::ordered_json::array();
    for (const auto& u : ipus) {
      nlohmann::ordered_json j;
      j["start_s"] = u.start_s;
      j["end_s"] = u.end_s;
      j["frames"] = ipu_frames(u.duration_s(), opt.fps);
      j["words"] = nlohmann::ordered_json::array();
      const auto refs = word_refs(u, words);
      for (size_t i = 0; i < u.words.size(); ++i)
        j["words"].push_back({{"start_s", u.words[i].start_s},
                              {"end_s", u.words[i].end_s},
                              {"word", u.words[i].label},
                              {"index", refs[i].index}});
      out["ipus"].push_back(j);
    }
    std::cout << out.dump() << "\n";
    return 0;
  }
  std::printf(
      "%s, tier \"%s\": %zu IPUs, %ld words (pause > %g s cuts; max %ld frames at %g fps, %ld tokens)\n",
      words_path.string().c_str(), words.name.c_str(), ipus.size(), n_words, opt.min_pause_s, opt.max_frames,
      opt.fps, opt.max_words);
  std::printf("%4s %9s %9s %6s %6s  %s\n", "ipu", "start_s", "end_s", "frames", "tokens", "words");
  for (size_t i = 0; i < ipus.size(); ++i) {
    const auto& u = ipus[i];
    std::string text;
    for (const auto& w : u.words) text += (text.empty() ? "" : " ") + w.label;
    std::printf("%4zu %9.3f %9.3f %6ld %6zu  %s\n", i + 1, u.start_s, u.end_s,
                ipu_frames(u.duration_s(), opt.fps), u.words.size(), text.c_str());
  }
  return 0;
}

const Registration reg{
    {"ipus", "print the inter-pausal units (IPUs) of a word tier",
     "usage: upperface ipus WORDS [--tier NAME] [--min-pause S] [--fps F] [--max-frames N] [--max-words N] "
     "[--json]\n"
     "  Segments a word tier into inter-pausal units as the model sees them (MODEL.md): a silence longer\n"
     "  than --min-pause ends an IPU, a shorter one becomes a \",\" word; an IPU longer than --max-frames\n"
     "  or with more than --max-words tokens is split at its longest pause (else its middle word boundary).\n"
     "  WORDS   a Praat TextGrid, a start_s,end_s,word CSV, or a session .json (its words and tier)\n"
     "  --tier NAME      word tier of a TextGrid (default: words, or the session's)\n"
     "  --min-pause S    silence that ends an IPU, seconds (default 0.2)\n"
     "  --fps F          model frame rate (default 24)\n"
     "  --max-frames N   longest IPU in frames (default 124)\n"
     "  --max-words N    most tokens per IPU, \",\" included (default 64)\n"
     "  --json           one JSON object: options and IPUs with each word's times and tier index\n",
     &run_ipus}};

}  // namespace
}  // namespace upperface::cli
