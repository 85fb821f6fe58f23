// The AU-to-blendshape mapping: each action unit drives weighted blendshapes with a gain, and the
// head rotation channels get a gain each. Loaded from JSON, with FACS-to-ARKit defaults.
#pragma once
#include <array>
#include <filesystem>
#include <string>
#include <vector>

#include "upperface/base/channels.hpp"

namespace upperface::render {

struct BlendshapeWeight {
  std::string name;  // any spelling (see canonical_blendshape)
  float weight = 1.0f;
};

struct AuTarget {
  float gain = 1.0f;
  std::vector<BlendshapeWeight> blendshapes;
};

// blendshape weight = clamp(sum over AUs of gain * weight * intensity / au_full_scale, 0, 1);
// rotation (radians) = channel value * rotation_gain.
struct AuMapping {
  float au_full_scale = 5.0f;                   // AU intensity that gives weight * gain
  std::array<AuTarget, kNumAUs> aus;            // indexed by index(Channel::AU01..AU07)
  std::array<float, 3> rotation_gain{1, 1, 1};  // RX, RY, RZ
};

// AU01 browInnerUp; AU02 browOuterUp_L/R; AU04 browDown_L/R; AU05 eyeWide_L/R;
// AU06 cheekSquint_L/R; AU07 eyeSquint_L/R; all gains 1.
AuMapping default_mapping();

// Reads a mapping JSON (docs/formats/mapping.md): AUs it lists replace the defaults, others keep them.
// Throws FileError on a missing file, bad JSON, unknown keys or bad values.
AuMapping load_mapping(const std::filesystem::path& path);
std::string mapping_to_json(const AuMapping& m);  // pretty JSON that load_mapping reads back

// The 52 ARKit weights (kArkitShapes order) for one frame of AU intensities.
// Mapping targets that are not ARKit names are left out here (they still drive a head).
std::array<float, 52> arkit_weights(const AuMapping& m, const float* au_values /* [kNumAUs] */);

}  // namespace upperface::render
