// Atomic save (temp + fsync + rename) and checked whole-file read.
#include "upperface/base/atomic_write.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

#include "upperface/base/error.hpp"

namespace upperface {

namespace fs = std::filesystem;

void write_file_atomic(const fs::path& path, std::string_view contents) {
  static std::atomic<long> counter{0};
  fs::path dir = path.parent_path();
  if (!dir.empty() && !fs::is_directory(dir))
    throw FileError(path, "cannot write: folder " + dir.string() + " does not exist");
  fs::path tmp = path;
  tmp += ".tmp." + std::to_string(::getpid()) + "." + std::to_string(counter++);
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw FileError(path, std::string("cannot write: ") + std::strerror(errno));
  const char* p = contents.data();
  size_t left = contents.size();
  while (left > 0) {
    ssize_t n = ::write(fd, p, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      int e = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      throw FileError(path, std::string("cannot write: ") + std::strerror(e));
    }
    p += n;
    left -= size_t(n);
  }
  // fsync so that the rename never exposes an empty file after a crash.
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    int e = errno;
    ::unlink(tmp.c_str());
    throw FileError(path, std::string("cannot write: ") + std::strerror(e));
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    int e = errno;
    ::unlink(tmp.c_str());
    throw FileError(path, std::string("cannot replace the file: ") + std::strerror(e));
  }
}

std::string read_file_bytes(const fs::path& path, std::size_t max_bytes) {
  std::error_code ec;
  auto st = fs::status(path, ec);
  if (ec || !fs::exists(st)) throw FileError(path, "file not found");
  if (fs::is_directory(st)) throw FileError(path, "is a folder, not a file");
  auto size = fs::file_size(path, ec);
  if (!ec && size > max_bytes)
    throw FileError(path, "file is " + std::to_string(size) + " bytes, more than the " +
                              std::to_string(max_bytes) + " this format allows");
  std::ifstream f(path, std::ios::binary);
  if (!f) throw FileError(path, std::string("cannot open: ") + std::strerror(errno));
  std::ostringstream ss;
  ss << f.rdbuf();
  if (f.bad()) throw FileError(path, "read error");
  return std::move(ss).str();
}

}  // namespace upperface
