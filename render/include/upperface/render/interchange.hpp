// Exports an animation for other tools: a glTF with morph-weight and rotation channels on the head
// (plays in any glTF viewer) and a Live Link Face CSV of ARKit weights (Unreal, Unity, Blender).
#pragma once
#include <filesystem>

#include "upperface/base/types.hpp"
#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"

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

}  // namespace upperface::render
