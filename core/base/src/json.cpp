// Depth-limited JSON parsing with errors that name the file.
#include "upperface/base/json.hpp"

#include "upperface/base/atomic_write.hpp"

namespace upperface {

void check_json_depth(std::string_view text, const std::filesystem::path& path, int max_depth) {
  int depth = 0;
  bool in_string = false, escaped = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (escaped)
        escaped = false;
      else if (c == '\\')
        escaped = true;
      else if (c == '"')
        in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth)
        throw FileError(path, "JSON nested deeper than " + std::to_string(max_depth) + " levels (at byte " +
                                  std::to_string(i) + ")");
    } else if (c == ']' || c == '}') {
      --depth;  // unbalanced brackets are the parser's to report
    }
  }
}

namespace {
template <class Json>
Json parse_as(std::string_view text, const std::filesystem::path& path, const std::string& what) {
  check_json_depth(text, path);
  try {
    return Json::parse(text.begin(), text.end());
  } catch (const nlohmann::json::exception& e) {
    throw FileError(path, what + ": " + e.what());
  }
}
}  // namespace

nlohmann::json parse_json(std::string_view text, const std::filesystem::path& path, const std::string& what) {
  return parse_as<nlohmann::json>(text, path, what);
}

nlohmann::ordered_json parse_ordered_json(std::string_view text, const std::filesystem::path& path,
                                          const std::string& what) {
  return parse_as<nlohmann::ordered_json>(text, path, what);
}

nlohmann::json read_json_file(const std::filesystem::path& path, std::size_t max_bytes) {
  return parse_json(read_file_bytes(path, max_bytes), path);
}

}  // namespace upperface
