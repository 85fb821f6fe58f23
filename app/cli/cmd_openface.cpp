// `upperface openface`: converts an OpenFace CSV into ground-truth curves at the model's rate.
#include <cstdio>

#include "command.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/openface.hpp"

namespace upperface::cli {
namespace {

int run_openface(Args& args) {
  OpenFaceOptions opt;
  const std::string out = args.required({"-o", "--output"});
  opt.fps = args.number({"--fps"}, opt.fps);
  opt.min_confidence = args.number({"--min-confidence"}, opt.min_confidence);
  opt.source_fps = args.number({"--source-fps"}, opt.source_fps);
  opt.centre_rotations = !args.flag({"--no-centre"});
  auto pos = args.positionals(1, 1);
  if (!(opt.fps > 0) || opt.fps > 1000) throw UsageError("--fps must be in (0, 1000]");
  if (!(opt.source_fps > 0) && opt.source_fps != 0) throw UsageError("--source-fps must be > 0");
  if (!(opt.min_confidence >= 0) || opt.min_confidence > 1)
    throw UsageError("--min-confidence must be in [0, 1]");
  OpenFaceData d = read_openface(pos[0], opt);
  write_curves_csv(d.curves, out);
  std::printf(
      "%s: %ld OpenFace frames at %.3g fps (%ld flagged and interpolated) -> %ld frames at %g fps in %s\n",
      pos[0].c_str(), d.source_frames, d.source_fps, d.flagged_frames, d.curves.frames(), d.curves.fps,
      out.c_str());
  if (opt.centre_rotations)
    std::printf("rotation centres (medians subtracted, rad): RX %.6f  RY %.6f  RZ %.6f\n",
                d.rotation_centre[0], d.rotation_centre[1], d.rotation_centre[2]);
  return 0;
}

const Registration reg{
    {"openface", "convert an OpenFace CSV into ground-truth curves (24 fps, rotations centred)",
     "usage: upperface openface OPENFACE.csv -o CURVES.csv [--fps F] [--min-confidence C] [--source-fps F]\n"
     "                          [--no-centre]\n"
     "  Reads OpenFace 1.x or 2.x output (AU01_r AU02_r AU04_r AU05_r AU06_r AU07_r pose_Rx pose_Ry "
     "pose_Rz),\n"
     "  fills frames with success 0, confidence below C or NaN by linear interpolation, resamples by time\n"
     "  to F fps (window means when the source is at least twice as fast), subtracts each rotation's\n"
     "  median over the recording, and saves a curves CSV (not synthetic).\n"
     "  --fps F             output frame rate (default 24)\n"
     "  --min-confidence C  frames below are flagged (default 0.75)\n"
     "  --source-fps F      ignore the timestamps; frame f is at (f-1)/F s (for image sequences)\n"
     "  --no-centre         keep the rotations as OpenFace gives them\n",
     &run_openface}};

}  // namespace
}  // namespace upperface::cli
