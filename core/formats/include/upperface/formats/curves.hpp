// Channel curves (types.hpp `Curves`) as CSV with OpenFace's column names, and sampling at any time.
//
//   Curves c = upperface::read_curves_csv("pred.csv");
//   auto v = upperface::sample(c, 1.25);            // 9 values at t = 1.25 s (linear)
//   float ry = upperface::sample(c, Channel::RY, 1.25);
//   upperface::write_curves_csv(c, "copy.csv");     // atomic
//
// File layout (one row per frame k, raw units: AU intensity 0..5, rotations in radians):
//   frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz,fps,synthetic,source
//   1,0,0.25,...,24,1,synthetic:rules
// `frame` is 1-based and `timestamp` = (frame - 1) / fps seconds, as OpenFace writes them. The
// last three columns repeat the same value on every row (so any CSV reader, OpenFace-style
// tooling included, simply sees extra columns): `fps`, `synthetic` (1 = rule-generated ground
// truth, 0 = real) and `source` (free text, CSV-quoted when needed).
#pragma once
#include <array>
#include <filesystem>
#include <string>

#include "upperface/base/types.hpp"

namespace upperface {

// Reads a curves CSV. Columns are found by name (any order; extra columns are ignored). Without
// an `fps` column the rate is inferred from regular timestamps starting at 0. Throws FileError
// naming the file and line for a missing column, non-numeric or non-finite cell, ragged row,
// irregular timestamps, or a file without frames.
Curves read_curves_csv(const std::filesystem::path& path);

// The CSV text of `c` (see the layout above). Throws Error when fps <= 0.
std::string curves_csv_text(const Curves& c);

// Saves atomically (temporary file + rename).
void write_curves_csv(const Curves& c, const std::filesystem::path& path);

// Value of every channel at time t (seconds), linearly interpolated between frames k/fps;
// held constant before the first and after the last frame. Throws Error on empty curves.
std::array<float, kNumChannels> sample(const Curves& c, double t_s);
float sample(const Curves& c, Channel ch, double t_s);

}  // namespace upperface
