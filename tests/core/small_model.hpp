// Small transformer configurations for quick tests: two heads, one layer of each kind, the given sizes.
#pragma once
#include "upperface/model/model.hpp"
#include "upperface/text/embedding_table.hpp"

namespace test {

// The default data keys (F0, segmentation, units) with small layers; text_embedding empty.
inline upperface::ModelConfig small_model_config(int d_model, int d_ff, int bins, int text_dim) {
  upperface::ModelConfig c;
  c.d_model = d_model;
  c.n_heads = 2;
  c.d_ff = d_ff;
  c.enc_layers = c.cmam_layers = c.dec_layers = 1;
  c.bins = bins;
  c.text_dim = text_dim;
  return c;
}

// The same, reading the built-in 100-d word embeddings (what predict_curves on real speech needs).
inline upperface::ModelConfig small_builtin_model_config(int d_model, int d_ff, int bins) {
  upperface::ModelConfig c = small_model_config(d_model, d_ff, bins, 100);
  c.text_embedding = upperface::kBuiltinEmbeddingName;
  return c;
}

}  // namespace test
