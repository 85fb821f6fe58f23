// Adam, RMSProp, the warm-up schedule and gradient clipping.
#include "upperface/train/optim.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"

namespace upperface::train {

double warmup_lr(long step, double d_model, long warmup, double scale) {
  const double s = double(std::max(1L, step));
  const double w = double(std::max(1L, warmup));
  return scale / std::sqrt(d_model) * std::min(1.0 / std::sqrt(s), s * std::pow(w, -1.5));
}

double clip_global_norm(std::vector<float>& g, double max_norm) {
  double ss = 0;
  for (float x : g) ss += double(x) * x;
  const double norm = std::sqrt(ss);
  if (max_norm > 0 && norm > max_norm) {
    const float k = float(max_norm / norm);
    for (float& x : g) x *= k;
  }
  return norm;
}

Adam::Adam(size_t n, AdamConfig cfg) : cfg_(cfg), m_(n, 0.f), v_(n, 0.f) {}

double Adam::step(std::vector<float>& p, const std::vector<float>& g) {
  if (p.size() != m_.size() || g.size() != m_.size()) throw Error("adam: parameter count changed");
  ++step_;
  const double lr = warmup_lr(step_, cfg_.d_model, cfg_.warmup, cfg_.lr_scale);
  const double bc1 = 1 - std::pow(cfg_.beta1, double(step_)), bc2 = 1 - std::pow(cfg_.beta2, double(step_));
  const float b1 = float(cfg_.beta1), b2 = float(cfg_.beta2);
  const float step_size = float(lr / bc1), inv_sqrt_bc2 = float(1 / std::sqrt(bc2)), eps = float(cfg_.eps);
  for (size_t i = 0; i < p.size(); ++i) {
    m_[i] = b1 * m_[i] + (1 - b1) * g[i];
    v_[i] = b2 * v_[i] + (1 - b2) * g[i] * g[i];
    p[i] -= step_size * m_[i] / (std::sqrt(v_[i]) * inv_sqrt_bc2 + eps);
  }
  return lr;
}

nlohmann::json Adam::state_json() const {
  return {{"type", "adam"},   {"step", step_},           {"beta1", cfg_.beta1},   {"beta2", cfg_.beta2},
          {"eps", cfg_.eps},  {"d_model", cfg_.d_model}, {"warmup", cfg_.warmup}, {"lr_scale", cfg_.lr_scale},
          {"size", m_.size()}};
}

void Adam::set_state_json(const nlohmann::json& j) {
  if (j.value("type", "") != "adam")
    throw Error("optimiser state is '" + j.value("type", "") + "', not adam");
  if (j.value("size", size_t(0)) != m_.size()) throw Error("optimiser state is for another parameter count");
  step_ = j.at("step").get<long>();
  cfg_.beta1 = j.at("beta1"), cfg_.beta2 = j.at("beta2"), cfg_.eps = j.at("eps");
  cfg_.d_model = j.at("d_model"), cfg_.warmup = j.at("warmup"), cfg_.lr_scale = j.at("lr_scale");
}

std::vector<std::pair<std::string, std::vector<float>*>> Adam::buffers() {
  return {{"optim.m", &m_}, {"optim.v", &v_}};
}

RmsProp::RmsProp(size_t n, RmsPropConfig cfg) : cfg_(cfg), v_(n, 0.f) {}

double RmsProp::step(std::vector<float>& p, const std::vector<float>& g) {
  if (p.size() != v_.size() || g.size() != v_.size()) throw Error("rmsprop: parameter count changed");
  ++step_;
  const float rho = float(cfg_.rho), lr = float(cfg_.lr), eps = float(cfg_.eps);
  for (size_t i = 0; i < p.size(); ++i) {
    v_[i] = rho * v_[i] + (1 - rho) * g[i] * g[i];
    p[i] -= lr * g[i] / (std::sqrt(v_[i]) + eps);
  }
  return cfg_.lr;
}

nlohmann::json RmsProp::state_json() const {
  return {{"type", "rmsprop"}, {"step", step_},   {"lr", cfg_.lr},
          {"rho", cfg_.rho},   {"eps", cfg_.eps}, {"size", v_.size()}};
}

void RmsProp::set_state_json(const nlohmann::json& j) {
  if (j.value("type", "") != "rmsprop")
    throw Error("optimiser state is '" + j.value("type", "") + "', not rmsprop");
  if (j.value("size", size_t(0)) != v_.size()) throw Error("optimiser state is for another parameter count");
  step_ = j.at("step").get<long>();
  cfg_.lr = j.at("lr"), cfg_.rho = j.at("rho"), cfg_.eps = j.at("eps");
}

std::vector<std::pair<std::string, std::vector<float>*>> RmsProp::buffers() { return {{"optim.v", &v_}}; }

}  // namespace upperface::train
