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

namespace {
const TensorInfo& checked_tensor(const SafeTensors& st, const std::filesystem::path& path, const ParamView& v,
                                 const std::string& arch) {
  const auto* t = st.find(v.name);
  if (!t)
    throw FileError(path, "missing tensor '" + v.name + "' (expected " + shape_str(v.shape) +
                              "); is this a " + arch + " checkpoint with the same config?");
  if (t->shape != v.shape)
    throw FileError(path, "tensor '" + v.name + "': got " + shape_str(t->shape) + ", expected " +
                              shape_str(v.shape) + " (config and tensors disagree)");
  return *t;
}
}  // namespace

void check_params(const std::filesystem::path& path, const std::vector<ParamView>& views,
                  const std::string& arch) {
  const auto st = SafeTensors::read(path);
  for (const auto& v : views) checked_tensor(st, path, v, arch);
}

void read_params(const std::filesystem::path& path, const std::vector<ParamView>& views, float* params,
                 const std::string& arch) {
  const auto st = SafeTensors::read(path);
  for (const auto& v : views) checked_tensor(st, path, v, arch);
  for (const auto& v : views) st.read_floats(checked_tensor(st, path, v, arch), params + v.offset);
}

}  // namespace upperface
