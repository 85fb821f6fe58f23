// Weights repacked once for decoding (prepared when a model is loaded, read at every step): a linear
// layer's (OC, C) matrix kept in the checkpoint's dtype (F32, F16 or BF16) and widened to F32 in
// registers, laid out so that one step multiplies every weight into all the rows of a lockstep batch
// (one row per IPU) with a single load.
//
//   nn::PackedLinear p = nn::pack_linear(w, b, OC, C, nn::WeightType::f16);
//   nn::packed_linear_forward(out, OC, x, C, N, p);   // out (N,OC) = x (N,C) * W^T + b
#pragma once
#include <cstddef>
#include <cstdint>
#include <vector>

namespace upperface::nn {

enum class WeightType : uint8_t { f32, f16, bf16 };
const char* weight_type_name(WeightType t);  // "F32", "F16", "BF16"

// Layout: panels of 16 outputs (the last one zero-padded), in groups of 4 panels (64 outputs). Group g
// holds np = min(4, panels - 4g) panels as (C, np*16) row-major: for each input c, its np*16 weights
// are contiguous, so a kernel reading one group walks memory in order. The bias is F32, padded to
// the panels.
struct PackedLinear {
  WeightType type = WeightType::f32;
  int C = 0, OC = 0;
  std::vector<float> f32;      // type f32: the panels
  std::vector<uint16_t> bits;  // type f16 / bf16: the panels
  std::vector<float> bias;     // (panels*16), zeros where the layer has none
  int panels() const { return (OC + 15) / 16; }
  std::size_t bytes() const { return f32.size() * 4 + bits.size() * 2 + bias.size() * 4; }
};

// w (OC, C) row-major, b (OC) or null. With f16 / bf16 every weight is rounded to the nearest value
// of that type (ties to even): exact for weights that were read from such a file.
PackedLinear pack_linear(const float* w, const float* b, int OC, int C, WeightType type);

// out (N, OC) with row stride ldo = x (N, C) with row stride ldx, times W^T, plus the bias; with
// relu, max(0, .) of that. Row blocks of up to 6 rows x 64 outputs in registers (AVX-512), 4 rows x
// 16 outputs (AVX2 + F16C); the portable path widens each weight in scalar code.
void packed_linear_forward(float* out, int ldo, const float* x, int ldx, int N, const PackedLinear& w,
                           bool relu = false);

// Scalar conversions (round to nearest even; NaN stays NaN).
uint16_t float_to_f16(float f);
float f16_to_float(uint16_t h);
uint16_t float_to_bf16(float f);
float bf16_to_float(uint16_t h);

}  // namespace upperface::nn
