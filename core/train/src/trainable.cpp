// TrainableModel's parameter layout and its safetensors save/load.
#include "upperface/train/trainable.hpp"

#include <algorithm>

#include "train_safetensors.hpp"
#include "upperface/base/error.hpp"

namespace upperface::train {

const ParamView& TrainableModel::view(const std::string& name) const {
  for (const auto& v : views_)
    if (v.name == name) return v;
  throw Error("model has no parameter '" + name + "'");
}

void TrainableModel::zero_grads() { std::fill(grads_.begin(), grads_.end(), 0.f); }

void TrainableModel::add_param(const std::string& name, std::vector<int64_t> shape) {
  ParamView v{name, std::move(shape), 0};
  v.offset = views_.empty() ? 0 : views_.back().offset + views_.back().numel();
  views_.push_back(std::move(v));
}

void TrainableModel::finish_params() {
  const size_t n = views_.empty() ? 0 : views_.back().offset + views_.back().numel();
  params_.assign(n, 0.f);
  grads_.assign(n, 0.f);
}

void TrainableModel::save(const std::filesystem::path& path,
                          const std::vector<std::pair<std::string, std::string>>& extra_metadata) const {
  detail::SafeTensorsWriter w;
  w.set_metadata("config", config().dump());
  for (const auto& [k, v] : extra_metadata) w.set_metadata(k, v);
  for (const auto& v : views_) w.add(v.name, v.shape, params_.data() + v.offset);
  w.write(path);
}

void TrainableModel::load_params(const std::filesystem::path& path) {
  read_params(path, views_, params_.data(), arch());
}

}  // namespace upperface::train
