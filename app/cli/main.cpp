// Entry point of `upperface`: dispatches to a registered subcommand and maps errors to exit codes
// (0 success, 1 failure at run time, 2 usage error), printing one clear message.
#include <algorithm>
#include <charconv>
#include <csignal>
#include <cstdio>
#include <iostream>

#include "command.hpp"

namespace upperface::cli {

namespace {
std::vector<Command>& registry() {
  static std::vector<Command> r;
  return r;
}
bool matches(std::string_view tok, std::initializer_list<std::string_view> names) {
  return std::find(names.begin(), names.end(), tok) != names.end();
}
std::string joined(std::initializer_list<std::string_view> names) {
  std::string s;
  for (auto n : names) s += (s.empty() ? "" : "/") + std::string(n);
  return s;
}
}  // namespace

Registration::Registration(Command c) { registry().push_back(c); }

const std::vector<Command>& commands() {
  auto& r = registry();
  std::sort(r.begin(), r.end(),
            [](const Command& a, const Command& b) { return std::string_view(a.name) < b.name; });
  return r;
}

Args::Args(std::string command, std::vector<std::string> tokens)
    : command_(std::move(command)), tokens_(std::move(tokens)) {}

std::optional<std::string> Args::value(std::initializer_list<std::string_view> names) {
  std::optional<std::string> out;
  for (size_t i = 0; i < tokens_.size();) {
    const std::string& t = tokens_[i];
    auto eq = t.find('=');
    if (t.rfind("-", 0) == 0 && eq != std::string::npos && matches(t.substr(0, eq), names)) {
      out = t.substr(eq + 1);
      tokens_.erase(tokens_.begin() + static_cast<long>(i));
    } else if (matches(t, names)) {
      if (i + 1 >= tokens_.size())
        throw UsageError("option " + t + " needs a value");
      out = tokens_[i + 1];
      tokens_.erase(tokens_.begin() + static_cast<long>(i), tokens_.begin() + static_cast<long>(i) + 2);
    } else {
      ++i;
    }
  }
  return out;
}

std::vector<std::string> Args::values(std::initializer_list<std::string_view> names) {
  std::vector<std::string> out;
  for (size_t i = 0; i < tokens_.size();) {
    if (matches(tokens_[i], names)) {
      if (i + 1 >= tokens_.size()) throw UsageError("option " + tokens_[i] + " needs a value");
      out.push_back(tokens_[i + 1]);
      tokens_.erase(tokens_.begin() + static_cast<long>(i), tokens_.begin() + static_cast<long>(i) + 2);
    } else {
      ++i;
    }
  }
  return out;
}

std::string Args::value_or(std::initializer_list<std::string_view> names, std::string fallback) {
  auto v = value(names);
  return v ? *v : fallback;
}

std::string Args::required(std::initializer_list<std::string_view> names) {
  auto v = value(names);
  if (!v) throw UsageError("missing required option " + joined(names));
  return *v;
}

double Args::number(std::initializer_list<std::string_view> names, double fallback) {
  auto v = value(names);
  if (!v) return fallback;
  try {
    size_t used = 0;
    double d = std::stod(*v, &used);
    if (used != v->size()) throw std::invalid_argument("trailing");
    return d;
  } catch (const std::exception&) {
    throw UsageError("option " + joined(names) + " needs a number, got '" + *v + "'");
  }
}

long Args::integer(std::initializer_list<std::string_view> names, long fallback) {
  auto v = value(names);
  if (!v) return fallback;
  long x = 0;
  auto [p, ec] = std::from_chars(v->data(), v->data() + v->size(), x);
  if (ec != std::errc() || p != v->data() + v->size())
    throw UsageError("option " + joined(names) + " needs a whole number, got '" + *v + "'");
  return x;
}

bool Args::flag(std::initializer_list<std::string_view> names) {
  bool found = false;
  for (size_t i = 0; i < tokens_.size();) {
    if (matches(tokens_[i], names)) {
      found = true;
      tokens_.erase(tokens_.begin() + static_cast<long>(i));
    } else {
      ++i;
    }
  }
  return found;
}

std::vector<std::string> Args::positionals(size_t min, size_t max) {
  std::vector<std::string> out;
  for (const auto& t : tokens_) {
    if (t.size() > 1 && t[0] == '-' && !(t[1] >= '0' && t[1] <= '9') && t[1] != '.')
      throw UsageError("unknown option '" + t + "'");
    out.push_back(t);
  }
  tokens_.clear();
  if (out.size() < min || out.size() > max) {
    std::string want = (min == max) ? std::to_string(min) : std::to_string(min) + " to " + std::to_string(max);
    throw UsageError("expected " + want + " argument(s), got " + std::to_string(out.size()));
  }
  return out;
}

}  // namespace upperface::cli

namespace {
void print_overview() {
  std::printf("upperface %s: speech-driven upper-face and head gesture generation\n\n"
              "usage: upperface COMMAND [options]   (upperface COMMAND --help for details)\n\n"
              "commands:\n",
              UPPERFACE_VERSION);
  for (const auto& c : upperface::cli::commands()) std::printf("  %-14s %s\n", c.name, c.summary);
}
}  // namespace

int main(int argc, char** argv) {
  using namespace upperface;
  // A file-size limit (a quota, `ulimit -f`) then fails the write with EFBIG, which the save
  // reports naming its file, instead of killing the process mid-save.
  std::signal(SIGXFSZ, SIG_IGN);
  std::vector<std::string> tokens(argv + 1, argv + argc);
  if (tokens.empty()) {
    print_overview();
    return 2;
  }
  if (tokens[0] == "--help" || tokens[0] == "-h" || tokens[0] == "help") {
    print_overview();
    return 0;
  }
  if (tokens[0] == "--version") {
    std::printf("upperface %s\n", UPPERFACE_VERSION);
    return 0;
  }
  const auto& cmds = cli::commands();
  auto it = std::find_if(cmds.begin(), cmds.end(), [&](const cli::Command& c) { return tokens[0] == c.name; });
  if (it == cmds.end()) {
    std::fprintf(stderr, "upperface: unknown command '%s' (see upperface --help)\n", tokens[0].c_str());
    return 2;
  }
  std::vector<std::string> rest(tokens.begin() + 1, tokens.end());
  if (std::find(rest.begin(), rest.end(), "--help") != rest.end() ||
      std::find(rest.begin(), rest.end(), "-h") != rest.end()) {
    std::printf("%s", it->usage);
    return 0;
  }
  cli::Args args(it->name, std::move(rest));
  try {
    return it->run(args);
  } catch (const UsageError& e) {
    std::fprintf(stderr, "upperface %s: %s\n\n%s", it->name, e.what(), it->usage);
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "upperface %s: error: %s\n", it->name, describe(e).c_str());
    return 1;
  } catch (...) {
    std::fprintf(stderr, "upperface %s: error: unknown failure\n", it->name);
    return 1;
  }
}
