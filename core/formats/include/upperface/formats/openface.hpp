// Ground truth from OpenFace: read a 1.x or 2.x CSV, fill badly tracked frames, resample to the
// model's rate and centre the head rotations per recording (MODEL.md).
//
//   OpenFaceData d = upperface::read_openface("video.csv");   // 24 fps, rotations centred
//   upperface::write_curves_csv(d.curves, "video.gt.csv");
//
// Columns are found by name after trimming (OpenFace 2.x separates its header with ", ",
// 1.x with ","): `timestamp`, AU01_r AU02_r AU04_r AU05_r AU06_r AU07_r pose_Rx pose_Ry pose_Rz;
// `frame`, `success`, `confidence` and `face_id` are used when present, all others ignored.
#pragma once
#include <array>
#include <filesystem>
#include <string>

#include "upperface/base/types.hpp"

namespace upperface {

struct OpenFaceOptions {
  double fps = 24.0;             // output frame rate (the model's)
  double min_confidence = 0.75;  // frames with a lower `confidence` are flagged
  double source_fps = 0.0;       // > 0: ignore `timestamp`; frame f (1-based) is at (f - 1) / source_fps
  bool centre_rotations = true;  // subtract each rotation's median over the recording
};

struct OpenFaceData {
  Curves curves;  // raw units at opt.fps; frame k at k / fps; source "openface:<file name>"
  std::array<double, 3> rotation_centre{};  // medians subtracted from RX RY RZ (0 if not centred)
  long source_frames = 0;                   // rows read
  long flagged_frames = 0;  // success 0, confidence < min_confidence, or a NaN value: interpolated
  double source_fps = 0;    // median rate of the input timestamps
};

// Throws FileError(path, "line N: ...") for an empty file, a missing column, a non-numeric cell,
// a ragged row, timestamps that do not increase, a gap of more than 10 s between frames (or a first
// frame after 10 s), a recording longer than 4 hours, several faces, or no successfully tracked frame.
OpenFaceData read_openface(const std::filesystem::path& path, const OpenFaceOptions& opt = {});

}  // namespace upperface
