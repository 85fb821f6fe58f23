// The library's version string.
#pragma once
namespace upperface {
const char* version();
}  // namespace upperface
