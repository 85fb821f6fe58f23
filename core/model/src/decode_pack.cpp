// Packs a model's decoding weights once: nn::pack_linear over the tensors of each decoder layer, the
// AU/R convolutions and the heads, each in the dtype its checkpoint stored it in.
#include "decode_pack.hpp"

#include "upperface/nn/kv_cache.hpp"

namespace upperface {

bool decode_cache_f16(const ModelConfig& cfg, const DecodePack& p) {
  for (const auto& layers : p.layers)
    for (const auto& l : layers)
      if (l.qkv.type == nn::WeightType::f32) return false;
  return !p.layers[0].empty() && nn::kv_f16_supported(cfg.d_model, cfg.n_heads);
}

DecodePack make_decode_pack(const ModelConfig& cfg, const ModelWeights& w,
                            const std::function<nn::WeightType(const std::string&)>& type_of) {
  DecodePack p;
  const int d = cfg.d_model, F = cfg.d_ff, A = kAurFilters, V = cfg.bins;
  auto add = [&](nn::PackedLinear& dst, const float* wt, const float* b, int OC, int C,
                 const std::string& name) {
    dst = nn::pack_linear(wt, b, OC, C, type_of(name));
    p.bytes += dst.bytes();
  };
  for (int c = 0; c < kNumChannels; ++c) {
    const auto& D = w.decoders[size_t(c)];
    auto& dst = p.layers[size_t(c)];
    dst.resize(D.layers.size());
    for (size_t l = 0; l < D.layers.size(); ++l) {
      const auto& L = D.layers[l];
      const std::string pre = "decoders." + std::to_string(c) + ".layers." + std::to_string(l);
      add(dst[l].qkv, L.self_attn.in_w, L.self_attn.in_b, 3 * d, d, pre + ".self_attn.in_proj_weight");
      add(dst[l].self_out, L.self_attn.out_w, L.self_attn.out_b, d, d, pre + ".self_attn.out_proj.weight");
      add(dst[l].cross_q, L.cross_attn.in_w, L.cross_attn.in_b, d, d, pre + ".multihead_attn.in_proj_weight");
      add(dst[l].cross_kv, L.cross_attn.in_w + long(d) * d, L.cross_attn.in_b + d, 2 * d, d,
          pre + ".multihead_attn.in_proj_weight");
      add(dst[l].cross_out, L.cross_attn.out_w, L.cross_attn.out_b, d, d,
          pre + ".multihead_attn.out_proj.weight");
      add(dst[l].ff1, L.linear1.w, L.linear1.b, F, d, pre + ".linear1.weight");
      add(dst[l].ff2, L.linear2.w, L.linear2.b, d, F, pre + ".linear2.weight");
    }
  }
  if (!cfg.ablate_aur) {
    // Tap-major: input k * IC + i is input channel i at tap k (the stored weights interleave them as
    // i * 3 + k), so that a step's inputs are the rows t-2, t-1, t of the sequence back to back.
    int ic = kNumChannels * d;
    std::vector<float> tap_major;
    for (int i = 0; i < 3; ++i) {
      const float* src = w.aur_conv[size_t(i)].w;
      tap_major.resize(size_t(A) * 3 * size_t(ic));
      for (int o = 0; o < A; ++o)
        for (int k = 0; k < 3; ++k)
          for (int j = 0; j < ic; ++j)
            tap_major[(size_t(o) * 3 + size_t(k)) * size_t(ic) + size_t(j)] = src[(long(o) * ic + j) * 3 + k];
      add(p.aur_conv[size_t(i)], tap_major.data(), w.aur_conv[size_t(i)].b, A, 3 * ic,
          "aur.conv." + std::to_string(i) + ".weight");
      ic = A;
    }
  }
  for (int c = 0; c < kNumChannels; ++c)
    add(p.heads[size_t(c)], w.aur_heads[size_t(c)].w, w.aur_heads[size_t(c)].b, V, cfg.ablate_aur ? d : A,
        "aur.heads." + std::to_string(c) + ".weight");
  return p;
}

}  // namespace upperface
