// Writing CSV cells (RFC 4180 quoting), shared by every CSV the programs write.
#pragma once
#include <string>
#include <string_view>

namespace upperface {

// `cell` as one CSV field: as it is, or in double quotes (inner quotes doubled) when it has a
// comma, a quote or a line break, or starts or ends with white space that a reader would trim.
std::string csv_field(std::string_view cell);

// `v` with `decimals` digits after the point (std::fixed), as CSV cells and report tables show
// numbers: "" for NaN (an empty cell: no value), "inf" / "-inf" for infinities.
std::string fixed_number(double v, int decimals);

}  // namespace upperface
