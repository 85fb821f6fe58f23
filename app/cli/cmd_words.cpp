// `upperface words`: lists the tiers of a word file and converts between TextGrid, ELAN .eaf and
// words CSV.
#include <algorithm>
#include <cctype>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "command.hpp"
#include "upperface/formats/eaf.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

std::string lower_ext(const fs::path& p) {
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return e;
}

int run_words(Args& args) {
  auto tier_opt = args.value({"--tier"});
  auto out = args.value({"-o", "--output"});
  const bool json = args.flag({"--json"});
  auto pos = args.positionals(1, 1);
  const fs::path in = pos[0];
  const bool in_csv = lower_ext(in) == ".csv";

  TextGrid g;
  if (in_csv) {
    Tier t = read_words_csv(in);
    for (const auto& iv : t.items) g.xmax = std::max(g.xmax, iv.end_s);
    g.tiers.push_back(std::move(t));
  } else {
    g = read_tiers(in);  // TextGrid or .eaf
  }

  if (out) {
    const fs::path o = *out;
    const std::string ext = lower_ext(o);
    if (ext == ".csv") {
      const Tier& t = in_csv ? g.tiers[0] : find_tier(g, tier_opt.value_or("words"), in);
      if (t.is_point)
        throw FileError(in, "tier \"" + t.name + "\" is a point tier; a words CSV needs intervals");
      Tier words{t.name, false, {}};
      for (const auto& iv : t.items)
        if (!is_silence_label(iv.label)) words.items.push_back(iv);
      write_words_csv(words, o);
      std::printf("wrote %zu words of tier \"%s\" to %s\n", words.items.size(), t.name.c_str(),
                  o.string().c_str());
    } else if (ext == ".textgrid" || ext == ".eaf") {
      if (tier_opt) {
        const Tier t = find_tier(g, *tier_opt, in);
        g.tiers = {t};
      }
      if (ext == ".eaf") {
        std::vector<Tier> intervals;
        for (const Tier& t : g.tiers)
          if (!t.is_point) intervals.push_back(t);
        if (intervals.empty()) throw FileError(in, "no interval tier to write as ELAN .eaf (ELAN has no point tiers)");
        const size_t skipped = g.tiers.size() - intervals.size();
        g.tiers = std::move(intervals);
        write_eaf(g, o);
        std::printf("wrote %zu tier(s) to %s (ELAN EAF 3.0)%s\n", g.tiers.size(), o.string().c_str(),
                    skipped ? (", " + std::to_string(skipped) + " point tier(s) left out").c_str() : "");
      } else {
        write_textgrid(g, o);
        std::printf("wrote %zu tier(s) to %s (Praat long text format, UTF-8)\n", g.tiers.size(),
                    o.string().c_str());
      }
    } else {
      throw UsageError("-o must end in .csv (words CSV), .TextGrid or .eaf (ELAN)");
    }
    return 0;
  }

  if (json) {
    nlohmann::ordered_json j;
    j["file"] = in.string();
    j["xmin"] = g.xmin;
    j["xmax"] = g.xmax;
    j["tiers"] = nlohmann::ordered_json::array();
    for (const auto& t : g.tiers) {
      long words = 0;
      for (const auto& iv : t.items) words += !is_silence_label(iv.label);
      j["tiers"].push_back({{"name", t.name},
                            {"kind", t.is_point ? "point" : "interval"},
                            {"items", t.items.size()},
                            {"non_silence", words}});
    }
    std::cout << j.dump() << "\n";
    return 0;
  }
  std::printf("%s: %.3f-%.3f s, %zu tier(s)\n", in.string().c_str(), g.xmin, g.xmax, g.tiers.size());
  for (const auto& t : g.tiers) {
    long words = 0;
    for (const auto& iv : t.items) words += !is_silence_label(iv.label);
    std::printf("  %-24s %-8s %6zu items, %6ld non-silence\n", ("\"" + t.name + "\"").c_str(),
                t.is_point ? "point" : "interval", t.items.size(), words);
  }
  return 0;
}

const Registration reg{
    {"words", "list the tiers of a word file; convert TextGrid <-> ELAN .eaf <-> words CSV",
     "usage: upperface words FILE [--tier NAME] [-o OUT.csv|OUT.TextGrid|OUT.eaf] [--json]\n"
     "  FILE is a Praat TextGrid (short or long text, UTF-8 or UTF-16), an ELAN .eaf (its time-aligned\n"
     "  tiers) or a start_s,end_s,word CSV.\n"
     "  Without -o: lists the tiers (kind, items, non-silence items); --json prints them as JSON.\n"
     "  -o OUT.csv        writes the word tier (--tier, default words) as start_s,end_s,word, without\n"
     "                    silence intervals (the IPUs are the same: a gap is a silence)\n"
     "  -o OUT.TextGrid   writes Praat's long text format in UTF-8 (all tiers, or only --tier)\n"
     "  -o OUT.eaf        writes ELAN's EAF 3.0 (all interval tiers, or only --tier; labelled intervals,\n"
     "                    times in whole milliseconds)\n",
     &run_words}};

}  // namespace
}  // namespace upperface::cli
