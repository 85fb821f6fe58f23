// CSV field quoting.
#include "upperface/base/csv.hpp"

namespace upperface {

std::string csv_field(std::string_view cell) {
  const bool need = cell.find_first_of(",\"\n\r") != std::string_view::npos ||
                    (!cell.empty() && (cell.front() == ' ' || cell.back() == ' ' || cell.front() == '\t'));
  if (!need) return std::string(cell);
  std::string out = "\"";
  for (char c : cell) {
    if (c == '"') out += '"';
    out += c;
  }
  out += '"';
  return out;
}

}  // namespace upperface
