// JSON for the file formats: nesting depth is limited before nlohmann recurses (a deep file would
// overflow the stack), and every nlohmann error becomes one FileError naming the file.
#pragma once
#include <algorithm>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "upperface/base/error.hpp"

namespace upperface {

// Deeper than this is no file upperface writes or reads; real files nest fewer than 10 levels.
inline constexpr int kMaxJsonDepth = 128;

// Throws FileError(path, ...) when arrays and objects in `text` nest deeper than `max_depth`
// (strings are skipped, so brackets inside them do not count). Linear, no recursion.
void check_json_depth(std::string_view text, const std::filesystem::path& path,
                      int max_depth = kMaxJsonDepth);

// check_json_depth, then nlohmann's parse; any nlohmann error (syntax, a number out of range)
// becomes FileError(path, what + ": " + nlohmann's message).
nlohmann::json parse_json(std::string_view text, const std::filesystem::path& path,
                          const std::string& what = "not valid JSON");
nlohmann::ordered_json parse_ordered_json(std::string_view text, const std::filesystem::path& path,
                                          const std::string& what = "not valid JSON");

// read_file_bytes (at most `max_bytes`), then parse_json.
nlohmann::json read_json_file(const std::filesystem::path& path, std::size_t max_bytes = std::size_t(64)
                                                                                         << 20);

// Runs `f` (which reads a parsed document) and turns a nlohmann error it raises (a wrong type, a
// missing key through at(), a number that does not fit) into FileError(path, ...). A FileError or
// any other exception passes unchanged.
template <class F>
decltype(auto) with_json_errors(const std::filesystem::path& path, F&& f) {
  try {
    return f();
  } catch (const nlohmann::json::exception& e) {
    throw FileError(path, std::string("unexpected JSON content: ") + e.what());
  }
}

// A JSON number read as an integer in [lo, hi]: nlohmann's get<int>() of a float out of int's range
// is undefined behaviour, so the value is checked as a double first. Throws Error("WHAT = V is not an
// integer" / "is outside LO..HI").
inline int json_int(const nlohmann::json& v, std::string_view what, int lo, int hi) {
  if (!v.is_number() || (v.is_number_float() && v.get<double>() != static_cast<double>(static_cast<long long>(
                                                                        std::clamp(v.get<double>(), -1e18, 1e18)))))
    throw Error(std::string(what) + " = " + v.dump() + " is not an integer");
  const double x = v.is_number_unsigned() ? static_cast<double>(v.get<unsigned long long>())
                   : v.is_number_integer() ? static_cast<double>(v.get<long long>())
                                           : v.get<double>();
  if (!(x >= lo && x <= hi))
    throw Error(std::string(what) + " = " + v.dump() + " is outside " + std::to_string(lo) + ".." +
                std::to_string(hi));
  return static_cast<int>(x);
}

}  // namespace upperface
