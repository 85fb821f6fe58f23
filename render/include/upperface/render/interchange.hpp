// Exports an animation for other tools: a glTF with morph-weight and rotation channels on the head
// (plays in any glTF viewer) and a Live Link Face CSV of ARKit weights (Unreal, Unity, Blender).
#pragma once
#include <array>
#include <filesystem>
#include <string>
#include <vector>

#include "upperface/base/types.hpp"
#include "upperface/render/blendshapes.hpp"
#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/mapping.hpp"

namespace upperface::render {

// Copies the head file and replaces its animations with one ("upperface") that keys every curve
// frame k at t = k / curves.fps: weights on each morphing mesh node, rotation on a node inserted at
// the neck pivot. .glb writes binary, .gltf embedded JSON. Throws FileError.
void export_gltf_animation(const Head& head, const ResolvedMapping& mapping, const Curves& curves,
                           const std::filesystem::path& out);

// Timecode,BlendShapeCount,EyeBlinkLeft..TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw..RightEyeRoll:
// one row per curve frame, timecode HH:MM:SS:FF.mmm at curves.fps, weights 0..1, head angles in
// radians (HeadPitch = RX, HeadYaw = RY, HeadRoll = RZ with OpenFace's signs), eyes 0.
void export_livelink_csv(const AuMapping& mapping, const Curves& curves, const std::filesystem::path& out);

// The same CSV as text, and its pieces for a caller that sends frames one at a time: the value
// columns after Timecode and BlendShapeCount (52 shapes, HeadYaw HeadPitch HeadRoll, six eye
// angles), the values of frame k, and frame k's timecode at `fps`.
inline constexpr int kLivelinkValues = kNumArkitShapes + 9;
std::string livelink_csv_text(const AuMapping& mapping, const Curves& curves);
std::vector<std::string> livelink_value_columns();
std::array<float, kLivelinkValues> livelink_values(const AuMapping& mapping, const Curves& curves, long k);
std::string livelink_timecode(long k, double fps);

}  // namespace upperface::render
