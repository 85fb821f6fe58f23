// Fuzz harness: the safetensors container (header JSON, offsets, dtypes), read in memory.
#include "upperface/formats/safetensors.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(safetensors) {
  const auto st = upperface::SafeTensors::parse(std::vector<char>(data, data + size), "in.safetensors");
  for (const auto& t : st.tensors())
    if (t.dtype == upperface::DType::I64)
      (void)st.ints(t.name);
    else
      (void)st.floats(t.name);
}
