// Words: Praat TextGrid (short and long text formats; UTF-8, UTF-16 LE/BE) and start_s,end_s,word CSV.
//
//   TextGrid g = upperface::read_textgrid("a.TextGrid");
//   const Tier& w = upperface::find_tier(g, "words", "a.TextGrid");   // error lists the tiers
//   Tier words = upperface::read_words("a.TextGrid", "words");        // or a .csv word list
//   upperface::write_textgrid(g, "copy.TextGrid");                    // long format, UTF-8, atomic
//
// Reading follows Praat's own rule for text files: only numbers, "strings" ("" is a quote
// inside one) and <flags> count; everything else (`xmin =`, `item [1]:`, `! comments`) is
// skipped, so the short and the long formats are one grammar. Binary TextGrids are refused.
#pragma once
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface {

// Reads a TextGrid file. Encoding: UTF-8 (BOM optional), UTF-16 LE or BE (BOM, or detected from
// the zero bytes of the ASCII header); bytes that are not valid UTF-8 are read as Latin-1 (as
// Praat does). Throws FileError(path, "line N: ...") on truncation, a bad number or count,
// an unknown tier class, xmax < xmin, overlapping intervals, points out of order, or trailing
// content after the last tier.
TextGrid read_textgrid(const std::filesystem::path& path);

// The same from bytes already in memory; `path` only names the source in errors.
TextGrid parse_textgrid(std::string_view bytes, const std::filesystem::path& path);

// Praat's long text format in UTF-8. Interval tiers are written contiguous from xmin to xmax as
// Praat requires: gaps become empty intervals. The grid's xmin/xmax grow to cover every item.
std::string textgrid_text(const TextGrid& g);
void write_textgrid(const TextGrid& g, const std::filesystem::path& path);  // atomic

// The tier called `name`: an exact match, else the only case-insensitive match, else the only
// tier whose name ends in " - NAME" (MFA's multi-speaker "speaker - words"). Throws FileError
// on `path` listing the tiers present (with their kinds) when there is none or it is ambiguous.
const Tier& find_tier(const TextGrid& g, const std::string& name, const std::filesystem::path& path);

// Word list CSV with header `start_s,end_s,word` (words CSV-quoted when needed).
Tier read_words_csv(const std::filesystem::path& path);
Tier parse_words_csv(std::string_view bytes, const std::filesystem::path& path);  // `path` names it in errors
std::string words_csv_text(const Tier& t);
void write_words_csv(const Tier& t, const std::filesystem::path& path);  // atomic

// A word tier from either kind of file: `.csv` is a word list (tier name ignored), anything
// else a TextGrid searched with find_tier.
Tier read_words(const std::filesystem::path& path, const std::string& tier = "words");

}  // namespace upperface
