// ELAN annotation files (.eaf, EAF 2.x/3.0 XML): time-aligned tiers in, EAF 3.0 out.
//
//   TextGrid g = upperface::read_eaf("a.eaf");                   // time-aligned tiers, seconds
//   Tier words = upperface::read_words("a.eaf", "words");        // the same lookup as a TextGrid
//   upperface::write_eaf(g, "out.eaf");                          // a new EAF 3.0 document, atomic
//   upperface::update_eaf_tier("a.eaf", words);                  // replace one tier, keep the rest
//
// Reading: every tier whose annotations are ALIGNABLE_ANNOTATIONs becomes an interval tier (times
// from TIME_ORDER, milliseconds to seconds), in the file's order; tiers of REF_ANNOTATIONs (symbolic
// subdivisions and associations, which have no times of their own) are left out. Annotations are
// sorted by start time. Errors are FileError(path, ...) naming the tier and annotation: XML that
// does not parse, a root that is not ANNOTATION_DOCUMENT, an unknown TIME_SLOT_REF, a time slot
// without a TIME_VALUE (unaligned), a TIME_VALUE that is not a number, an annotation that ends
// before it starts, two annotations of one tier that overlap, duplicate tier names.
//
// Writing (EAF 3.0, as ELAN 6 saves it): HEADER with TIME_UNITS milliseconds (and a MEDIA_DESCRIPTOR
// when a media file is given), one TIME_ORDER, one TIER per interval tier with LINGUISTIC_TYPE_REF
// "default-lt", ALIGNABLE_ANNOTATIONs for the labelled intervals (empty labels are gaps in ELAN),
// the LINGUISTIC_TYPE "default-lt" (time-alignable) and ELAN's four standard CONSTRAINTs.
// Times are rounded to whole milliseconds, ELAN's resolution.
#pragma once
#include <filesystem>
#include <string>
#include <string_view>

#include "upperface/base/types.hpp"

namespace upperface {

TextGrid read_eaf(const std::filesystem::path& path);
// The same from bytes in memory; `path` only names the source in errors.
TextGrid parse_eaf(std::string_view bytes, const std::filesystem::path& path);

struct EafWriteOptions {
  std::filesystem::path media;  // the recording, as MEDIA_URL (file:// URL) + RELATIVE_MEDIA_URL; empty: none
  std::string author;
};

// EAF 3.0 text of the interval tiers of `g`. Throws Error for a point tier (ELAN has none) or
// intervals that overlap or are shorter than 1 ms after rounding to milliseconds.
std::string eaf_text(const TextGrid& g, const EafWriteOptions& opt = {},
                     const std::filesystem::path& dir = {});
void write_eaf(const TextGrid& g, const std::filesystem::path& path, const EafWriteOptions& opt = {});

// Replaces the annotations of the tier called `tier.name` in an existing EAF file (adding the tier
// with LINGUISTIC_TYPE "default-lt" when it is absent) and keeps everything else of the document:
// other tiers, linguistic types, controlled vocabularies, header properties. Time slots no longer
// referenced are removed. Refused (FileError) when the tier has dependent tiers, whose annotations
// refer to the ones being replaced. Written atomically.
void update_eaf_tier(const std::filesystem::path& path, const Tier& tier);

// True when `path` ends in .eaf (any case).
bool is_eaf_path(const std::filesystem::path& path);

// A file of tiers, by extension: .eaf through read_eaf, else a TextGrid (read_textgrid).
TextGrid read_tiers(const std::filesystem::path& path);
// The same for writing: .eaf through write_eaf, else write_textgrid.
void write_tiers(const TextGrid& g, const std::filesystem::path& path);

}  // namespace upperface
