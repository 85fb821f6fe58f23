// The subcommand registry and argument reader of the `upperface` program.
#pragma once
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/error.hpp"

namespace upperface::cli {

// Arguments of one subcommand. Options are taken out as they are read; whatever is left that
// looks like an option at finish() is a usage error. Every value is checked, never assumed.
class Args {
 public:
  Args(std::string command, std::vector<std::string> tokens);

  // `--name VALUE` or `--name=VALUE`; `names` lists aliases such as {"-o", "--output"}.
  std::optional<std::string> value(std::initializer_list<std::string_view> names);
  std::string value_or(std::initializer_list<std::string_view> names, std::string fallback);
  std::string required(std::initializer_list<std::string_view> names);
  double number(std::initializer_list<std::string_view> names, double fallback);
  long integer(std::initializer_list<std::string_view> names, long fallback);
  // A repeatable option: every occurrence, in order.
  std::vector<std::string> values(std::initializer_list<std::string_view> names);
  bool flag(std::initializer_list<std::string_view> names);
  // Positional arguments (call after every option was read). Checks the count.
  std::vector<std::string> positionals(size_t min, size_t max);
  const std::string& command() const { return command_; }

 private:
  std::string command_;
  std::vector<std::string> tokens_;
};

struct Command {
  const char* name;
  const char* summary;  // one line for `upperface --help`
  const char* usage;    // full text for `upperface NAME --help`
  int (*run)(Args& args);
};

// Commands register themselves from their own source file:
//   static const cli::Registration reg{{"f0", "summary", "usage...", &run_f0}};
struct Registration {
  explicit Registration(Command c);
};

const std::vector<Command>& commands();

}  // namespace upperface::cli
