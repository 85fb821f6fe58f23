// Exceptions with context. The core never prints; `main` maps these to one message and an exit code.
#pragma once
#include <exception>
#include <filesystem>
#include <stdexcept>
#include <string>

namespace upperface {

// A failure at run time (bad file, bad data, I/O). Exit code 1.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// A failure tied to one file: the message always starts with the file's path.
class FileError : public Error {
 public:
  FileError(const std::filesystem::path& path, const std::string& what)
      : Error(path.string() + ": " + what), path_(path) {}
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

// A command-line usage error. Exit code 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Joins a (possibly nested, via std::throw_with_nested) exception chain into one line.
inline std::string describe(const std::exception& e) {
  std::string s = e.what();
  try {
    std::rethrow_if_nested(e);
  } catch (const std::exception& inner) {
    s += ": " + describe(inner);
  } catch (...) {
    s += ": unknown error";
  }
  return s;
}

}  // namespace upperface
