// Paths to ../shared (real recordings and parity fixtures) for tests, and the skip rules: a test
// whose data, display or tool is missing is reported SKIPPED by CTest (never passed), and FAILS when
// UPPERFACE_STRICT is set (CI sets it), so that a check cannot pass having checked nothing.
#pragma once
#include <doctest/doctest.h>

#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <string>

namespace test {

inline std::filesystem::path shared(const std::string& rel) {
  return std::filesystem::path(UPPERFACE_SHARED_DIR) / rel;
}

// A scratch folder under the build tree, emptied for each caller name.
inline std::filesystem::path scratch(const std::string& name) {
  auto p = std::filesystem::path(UPPERFACE_TEST_TMP) / name;
  std::filesystem::remove_all(p);
  std::filesystem::create_directories(p);
  return p;
}

// True when UPPERFACE_STRICT is set to anything but "" or "0".
inline bool strict() {
  const char* s = std::getenv("UPPERFACE_STRICT");
  return s && *s && std::string(s) != "0";
}

// The marker CTest's SKIP_REGULAR_EXPRESSION matches (tests/CMakeLists.txt).
inline constexpr const char* kSkipMarker = "UPPERFACE-SKIPPED: ";

}  // namespace test

// Ends the current test case because something it needs is missing: SKIPPED in CTest, or a
// failure under UPPERFACE_STRICT.
#define UPPERFACE_SKIP(why)                                                      \
  do {                                                                           \
    std::ostringstream skip_why_;                                                \
    skip_why_ << why;                                                            \
    if (test::strict()) FAIL("UPPERFACE_STRICT is set and " << skip_why_.str()); \
    std::cout << test::kSkipMarker << skip_why_.str() << std::endl;              \
    return;                                                                      \
  } while (0)

// Ends the current test case as SKIPPED even under UPPERFACE_STRICT: for what the machine lacks
// (a CPU feature), which no set-up can provide.
#define UPPERFACE_SKIP_UNSUPPORTED(why)                 \
  do {                                                  \
    std::cout << test::kSkipMarker << why << std::endl; \
    return;                                             \
  } while (0)

// Skips (or, strict, fails) the current test case when a shared file or folder is missing.
#define REQUIRE_SHARED(rel)                                                        \
  do {                                                                             \
    if (!std::filesystem::exists(test::shared(rel)))                               \
      UPPERFACE_SKIP(test::shared(rel).string() << " is absent (../shared data)"); \
  } while (0)
