// The weights one decoding step reads, packed once (nn/packed.hpp) in the checkpoint's dtype: each
// channel decoder layer's projections and FFN, the AU/R convolutions and the heads.
#pragma once
#include <array>
#include <functional>
#include <string>
#include <vector>

#include "upperface/model/model.hpp"
#include "upperface/nn/packed.hpp"

namespace upperface {

struct DecoderLayerPack {
  nn::PackedLinear qkv;        // self_attn in_proj (3d, d)
  nn::PackedLinear self_out;   // self_attn out_proj (d, d)
  nn::PackedLinear cross_q;    // cross_attn in_proj rows [0, d): the query projection (d, d)
  nn::PackedLinear cross_kv;   // cross_attn in_proj rows [d, 3d): the keys and values of M (2d, d)
  nn::PackedLinear cross_out;  // cross_attn out_proj (d, d)
  nn::PackedLinear ff1, ff2;   // linear1 (d_ff, d), linear2 (d, d_ff)
};

struct DecodePack {
  std::array<std::vector<DecoderLayerPack>, kNumChannels> layers;
  std::array<nn::PackedLinear, 3>
      aur_conv;  // (64, 3*IC): inputs tap-major, k*IC + ic (rows t-2, t-1, t in a row); empty with ablate aur
  std::array<nn::PackedLinear, kNumChannels> heads;
  size_t bytes = 0;
};

// Whether decoding keeps its self-attention caches in F16 (nn/kv_cache.hpp): when the decoders'
// self-attention projections are stored in F16 or BF16 and the machine has the kernels; F32 otherwise.
bool decode_cache_f16(const ModelConfig& cfg, const DecodePack& p);

// type_of(name): the dtype to keep the tensor `name` (a param_table name) in.
DecodePack make_decode_pack(const ModelConfig& cfg, const ModelWeights& w,
                            const std::function<nn::WeightType(const std::string&)>& type_of);

}  // namespace upperface
