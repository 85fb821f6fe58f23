// Safetensors reading (with full layout validation) and writing (temporary file, then rename).
#include "upperface/formats/safetensors.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <cstring>
#include <fstream>
#include <limits>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"

namespace upperface {

namespace {
constexpr uint64_t kMaxHeaderBytes = 100ull << 20;  // a header beyond 100 MB is not a real file

bool parse_dtype(const std::string& s, DType& out) {
  if (s == "F32")
    out = DType::F32;
  else if (s == "F16")
    out = DType::F16;
  else if (s == "BF16")
    out = DType::BF16;
  else if (s == "I64")
    out = DType::I64;
  else
    return false;
  return true;
}

template <class T>
T load_le(const char* p) {  // the file is little-endian, as is every machine we build for
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}
}  // namespace

const char* dtype_name(DType t) {
  switch (t) {
    case DType::F32:
      return "F32";
    case DType::F16:
      return "F16";
    case DType::BF16:
      return "BF16";
    case DType::I64:
      return "I64";
  }
  return "?";
}

int dtype_size(DType t) {
  switch (t) {
    case DType::F32:
      return 4;
    case DType::F16:
      return 2;
    case DType::BF16:
      return 2;
    case DType::I64:
      return 8;
  }
  return 0;
}

std::string shape_str(const Shape& s) {
  std::string r = "[";
  for (size_t i = 0; i < s.size(); ++i) {
    if (i) r += ',';
    r += std::to_string(s[i]);
  }
  r += ']';
  return r;
}

int64_t numel(const Shape& s) {
  int64_t n = 1;
  for (auto d : s) n *= d;
  return n;
}

SafeTensors SafeTensors::read(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw FileError(path, "no such file");
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) throw FileError(path, "cannot open for reading");
  const auto size = static_cast<std::streamoff>(f.tellg());
  f.seekg(0);
  std::vector<char> bytes(static_cast<size_t>(size));
  if (size > 0 && !f.read(bytes.data(), size)) throw FileError(path, "read error");
  return parse(std::move(bytes), path);
}

SafeTensors SafeTensors::parse(std::vector<char> bytes, const std::filesystem::path& path) {
  SafeTensors st;
  st.path_ = path;
  if (bytes.size() < 8)
    throw FileError(path, "not a safetensors file: " + std::to_string(bytes.size()) +
                              " bytes, shorter than the 8-byte header length");
  const uint64_t hlen = load_le<uint64_t>(bytes.data());
  if (hlen < 2 || hlen > kMaxHeaderBytes || hlen > bytes.size() - 8)
    throw FileError(path, "not a safetensors file: header length " + std::to_string(hlen) +
                              " does not fit the file's " + std::to_string(bytes.size()) + " bytes");
  const nlohmann::json header = parse_json(std::string_view(bytes.data() + 8, static_cast<size_t>(hlen)),
                                           path, "safetensors header is not valid JSON");
  if (!header.is_object()) throw FileError(path, "safetensors header is not a JSON object");
  st.data_start_ = 8 + hlen;
  const size_t data_size = bytes.size() - st.data_start_;

  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const auto& v = it.value();
    if (name == "__metadata__") {
      if (!v.is_object()) throw FileError(path, "__metadata__ is not an object");
      for (auto m = v.begin(); m != v.end(); ++m) {
        if (!m.value().is_string()) throw FileError(path, "__metadata__." + m.key() + " is not a string");
        st.metadata_[m.key()] = m.value().get<std::string>();
      }
      continue;
    }
    if (!v.is_object() || !v.contains("dtype") || !v.contains("shape") || !v.contains("data_offsets"))
      throw FileError(path, name + ": header entry needs dtype, shape and data_offsets");
    TensorInfo t;
    t.name = name;
    if (!v["dtype"].is_string() || !parse_dtype(v["dtype"].get<std::string>(), t.dtype))
      throw FileError(path, name + ": unsupported dtype " + v["dtype"].dump() + " (F32, F16, BF16, I64)");
    if (!v["shape"].is_array()) throw FileError(path, name + ": shape is not an array");
    uint64_t n = 1;
    bool too_big = false;  // more elements than the file has bytes: no overflow in the arithmetic
    for (const auto& d : v["shape"]) {
      if (!d.is_number_integer() || d.get<int64_t>() < 0)
        throw FileError(path, name + ": shape " + v["shape"].dump() + " has a non-natural dimension");
      t.shape.push_back(d.get<int64_t>());
      const auto dim = static_cast<uint64_t>(t.shape.back());
      if (dim != 0 && n > data_size / dim) too_big = true;
      n = too_big ? n : n * dim;
    }
    if (std::find(t.shape.begin(), t.shape.end(), 0) != t.shape.end()) too_big = false, n = 0;
    const auto& off = v["data_offsets"];
    if (!off.is_array() || off.size() != 2 || !off[0].is_number_unsigned() || !off[1].is_number_unsigned())
      throw FileError(path, name + ": data_offsets must be two natural numbers");
    t.begin = off[0].get<uint64_t>();
    t.end = off[1].get<uint64_t>();
    if (t.begin > t.end || t.end > data_size)
      throw FileError(path, name + ": data_offsets [" + std::to_string(t.begin) + "," +
                                std::to_string(t.end) + "] outside the data section of " +
                                std::to_string(data_size) + " bytes");
    const uint64_t want = too_big ? 0 : n * static_cast<uint64_t>(dtype_size(t.dtype));
    if (too_big || want != t.end - t.begin)
      throw FileError(path, name + ": " + std::to_string(t.end - t.begin) + " bytes for shape " +
                                shape_str(t.shape) + " of " + dtype_name(t.dtype) + ", expected " +
                                (too_big ? std::string("more than the file holds") : std::to_string(want)));
    st.tensors_.push_back(std::move(t));
  }
  std::sort(st.tensors_.begin(), st.tensors_.end(), [](const TensorInfo& a, const TensorInfo& b) {
    return a.begin != b.begin ? a.begin < b.begin : a.end < b.end;
  });
  size_t pos = 0;
  for (const auto& t : st.tensors_) {
    if (t.begin < pos) throw FileError(path, t.name + ": data overlaps the previous tensor's");
    if (t.begin > pos)
      throw FileError(path, t.name + ": " + std::to_string(t.begin - pos) + " unused bytes before its data");
    pos = t.end;
  }
  if (pos != data_size)
    throw FileError(path, std::to_string(data_size - pos) +
                              " bytes after the last tensor's data (truncated "
                              "header or trailing garbage)");
  for (size_t i = 0; i < st.tensors_.size(); ++i) st.index_[st.tensors_[i].name] = i;
  st.bytes_ = std::move(bytes);
  return st;
}

const TensorInfo* SafeTensors::find(const std::string& name) const {
  auto it = index_.find(name);
  return it == index_.end() ? nullptr : &tensors_[it->second];
}

const TensorInfo& SafeTensors::at(const std::string& name) const {
  const TensorInfo* t = find(name);
  if (!t) throw FileError(path_, "missing tensor " + name);
  return *t;
}

void SafeTensors::read_floats(const TensorInfo& t, float* dst) const {
  const char* p = bytes_.data() + data_start_ + t.begin;
  const int64_t n = numel(t.shape);
  switch (t.dtype) {
    case DType::F32:
      std::memcpy(dst, p, static_cast<size_t>(n) * 4);
      break;
    case DType::F16:
      for (int64_t i = 0; i < n; ++i)
        dst[i] = static_cast<float>(Eigen::numext::bit_cast<Eigen::half>(load_le<uint16_t>(p + 2 * i)));
      break;
    case DType::BF16:
      for (int64_t i = 0; i < n; ++i)
        dst[i] = static_cast<float>(Eigen::numext::bit_cast<Eigen::bfloat16>(load_le<uint16_t>(p + 2 * i)));
      break;
    case DType::I64:
      throw FileError(path_, t.name + ": is I64, expected a float tensor (F32, F16 or BF16)");
  }
}

std::vector<float> SafeTensors::floats(const std::string& name) const {
  const TensorInfo& t = at(name);
  std::vector<float> out(static_cast<size_t>(numel(t.shape)));
  read_floats(t, out.data());
  return out;
}

std::vector<int64_t> SafeTensors::ints(const std::string& name) const {
  const TensorInfo& t = at(name);
  const int64_t n = numel(t.shape);
  std::vector<int64_t> out(static_cast<size_t>(n));
  if (t.dtype == DType::I64) {
    std::memcpy(out.data(), bytes_.data() + data_start_ + t.begin, static_cast<size_t>(n) * 8);
    return out;
  }
  std::vector<float> f(static_cast<size_t>(n));
  read_floats(t, f.data());
  for (int64_t i = 0; i < n; ++i) {
    if (f[i] != std::floor(f[i]) || std::abs(f[i]) > 1e9f)
      throw FileError(
          path_, name + ": expected integers, element " + std::to_string(i) + " is " + std::to_string(f[i]));
    out[i] = static_cast<int64_t>(f[i]);
  }
  return out;
}

void SafeTensorsWriter::add(const std::string& name, const Shape& shape, const float* data, DType dtype) {
  Entry e{name, dtype, shape, {}};
  const int64_t n = numel(shape);
  e.bytes.resize(static_cast<size_t>(n) * static_cast<size_t>(dtype_size(dtype)));
  char* p = e.bytes.data();
  switch (dtype) {
    case DType::F32:
      if (n) std::memcpy(p, data, static_cast<size_t>(n) * 4);
      break;
    case DType::F16:
      for (int64_t i = 0; i < n; ++i) {
        const uint16_t b = Eigen::numext::bit_cast<uint16_t>(Eigen::half(data[i]));
        std::memcpy(p + 2 * i, &b, 2);
      }
      break;
    case DType::BF16:
      for (int64_t i = 0; i < n; ++i) {
        const uint16_t b = Eigen::numext::bit_cast<uint16_t>(Eigen::bfloat16(data[i]));
        std::memcpy(p + 2 * i, &b, 2);
      }
      break;
    case DType::I64:
      throw Error("safetensors writer: " + name + ": float data cannot be stored as I64");
  }
  entries_.push_back(std::move(e));
}

void SafeTensorsWriter::add(const std::string& name, const Shape& shape, const int64_t* data) {
  Entry e{name, DType::I64, shape, {}};
  e.bytes.resize(static_cast<size_t>(numel(shape)) * 8);
  if (!e.bytes.empty()) std::memcpy(e.bytes.data(), data, e.bytes.size());
  entries_.push_back(std::move(e));
}

void SafeTensorsWriter::write(const std::filesystem::path& path) const {
  nlohmann::json header = nlohmann::json::object();
  if (!metadata_.empty()) header["__metadata__"] = metadata_;
  size_t pos = 0;
  for (const auto& e : entries_) {
    header[e.name] = {
        {"dtype", dtype_name(e.dtype)}, {"shape", e.shape}, {"data_offsets", {pos, pos + e.bytes.size()}}};
    pos += e.bytes.size();
  }
  std::string h = header.dump();
  while ((h.size() + 8) % 8) h += ' ';  // align the data section to 8 bytes, as the reference writer does
  const uint64_t hlen = h.size();
  write_atomic(path, [&](const std::filesystem::path& tmp) {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) throw FileError(path, "cannot open for writing");
    f.write(reinterpret_cast<const char*>(&hlen), 8);
    f.write(h.data(), static_cast<std::streamsize>(h.size()));
    for (const auto& e : entries_) f.write(e.bytes.data(), static_cast<std::streamsize>(e.bytes.size()));
    f.flush();
    if (!f) throw FileError(path, "write error (disk full?)");
  });
}

}  // namespace upperface
