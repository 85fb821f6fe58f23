// The trainer's and corpus's view of the safetensors reader/writer: the core's
// upperface/formats/safetensors.hpp.
#pragma once
#include <string>

#include "upperface/base/atomic_write.hpp"
#include "upperface/formats/safetensors.hpp"

namespace upperface::train::detail {

using upperface::DType;
using upperface::SafeTensors;
using upperface::SafeTensorsWriter;
using upperface::Shape;
using upperface::shape_str;
using upperface::TensorInfo;

inline void write_file_atomic(const std::filesystem::path& path, const std::string& bytes) {
  upperface::write_file_atomic(path, bytes);
}

}  // namespace upperface::train::detail
