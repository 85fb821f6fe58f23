// Atomic save (temp + fsync + rename) and checked whole-file read.
#include "upperface/base/atomic_write.hpp"

#include <fcntl.h>
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <charconv>
#include <cstring>
#include <fstream>
#include <mutex>
#include <set>
#include <sstream>

#include "upperface/base/error.hpp"
#include "upperface/base/progress.hpp"

namespace upperface {

namespace fs = std::filesystem;

namespace {

std::string errno_text(int e) { return std::strerror(e); }

// The PID of a temporary file's name, `.NAME.partial-PID-N` followed by nothing or `.EXT`; 0 when
// the name is not one.
pid_t partial_pid(const std::string& name) {
  static constexpr std::string_view tag = ".partial-";
  if (name.size() < 2 || name[0] != '.') return 0;
  const size_t at = name.rfind(tag);
  if (at == std::string::npos || at < 1) return 0;
  const char* p = name.data() + at + tag.size();
  const char* end = name.data() + name.size();
  long long pid = 0, n = 0;
  auto r = std::from_chars(p, end, pid);
  if (r.ec != std::errc() || r.ptr == p || r.ptr == end || *r.ptr != '-' || pid <= 0 || pid > INT32_MAX) return 0;
  const char* q = r.ptr + 1;
  r = std::from_chars(q, end, n);
  if (r.ec != std::errc() || r.ptr == q || (r.ptr != end && *r.ptr != '.')) return 0;
  return pid_t(pid);
}

// Clears stale temporaries in `dir` the first time this process saves there.
void remove_stale_partials_once(const fs::path& dir) noexcept {
  static std::mutex mutex;
  static std::set<std::string> cleared;
  std::error_code ec;
  fs::path key = fs::absolute(dir.empty() ? fs::path(".") : dir, ec).lexically_normal();
  if (ec) return;
  {
    std::lock_guard lock(mutex);
    if (!cleared.insert(key.string()).second) return;
  }
  remove_stale_partials(key);
}

}  // namespace

std::size_t remove_stale_partials(const fs::path& dir) noexcept {
  std::size_t removed = 0;
  try {
    std::error_code ec;
    const pid_t self = ::getpid();
    for (fs::directory_iterator it(dir.empty() ? fs::path(".") : dir, ec), end; !ec && it != end;
         it.increment(ec)) {
      const pid_t pid = partial_pid(it->path().filename().string());
      if (pid == 0 || pid == self) continue;
      std::error_code ec2;
      if (!it->is_regular_file(ec2) || ec2) continue;
      // ESRCH: no such process. EPERM means it runs under another user: keep its file.
      if (::kill(pid, 0) == 0 || errno != ESRCH) continue;
      if (::unlink(it->path().c_str()) == 0) ++removed;
    }
  } catch (...) {  // a path that cannot be converted, out of memory: leave the folder as it is
  }
  return removed;
}

AtomicFile::AtomicFile(fs::path path) : path_(std::move(path)) {
  static std::atomic<long> counter{0};
  const fs::path dir = path_.parent_path();
  if (!dir.empty() && !fs::is_directory(dir))
    throw FileError(path_, "cannot write: folder " + dir.string() + " does not exist");
  // Built with += (not +) to dodge a GCC 12 -Wrestrict false alarm.
  std::string name = ".";
  name += path_.stem().string();
  name += ".partial-" + std::to_string(::getpid()) + "-" + std::to_string(counter++);
  name += path_.extension().string();
  temp_ = dir / name;
  remove_stale_partials_once(dir);
  open_ = true;
}

AtomicFile::AtomicFile(AtomicFile&& other) noexcept
    : path_(std::move(other.path_)), temp_(std::move(other.temp_)), open_(other.open_) {
  other.open_ = false;
}

AtomicFile& AtomicFile::operator=(AtomicFile&& other) noexcept {
  if (this != &other) {
    discard();
    path_ = std::move(other.path_);
    temp_ = std::move(other.temp_);
    open_ = other.open_;
    other.open_ = false;
  }
  return *this;
}

AtomicFile::~AtomicFile() { discard(); }

void AtomicFile::discard() noexcept {
  if (!open_) return;
  open_ = false;
  ::unlink(temp_.c_str());
}

void AtomicFile::commit() {
  if (!open_) throw FileError(path_, "cannot replace the file: its temporary file was already used");
  // fsync so that the rename never exposes an empty file after a crash.
  const int fd = ::open(temp_.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int e = errno;
    discard();
    throw FileError(path_, e == ENOENT ? std::string("cannot write: nothing was written")
                                       : "cannot write: " + errno_text(e));
  }
  if (::fsync(fd) != 0) {
    const int e = errno;
    ::close(fd);
    discard();
    throw FileError(path_, "cannot write: " + errno_text(e));
  }
  ::close(fd);
  if (::rename(temp_.c_str(), path_.c_str()) != 0) {
    const int e = errno;
    discard();
    throw FileError(path_, "cannot replace the file: " + errno_text(e));
  }
  open_ = false;
}

void write_atomic(const fs::path& path, const std::function<void(const fs::path& temp)>& writer) {
  AtomicFile file(path);
  try {
    writer(file.temp());
  } catch (const FileError& e) {
    if (e.path() == path) throw;
    throw FileError(path, describe(e));
  } catch (const Interrupted&) {
    throw;
  } catch (const std::exception& e) {
    throw FileError(path, describe(e));
  }
  file.commit();
}

void write_file_atomic(const fs::path& path, std::string_view contents) {
  write_atomic(path, [&](const fs::path& tmp) {
    const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) throw FileError(path, "cannot write: " + errno_text(errno));
    const char* p = contents.data();
    size_t left = contents.size();
    while (left > 0) {
      const ssize_t n = ::write(fd, p, left);
      if (n < 0) {
        if (errno == EINTR) continue;
        const int e = errno;
        ::close(fd);
        throw FileError(path, "cannot write: " + errno_text(e));
      }
      p += n;
      left -= size_t(n);
    }
    if (::close(fd) != 0) throw FileError(path, "cannot write: " + errno_text(errno));
  });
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
