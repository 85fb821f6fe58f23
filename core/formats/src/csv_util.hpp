// Internal: a small CSV reader (RFC 4180 quoting, ", " or "," separators) with line numbers for errors.
#pragma once
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace upperface::detail {

struct CsvTable {
  std::vector<std::string> header;             // trimmed column names
  std::vector<std::vector<std::string>> rows;  // every row has header.size() cells
  std::vector<long> lines;                     // 1-based line number of each row
  // Index of a column by name, or -1.
  int column(std::string_view name) const;
};

// Parses a whole CSV text; blank lines are skipped; unquoted cells are trimmed of spaces.
// Throws FileError(path, "line N: ...") on ragged rows or an unterminated quote, and on a file
// with no header (empty). Rows may be empty (a header only).
CsvTable parse_csv(const std::filesystem::path& path, std::string_view text);

// A number from a cell; throws FileError naming the line and column when it is not one.
double parse_number(const std::filesystem::path& path, long line, std::string_view column,
                    std::string_view cell);

// Shortest text that reads back as the same double / float (std::to_chars).
std::string format_number(double v);
std::string format_number(float v);

}  // namespace upperface::detail
