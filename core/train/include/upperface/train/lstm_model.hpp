// The LSTM baseline's training half: a TrainableModel over the forward of upperface/model/lstm.hpp
// (architecture, checkpoint names and config keys are described there), with its backward and the
// random initialisation.
#pragma once
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "upperface/model/lstm.hpp"
#include "upperface/train/trainable.hpp"

namespace upperface::train {

class LstmModel : public TrainableModel {
 public:
  // Parameters initialised from `seed`: uniform(±1/sqrt(H)) for LSTM weights with the forget-gate
  // bias at 1, uniform(±1/sqrt(D)) for the heads.
  LstmModel(const LstmConfig& cfg, uint64_t seed);
  // Reads a checkpoint with format "upperface-lstm" (throws FileError naming what is wrong).
  static std::unique_ptr<LstmModel> load(const std::filesystem::path& path);

  std::string arch() const override { return "lstm"; }
  nlohmann::json config() const override { return cfg_.to_json(); }
  const LstmConfig& cfg() const { return cfg_; }
  double forward_backward(const Batch& batch, bool train, Rng& rng) override;
  std::vector<float> logits(const Batch& batch) override;
  std::unique_ptr<TrainableModel> clone() const override;
  // The same config and parameters as an inference model (for Predictor).
  std::unique_ptr<Lstm> inference() const;

 private:
  struct Work;
  // Runs the forward; with `backward` accumulates grads.
  double run(const Batch& batch, bool train, bool backward, Rng* rng, std::vector<float>* out_logits);

  LstmConfig cfg_;
  LstmLayout layout_;
  std::shared_ptr<Work> work_;
};

}  // namespace upperface::train
