// Named views into a flat parameter buffer, read from a safetensors checkpoint.
#include "upperface/model/params.hpp"

#include "upperface/base/error.hpp"
#include "upperface/formats/safetensors.hpp"

namespace upperface {

size_t ParamView::numel() const {
  size_t n = 1;
  for (auto d : shape) n *= size_t(d);
  return n;
}

void read_params(const std::filesystem::path& path, const std::vector<ParamView>& views, float* params,
                 const std::string& arch) {
  auto st = SafeTensors::read(path);
  for (const auto& v : views) {
    const auto* t = st.find(v.name);
    if (!t)
      throw FileError(path, "missing tensor '" + v.name + "' (expected " + shape_str(v.shape) +
                                "); is this a " + arch + " checkpoint with the same config?");
    if (t->shape != v.shape)
      throw FileError(path, "tensor '" + v.name + "': got " + shape_str(t->shape) + ", expected " +
                                shape_str(v.shape) + " (config and tensors disagree)");
    st.read_floats(*t, params + v.offset);
  }
}

}  // namespace upperface
