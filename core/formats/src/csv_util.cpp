// Internal CSV reader and number formatting shared by the curves, words and OpenFace formats.
#include "csv_util.hpp"

#include <charconv>
#include <cmath>

#include "upperface/base/error.hpp"

namespace upperface::detail {

namespace {
std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}
}  // namespace

int CsvTable::column(std::string_view name) const {
  for (size_t i = 0; i < header.size(); ++i)
    if (header[i] == name) return int(i);
  return -1;
}

CsvTable parse_csv(const std::filesystem::path& path, std::string_view text) {
  if (text.size() >= 3 && text.substr(0, 3) == "\xEF\xBB\xBF") text.remove_prefix(3);  // UTF-8 BOM
  CsvTable t;
  size_t pos = 0;
  long line = 1;
  bool have_header = false;
  while (pos < text.size()) {
    // One record: may span lines inside quotes.
    const long record_line = line;
    std::vector<std::string> cells;
    cells.reserve(have_header ? t.header.size() : 16);
    std::string cell;
    bool blank = true;
    for (;;) {
      // Start of a cell: skip leading spaces.
      size_t p = pos;
      while (p < text.size() && (text[p] == ' ' || text[p] == '\t')) ++p;
      if (p < text.size() && text[p] == '"') {
        blank = false;
        cell.clear();
        ++p;
        for (;;) {
          if (p >= text.size())
            throw FileError(path, "line " + std::to_string(record_line) + ": unterminated quoted cell");
          char c = text[p];
          if (c == '"') {
            if (p + 1 < text.size() && text[p + 1] == '"') {
              cell += '"';
              p += 2;
              continue;
            }
            ++p;
            break;
          }
          if (c == '\n') ++line;
          cell += c;
          ++p;
        }
        while (p < text.size() && (text[p] == ' ' || text[p] == '\t' || text[p] == '\r')) ++p;
        if (p < text.size() && text[p] != ',' && text[p] != '\n')
          throw FileError(path, "line " + std::to_string(line) + ": text after a closing quote");
      } else {
        size_t e = p;
        while (e < text.size() && text[e] != ',' && text[e] != '\n') ++e;
        std::string_view raw = trim(text.substr(p, e - p));
        if (!raw.empty()) blank = false;
        cell.assign(raw);
        p = e;
      }
      cells.emplace_back(std::move(cell));
      cell.clear();
      if (p < text.size() && text[p] == ',') {
        blank = false;
        pos = p + 1;
        continue;
      }
      pos = p < text.size() ? p + 1 : p;  // past '\n' (or at the end)
      ++line;
      break;
    }
    if (blank) continue;
    if (!have_header) {
      t.header = std::move(cells);
      have_header = true;
      continue;
    }
    if (cells.size() != t.header.size())
      throw FileError(path, "line " + std::to_string(record_line) + ": " + std::to_string(cells.size()) +
                                " cells, but the header has " + std::to_string(t.header.size()) + " columns");
    t.rows.push_back(std::move(cells));
    t.lines.push_back(record_line);
  }
  if (!have_header) throw FileError(path, "empty file (no CSV header)");
  return t;
}

double parse_number(const std::filesystem::path& path, long line, std::string_view column,
                    std::string_view cell) {
  std::string_view s = trim(cell);
  if (!s.empty() && s.front() == '+') s.remove_prefix(1);
  double v = 0;
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (s.empty() || ec != std::errc() || p != s.data() + s.size())
    throw FileError(path, "line " + std::to_string(line) + ", column " + std::string(column) + ": '" +
                              std::string(cell) + "' is not a number");
  return v;
}

std::string format_number(double v) {
  char buf[64];
  auto [p, ec] = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, p);
}
std::string format_number(float v) {
  char buf[64];
  auto [p, ec] = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, p);
}

}  // namespace upperface::detail
