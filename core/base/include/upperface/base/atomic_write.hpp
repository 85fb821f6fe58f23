// Whole-file text I/O for the core's file formats: atomic save (temp file + rename) and checked read.
#pragma once
#include <cstddef>
#include <filesystem>
#include <string>
#include <string_view>

namespace upperface {

// Writes `contents` to a temporary file beside `path`, flushes it to disk, then renames it over
// `path`, so a reader never sees a half-written file. Throws FileError(path, ...) on failure
// (the temporary file is removed).
void write_file_atomic(const std::filesystem::path& path, std::string_view contents);

// Reads a whole file as bytes. Throws FileError when it is missing, a folder, unreadable, or
// larger than `max_bytes` (an absurd size for a text format).
std::string read_file_bytes(const std::filesystem::path& path, std::size_t max_bytes = std::size_t(1) << 30);

}  // namespace upperface
