// Reads a whole binary file (embedding tables, .npy matrices) with one clear error per failure.
#pragma once
#include <filesystem>
#include <fstream>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::detail {

// `cannot_open` is the message for a file that cannot be opened; larger than 16 GiB is absurd.
inline std::string read_binary_file(const std::filesystem::path& path, const std::string& cannot_open) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw FileError(path, cannot_open);
  f.seekg(0, std::ios::end);
  const std::streamoff size = f.tellg();
  if (size < 0) throw FileError(path, "cannot determine the file size");
  if (size > (std::streamoff(1) << 34))
    throw FileError(path, "absurdly large (" + std::to_string(size) + " bytes)");
  std::string data(size_t(size), '\0');
  f.seekg(0);
  f.read(data.data(), size);
  if (f.bad()) throw FileError(path, "read error");
  return data;
}

}  // namespace upperface::detail
