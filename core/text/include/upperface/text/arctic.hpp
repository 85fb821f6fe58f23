// CMU ARCTIC prompt lists (`cmuarctic.data`): one `( arctic_a0001 "Text of the prompt." )` per line.
#pragma once
#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace upperface {

struct Prompt {
  std::string id;    // "arctic_a0001"
  std::string text;  // the sentence, without the quotes
};

// Throws FileError naming the file and line for a malformed line, a duplicate id or an empty file.
// Blank lines are skipped; inside the quotes, \" and \\ are the only escapes (festival's syntax).
std::vector<Prompt> read_arctic_prompts(const std::filesystem::path& path);
std::vector<Prompt> parse_arctic_prompts(std::string_view data, const std::filesystem::path& path);

}  // namespace upperface
