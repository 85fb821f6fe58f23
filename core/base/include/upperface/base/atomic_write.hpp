// Whole-file I/O for the core's file formats: atomic save (temp file + fsync + rename) and checked read.
#pragma once
#include <cstddef>
#include <filesystem>
#include <functional>
#include <string>
#include <string_view>

namespace upperface {

// A temporary file beside `path`: in the same folder, so that the rename is atomic, hidden, and
// with the same extension, so that a program choosing its format by the name writes the right one.
// commit() flushes it to disk and renames it over `path`; destroyed uncommitted, it is removed.
// Usage, for writers that cannot hand over the whole file in one call (a video encoder):
//   AtomicFile f("out.mp4");  encode_into(f.temp());  f.commit();
class AtomicFile {
 public:
  // Throws FileError(path, ...) when the folder does not exist.
  explicit AtomicFile(std::filesystem::path path);
  AtomicFile(AtomicFile&& other) noexcept;
  AtomicFile& operator=(AtomicFile&& other) noexcept;
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile();

  const std::filesystem::path& path() const { return path_; }
  const std::filesystem::path& temp() const { return temp_; }
  // fsync, then rename over path(). Throws FileError(path, ...) (the temporary file is removed).
  void commit();
  // Removes the temporary file now (nothing happens to path()).
  void discard() noexcept;

 private:
  std::filesystem::path path_, temp_;
  bool open_ = false;
};

// Removes the temporary files that saves into `dir` left behind when their process died mid-save
// (kill -9, a crash, power loss): hidden `.NAME.partial-PID-N.EXT` files whose PID is not a running
// process. A PID that is running (even another user's) keeps its file, as does this process.
// AtomicFile calls it once per folder and process, before the first save into that folder, so the
// next save of a target (or into its folder) clears what an earlier killed save left. Never throws
// (an unreadable folder or a file that cannot be removed is left as it is); returns how many it removed.
std::size_t remove_stale_partials(const std::filesystem::path& dir) noexcept;

// Creates `path` through `writer(temp)`, which writes the whole file at `temp` (by any means:
// a stream, libsndfile, a glTF writer, another program); then fsync and rename over `path`, so a
// reader never sees a half-written file. On any failure the temporary file is removed and the
// error names `path`: a FileError naming `path` and Interrupted pass unchanged, any other
// exception becomes FileError(path, its message).
void write_atomic(const std::filesystem::path& path,
                  const std::function<void(const std::filesystem::path& temp)>& writer);

// write_atomic of `contents`, written as they are (no newline translation).
void write_file_atomic(const std::filesystem::path& path, std::string_view contents);

// Reads a whole file as bytes. Throws FileError when it is missing, a folder, unreadable, or
// larger than `max_bytes` (an absurd size for a text format).
std::string read_file_bytes(const std::filesystem::path& path, std::size_t max_bytes = std::size_t(1) << 30);

}  // namespace upperface
