// Optimisers over a flat parameter buffer: Adam with the transformer's warm-up schedule, and
// RMSProp for the LSTM baseline; global-norm gradient clipping. State is serialisable.
#pragma once
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace upperface::train {

// lr = scale · d^-0.5 · min(step^-0.5, step · warmup^-1.5), step counted from 1.
double warmup_lr(long step, double d_model, long warmup, double scale = 1.0);

// Scales g so that its L2 norm is at most max_norm (no-op when max_norm <= 0); returns the norm before.
double clip_global_norm(std::vector<float>& g, double max_norm);

class Optimizer {
 public:
  virtual ~Optimizer() = default;
  virtual std::string type() const = 0;  // "adam" or "rmsprop"
  // One update of p from g; returns the learning rate used. Increments steps() first.
  virtual double step(std::vector<float>& p, const std::vector<float>& g) = 0;
  long steps() const { return step_; }
  // For checkpoints: hyper-parameters and step count, and the moment buffers by name.
  virtual nlohmann::json state_json() const = 0;
  virtual void set_state_json(const nlohmann::json& j) = 0;  // throws Error on a mismatch
  virtual std::vector<std::pair<std::string, std::vector<float>*>> buffers() = 0;

 protected:
  long step_ = 0;
};

struct AdamConfig {
  double beta1 = 0.9, beta2 = 0.98, eps = 1e-9;
  double d_model = 64;  // the schedule's d
  long warmup = 4000;
  double lr_scale = 1.0;
};

// PyTorch's Adam (bias-corrected moments) with the learning rate from warmup_lr().
class Adam : public Optimizer {
 public:
  Adam(size_t n, AdamConfig cfg);
  std::string type() const override { return "adam"; }
  double step(std::vector<float>& p, const std::vector<float>& g) override;
  nlohmann::json state_json() const override;
  void set_state_json(const nlohmann::json& j) override;
  std::vector<std::pair<std::string, std::vector<float>*>> buffers() override;
  const AdamConfig& cfg() const { return cfg_; }

 private:
  AdamConfig cfg_;
  std::vector<float> m_, v_;
};

struct RmsPropConfig {
  double lr = 1e-3, rho = 0.9, eps = 1e-7;  // Keras' defaults (the authors' baseline was Keras)
};

// v = rho·v + (1-rho)·g²;  p -= lr · g / (sqrt(v) + eps)
class RmsProp : public Optimizer {
 public:
  RmsProp(size_t n, RmsPropConfig cfg);
  std::string type() const override { return "rmsprop"; }
  double step(std::vector<float>& p, const std::vector<float>& g) override;
  nlohmann::json state_json() const override;
  void set_state_json(const nlohmann::json& j) override;
  std::vector<std::pair<std::string, std::vector<float>*>> buffers() override;

 private:
  RmsPropConfig cfg_;
  std::vector<float> v_;
};

}  // namespace upperface::train
