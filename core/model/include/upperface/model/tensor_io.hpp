// Batched model inputs and outputs as safetensors (the names of ../shared/fixtures/README.md), for
// `upperface infer-tensors` and the parity tests.
#pragma once
#include <optional>

#include "upperface/model/model.hpp"

namespace upperface {

// Inputs: f0 [B,W,L], f0_mask [B,W,L], text [B,W,E], word_pos [B,W], word_mask [B,W] (float);
// optional tokens_in [B,C,T], targets [B,C,T] (integers), frame_mask [B,T] (float).
struct TensorBatch {
  int B = 0, W = 0, T = 0;  // T from tokens_in / targets / frame_mask
  std::vector<IpuInputs> ipus;
  std::vector<Tokens> tokens_in, targets;   // empty when absent
  std::vector<Eigen::VectorXf> frame_mask;  // empty when absent
};
// Reads and checks every shape against the config and the others; throws FileError.
TensorBatch read_tensor_batch(const SafeTensors& st, const ModelConfig& cfg);

// Outputs: memory [B,W,d]; logits [B,C,T,V] (teacher-forced, when tokens_in is given); loss [1]
// (when targets and frame_mask are given: mean cross-entropy over channels and real frames);
// greedy [B,C,T] (I64, free-running from BOS for T steps).
struct TensorResults {
  int B = 0, W = 0, T = 0, d = 0, V = 0;
  std::vector<float> memory;
  std::vector<float> logits;  // empty without tokens_in
  std::optional<double> loss;
  std::vector<int64_t> greedy;
  // Written as `grad.<name>` (infer-tensors --grads): the loss's gradient for each checkpoint tensor.
  struct Named {
    std::string name;
    Shape shape;
    std::vector<float> values;
  };
  std::vector<Named> grads;
};
TensorResults run_tensor_batch(const Model& m, const TensorBatch& batch, const DecodeOptions& opt = {});
void write_tensor_results(const std::filesystem::path& path, const TensorResults& r);

}  // namespace upperface
