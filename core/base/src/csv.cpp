// CSV field quoting.
#include "upperface/base/csv.hpp"

#include <cmath>
#include <sstream>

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

std::string fixed_number(double v, int decimals) {
  if (std::isnan(v)) return "";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  std::ostringstream os;
  os.setf(std::ios::fixed);
  os.precision(decimals);
  os << v;
  return os.str();
}

}  // namespace upperface
