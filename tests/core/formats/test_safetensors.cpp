// Safetensors reading and writing: dtype round trips, known half/bfloat16 bit patterns, and one clear
// error for every malformed layout (files crafted byte by byte here).
#include <doctest/doctest.h>

#include <cstring>
#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"

using namespace upperface;

namespace {
// A file from a literal JSON header and raw data bytes.
std::filesystem::path craft(const std::filesystem::path& dir, const std::string& name,
                            const std::string& header, const std::string& data,
                            long header_len_override = -1) {
  const auto p = dir / name;
  std::ofstream f(p, std::ios::binary);
  const uint64_t n = header_len_override >= 0 ? uint64_t(header_len_override) : header.size();
  f.write(reinterpret_cast<const char*>(&n), 8);
  f << header << data;
  return p;
}
std::string error_of(const std::filesystem::path& p) {
  try {
    SafeTensors::read(p);
  } catch (const FileError& e) {
    return e.what();
  }
  return "";
}
std::string floats_bytes(std::initializer_list<float> v) {
  std::string s(v.size() * 4, '\0');
  std::memcpy(s.data(), v.begin(), s.size());
  return s;
}
}  // namespace

TEST_CASE("safetensors round trip in F32, F16, BF16 and I64, with metadata") {
  const auto dir = test::scratch("safetensors_roundtrip");
  const std::vector<float> x{1.0f, -2.0f, 0.5f, 3.14159f, -0.001f, 65504.0f};
  const std::vector<int64_t> k{0, 5, -7, int64_t(1) << 40};
  SafeTensorsWriter w;
  w.set_metadata("note", "hello");
  w.add("a32", {2, 3}, x.data(), DType::F32);
  w.add("a16", {6}, x.data(), DType::F16);
  w.add("abf", {3, 2}, x.data(), DType::BF16);
  w.add("ints", {4}, k.data());
  w.write(dir / "t.safetensors");
  for (const auto& e : std::filesystem::directory_iterator(dir))  // no temporary file is left
    CHECK(e.path().filename() == "t.safetensors");
  const auto st = SafeTensors::read(dir / "t.safetensors");
  CHECK(st.metadata().at("note") == "hello");
  CHECK(st.at("a32").shape == Shape{2, 3});
  CHECK(st.at("a16").dtype == DType::F16);
  CHECK(st.floats("a32") == x);
  const auto h = st.floats("a16"), b = st.floats("abf");
  for (size_t i = 0; i < x.size(); ++i) {
    CHECK(h[i] == doctest::Approx(x[i]).epsilon(1e-3));  // half: 11-bit mantissa
    CHECK(b[i] == doctest::Approx(x[i]).epsilon(8e-3));  // bfloat16: 8-bit mantissa
  }
  CHECK(st.ints("ints") == k);
  CHECK_THROWS_AS(st.floats("ints"), FileError);
  CHECK_THROWS_AS(st.at("nope"), FileError);
}

TEST_CASE("half and bfloat16 decode the IEEE bit patterns") {
  const auto dir = test::scratch("safetensors_bits");
  // F16: 1.0 = 0x3C00, -2.0 = 0xC000, 0.5 = 0x3800; BF16: 1.0 = 0x3F80, -2.0 = 0xC000.
  const std::string f16("\x00\x3C\x00\xC0\x00\x38", 6), bf16("\x80\x3F\x00\xC0", 4);
  const auto p = craft(dir, "bits.safetensors",
                       R"({"h":{"dtype":"F16","shape":[3],"data_offsets":[0,6]},)"
                       R"("b":{"dtype":"BF16","shape":[2],"data_offsets":[6,10]}})",
                       f16 + bf16);
  const auto st = SafeTensors::read(p);
  CHECK(st.floats("h") == std::vector<float>{1.0f, -2.0f, 0.5f});
  CHECK(st.floats("b") == std::vector<float>{1.0f, -2.0f});
}

TEST_CASE("malformed safetensors files get one clear error each") {
  const auto dir = test::scratch("safetensors_bad");
  const std::string d8 = floats_bytes({1, 2});
  const std::string ok = R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
  CHECK(error_of(craft(dir, "ok.safetensors", ok, d8)).empty());
  CHECK(error_of(dir / "missing.safetensors").find("no such file") != std::string::npos);
  { std::ofstream(dir / "empty.safetensors"); }
  CHECK(error_of(dir / "empty.safetensors").find("shorter than the 8-byte header length") !=
        std::string::npos);
  CHECK(error_of(craft(dir, "hlen.safetensors", ok, d8, 1000000)).find("header length 1000000") !=
        std::string::npos);
  CHECK(error_of(craft(dir, "json.safetensors", "{not json", d8)).find("not valid JSON") !=
        std::string::npos);
  CHECK(error_of(
            craft(dir, "dtype.safetensors", R"({"a":{"dtype":"F64","shape":[1],"data_offsets":[0,8]}})", d8))
            .find("unsupported dtype \"F64\"") != std::string::npos);
  CHECK(error_of(
            craft(dir, "range.safetensors", R"({"a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", d8))
            .find("outside the data section") != std::string::npos);
  CHECK(error_of(
            craft(dir, "size.safetensors", R"({"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})", d8))
            .find("8 bytes for shape [3] of F32, expected 12") != std::string::npos);
  CHECK(error_of(craft(dir, "overlap.safetensors",
                       R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                       R"("b":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})",
                       d8))
            .find("overlaps") != std::string::npos);
  CHECK(
      error_of(craft(dir, "gap.safetensors", R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", d8))
          .find("unused bytes") != std::string::npos);
  CHECK(error_of(
            craft(dir, "trail.safetensors", R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", d8))
            .find("after the last tensor") != std::string::npos);
  CHECK(error_of(craft(dir, "huge.safetensors",
                       R"({"a":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,8]}})", d8))
            .find("more than the file holds") != std::string::npos);
  CHECK(error_of(
            craft(dir, "neg.safetensors", R"({"a":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", d8))
            .find("non-natural dimension") != std::string::npos);
  // Truncated: a header promising more data than is there.
  CHECK(error_of(craft(dir, "trunc.safetensors", ok, d8.substr(0, 5))).find("outside the data section") !=
        std::string::npos);
  // Every message starts with the file's path.
  CHECK(error_of(dir / "empty.safetensors").rfind((dir / "empty.safetensors").string(), 0) == 0);
}
