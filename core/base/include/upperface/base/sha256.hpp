// SHA-256 (FIPS 180-4) of bytes and files, for the checksums of study manifests.
#pragma once
#include <array>
#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

namespace upperface {

class Sha256 {
 public:
  Sha256();
  void update(const void* data, size_t size);
  void update(std::string_view s) { update(s.data(), s.size()); }
  std::array<uint8_t, 32> digest();  // finishes; the object must not be updated afterwards
  std::string hex();                 // digest() as 64 lowercase hex digits

 private:
  void block(const uint8_t* p);
  std::array<uint32_t, 8> h_;
  std::array<uint8_t, 64> buf_{};
  size_t used_ = 0;
  uint64_t bits_ = 0;
  bool done_ = false;
};

std::string sha256_hex(std::string_view bytes);
// Streams the file; throws FileError when it cannot be read.
std::string sha256_file(const std::filesystem::path& path);

}  // namespace upperface
