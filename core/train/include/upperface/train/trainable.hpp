// The interface every trainable architecture implements: parameters in one flat buffer with named
// views, a same-shaped gradient buffer, forward+backward over a Batch, save/load.
//
//   auto model = upperface::train::LstmModel::create(cfg, seed);
//   std::fill(model->grads().begin(), model->grads().end(), 0.f);
//   double loss = model->forward_backward(batch, /*train=*/true, rng);  // accumulates grads()
//   adam.step(model->params(), model->grads(), step);
//   model->save("m.safetensors");
#pragma once
#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/base/rng.hpp"
#include "upperface/model/batch.hpp"
#include "upperface/model/params.hpp"

namespace upperface::train {

using upperface::ParamView;  // model/params.hpp

class TrainableModel {
 public:
  virtual ~TrainableModel() = default;

  // "lstm" or "transformer".
  virtual std::string arch() const = 0;
  // The checkpoint config (`__metadata__.config`), with `format` and `version`.
  virtual nlohmann::json config() const = 0;

  const std::vector<ParamView>& views() const { return views_; }
  const ParamView& view(const std::string& name) const;  // throws Error when absent
  std::vector<float>& params() { return params_; }
  const std::vector<float>& params() const { return params_; }
  std::vector<float>& grads() { return grads_; }
  const std::vector<float>& grads() const { return grads_; }
  size_t num_params() const { return params_.size(); }
  void zero_grads();

  // Mean cross-entropy over channels and real frames of `batch`; when `train` is true, dropout is
  // applied (drawn from `rng`) and the gradient of that mean is ADDED to grads(). With train false,
  // grads() is untouched and no random number is drawn.
  virtual double forward_backward(const Batch& batch, bool train, Rng& rng) = 0;

  // Per-frame logits [B,C,T,V] in eval mode (what inference decodes).
  virtual std::vector<float> logits(const Batch& batch) = 0;

  // A replica with the same config and parameters and its own gradient and activation buffers
  // (one per worker thread).
  virtual std::unique_ptr<TrainableModel> clone() const = 0;

  // Projects the parameters onto the set a training constraint allows (the transformer's
  // "text_rank"); the trainer calls it once before the first step and after every optimiser step.
  // Default: no constraint.
  virtual void constrain_params() {}

  // Safetensors checkpoint: the config as `__metadata__.config`, one F32 tensor per view.
  // Writes a temporary file then renames. Extra metadata entries are added verbatim.
  void save(const std::filesystem::path& path,
            const std::vector<std::pair<std::string, std::string>>& extra_metadata = {}) const;
  // Loads parameters from a checkpoint of the same architecture and config shapes; throws
  // FileError naming the tensor with `got [..], expected [..]` on a mismatch.
  void load_params(const std::filesystem::path& path);

 protected:
  // Lays out views in order; called once by the subclass constructor.
  void add_param(const std::string& name, std::vector<int64_t> shape);
  void finish_params();  // allocates params_/grads_

  std::vector<ParamView> views_;
  std::vector<float> params_, grads_;
};

}  // namespace upperface::train
