// The library's version string.
#include "upperface/base/version.hpp"

namespace upperface {
const char* version() { return "0.1.0"; }
}  // namespace upperface
