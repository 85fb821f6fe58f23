// Safetensors files: named tensors (F32, F16, BF16, I64) behind a JSON header, read and written.
//
//   auto st = upperface::SafeTensors::read("model.safetensors");   // validates the whole layout
//   std::vector<float> w = st.floats("decoders.0.embed.weight");   // any float dtype -> f32
//   upperface::SafeTensorsWriter out;
//   out.add("logits", {3, 9, 24, 16}, logits.data(), upperface::DType::F32);
//   out.write("out.safetensors");                                  // temporary file, then rename
#pragma once
#include <cstdint>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace upperface {

enum class DType { F32, F16, BF16, I64 };
const char* dtype_name(DType t);
int dtype_size(DType t);

using Shape = std::vector<int64_t>;
std::string shape_str(const Shape& s);  // "[17,32]"
int64_t numel(const Shape& s);

struct TensorInfo {
  std::string name;
  DType dtype = DType::F32;
  Shape shape;
  size_t begin = 0, end = 0;  // byte offsets into the data section
};

class SafeTensors {
 public:
  // Reads and validates: header length, JSON, dtypes, shapes, offsets (in range, exactly the
  // tensor's size, non-overlapping and covering the data section). Throws FileError.
  static SafeTensors read(const std::filesystem::path& path);
  // The same from bytes already in memory (`path` only names the source in messages).
  static SafeTensors parse(std::vector<char> bytes, const std::filesystem::path& path);

  const std::filesystem::path& path() const { return path_; }
  // `__metadata__` (string -> string), empty when absent.
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  const std::vector<TensorInfo>& tensors() const { return tensors_; }  // sorted by offset
  const TensorInfo* find(const std::string& name) const;
  const TensorInfo& at(const std::string& name) const;  // throws FileError when missing

  // Converts a float tensor (F32/F16/BF16) into `dst` (numel floats). Throws on I64.
  void read_floats(const TensorInfo& t, float* dst) const;
  std::vector<float> floats(const std::string& name) const;
  // An I64 tensor (or an integral-valued float tensor) as int64.
  std::vector<int64_t> ints(const std::string& name) const;

 private:
  std::filesystem::path path_;
  std::vector<char> bytes_;
  size_t data_start_ = 0;
  std::map<std::string, std::string> metadata_;
  std::vector<TensorInfo> tensors_;
  std::map<std::string, size_t> index_;
};

class SafeTensorsWriter {
 public:
  void set_metadata(const std::string& key, const std::string& value) { metadata_[key] = value; }
  // Floats stored as `dtype` (F32, F16 or BF16, rounded to nearest even).
  void add(const std::string& name, const Shape& shape, const float* data, DType dtype = DType::F32);
  void add(const std::string& name, const Shape& shape, const int64_t* data);
  // Writes `path` atomically (write_atomic). Throws FileError.
  void write(const std::filesystem::path& path) const;

 private:
  struct Entry {
    std::string name;
    DType dtype;
    Shape shape;
    std::vector<char> bytes;
  };
  std::map<std::string, std::string> metadata_;
  std::vector<Entry> entries_;
};

}  // namespace upperface
