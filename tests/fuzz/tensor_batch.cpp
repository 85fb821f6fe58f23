// Fuzz harness: batched model inputs (infer-tensors), checked against a small fixed config.
#include "fuzz.hpp"
#include "upperface/model/tensor_io.hpp"

UPPERFACE_FUZZER(tensor_batch) {
  upperface::ModelConfig cfg;
  cfg.f0_frames_per_word = 4;
  cfg.text_dim = 3;
  const auto st = upperface::SafeTensors::parse(std::vector<char>(data, data + size), "in.safetensors");
  (void)upperface::read_tensor_batch(st, cfg);
}
