// Parser of CMU ARCTIC's festival-style prompt list.
#include "upperface/text/arctic.hpp"

#include <fstream>
#include <set>

#include "upperface/base/error.hpp"

namespace upperface {

std::vector<Prompt> parse_arctic_prompts(std::string_view data, const std::filesystem::path& path) {
  std::vector<Prompt> out;
  std::set<std::string> seen;
  size_t line_no = 0, pos = 0;
  while (pos < data.size()) {
    size_t nl = data.find('\n', pos);
    if (nl == std::string_view::npos) nl = data.size();
    std::string_view line = data.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    auto fail = [&](const std::string& what) {
      throw FileError(path, "line " + std::to_string(line_no) + ": " + what + " (expected ( id \"text\" ))");
    };
    size_t i = 0;
    auto skip_ws = [&] {
      while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    };
    skip_ws();
    if (i == line.size()) continue;
    if (line[i] != '(') fail("does not start with '('");
    ++i;
    skip_ws();
    size_t id0 = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '"' && line[i] != ')') ++i;
    Prompt p;
    p.id = std::string(line.substr(id0, i - id0));
    if (p.id.empty()) fail("no prompt id");
    skip_ws();
    if (i == line.size() || line[i] != '"') fail("no quoted text after '" + p.id + "'");
    ++i;
    bool closed = false;
    for (; i < line.size(); ++i) {
      if (line[i] == '\\' && i + 1 < line.size() && (line[i + 1] == '"' || line[i + 1] == '\\')) {
        p.text += line[++i];
      } else if (line[i] == '"') {
        closed = true;
        ++i;
        break;
      } else {
        p.text += line[i];
      }
    }
    if (!closed) fail("unterminated quote");
    skip_ws();
    if (i == line.size() || line[i] != ')') fail("no ')' after the text");
    ++i;
    skip_ws();
    if (i != line.size()) fail("trailing characters after ')'");
    if (p.text.find_first_not_of(" \t") == std::string::npos) fail("empty text for '" + p.id + "'");
    if (!seen.insert(p.id).second) fail("duplicate prompt id '" + p.id + "'");
    out.push_back(std::move(p));
  }
  if (out.empty()) throw FileError(path, "no prompts");
  return out;
}

std::vector<Prompt> read_arctic_prompts(const std::filesystem::path& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw FileError(path, "cannot open");
  std::string data((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  if (data.size() > (64u << 20)) throw FileError(path, "absurdly large for a prompt list");
  return parse_arctic_prompts(data, path);
}

}  // namespace upperface
