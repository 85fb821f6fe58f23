// CMU ARCTIC prompt list: the bundled copy parses completely; malformed lines are clear errors.
#include <doctest/doctest.h>

#include <algorithm>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/text/arctic.hpp"

using namespace upperface;

TEST_CASE("the bundled CMU ARCTIC prompts: 1132 sentences, a and b sets") {
  auto p = read_arctic_prompts(std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets/cmuarctic.data");
  REQUIRE(p.size() == 1132);
  CHECK(p.front().id == "arctic_a0001");
  CHECK(p.front().text == "Author of the danger trail, Philip Steels, etc.");
  CHECK(p[1].text == "Not at this particular case, Tom, apologized Whittemore.");
  CHECK(std::count_if(p.begin(), p.end(), [](const Prompt& x) { return x.id.rfind("arctic_b", 0) == 0; }) ==
        539);
}

TEST_CASE("the bundled copy is the shared original") {
  REQUIRE_SHARED("data/text/cmuarctic.data");
  auto a = read_arctic_prompts(test::shared("data/text/cmuarctic.data"));
  auto b = read_arctic_prompts(std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets/cmuarctic.data");
  REQUIRE(a.size() == b.size());
  for (size_t i = 0; i < a.size(); ++i) CHECK(a[i].text == b[i].text);
}

TEST_CASE("malformed prompt lists name the file and line") {
  auto err = [](const std::string& s) {
    try {
      parse_arctic_prompts(s, "p.data");
    } catch (const FileError& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  CHECK(parse_arctic_prompts("( x1 \"Say \\\"hi\\\".\" )\n\n", "p.data")[0].text == "Say \"hi\".");
  CHECK(err("( x1 \"ok\" )\n( x2 \"unterminated )\n") ==
        "p.data: line 2: unterminated quote (expected ( id \"text\" ))");
  CHECK(err("x1 \"a\" )").find("line 1: does not start with '('") != std::string::npos);
  CHECK(err("( x1 \"a\" ) junk").find("trailing characters") != std::string::npos);
  CHECK(err("( x1 \"a\" )\n( x1 \"b\" )").find("duplicate prompt id 'x1'") != std::string::npos);
  CHECK(err("( x1 \"  \" )").find("empty text") != std::string::npos);
  CHECK(err("\n\n").find("no prompts") != std::string::npos);
  CHECK_THROWS_WITH_AS(read_arctic_prompts("/nonexistent/p.data"), "/nonexistent/p.data: cannot open",
                       FileError);
}
