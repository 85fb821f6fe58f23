// Parameters in one flat float buffer with named views, as the LSTM baseline and the trainers keep
// them, and reading them from a safetensors checkpoint.
#pragma once
#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace upperface {

// One named tensor inside the flat parameter buffer.
struct ParamView {
  std::string name;            // checkpoint tensor name
  std::vector<int64_t> shape;  // row-major
  size_t offset = 0;           // in floats, into the buffer
  size_t numel() const;
};

// Fills params[v.offset ..] from `path` for every view; throws FileError naming the tensor with
// `got [..], expected [..]` on a mismatch, or a missing tensor (`arch` names the expected kind).
void read_params(const std::filesystem::path& path, const std::vector<ParamView>& views, float* params,
                 const std::string& arch);

// The checks of read_params without reading: run before allocating a buffer sized from a config,
// so that a small file whose config implies gigabytes is refused before the allocation.
void check_params(const std::filesystem::path& path, const std::vector<ParamView>& views,
                  const std::string& arch);

}  // namespace upperface
