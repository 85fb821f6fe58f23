// `upperface pose`: renders one still of a head with given channel values to PNG (headless).
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "command.hpp"
#include "compose.hpp"
#include "plot.hpp"

namespace upperface::cli {
namespace {

int run_pose(Args& args) {
  const std::string out = args.required({"-o", "--output"});
  ComposeOptions opt;
  opt.width = int(args.integer({"--width"}, 640));
  opt.height = int(args.integer({"--height"}, 480));
  opt.msaa = int(args.integer({"--msaa"}, -1));
  if (opt.msaa < -1 || opt.msaa > 16) throw UsageError("--msaa must be 0..16");
  opt.mouth = parse_mouth(args.value_or({"--mouth"}, "still"));
  const std::string head_path = args.value_or({"--head"}, "");
  const std::string mapping_path = args.value_or({"--mapping"}, "");
  float values[kNumChannels] = {};
  for (int c = 0; c < kNumChannels; ++c) {
    std::string opt_name = "--" + std::string(name(channel_at(c)));
    std::string lower = opt_name;
    for (auto& ch : lower) ch = char(std::tolower(static_cast<unsigned char>(ch)));
    values[c] = float(args.number({std::string_view(opt_name), std::string_view(lower)}, 0.0));
  }
  args.positionals(0, 0);
  if (opt.width < 16 || opt.height < 16 || opt.width > 4096 || opt.height > 4096)
    throw UsageError("--width and --height must be 16..4096");
  for (int a = 0; a < kNumAUs; ++a)
    if (values[a] < 0 || values[a] > 5) throw UsageError("AU intensities are 0..5");
  const render::Head head = load_head_or_default(head_path);
  Compositor comp(head, load_mapping_or_default(mapping_path), opt);
  cv::Mat bgr;
  cv::cvtColor(comp.compose({values}, 0.0), bgr, cv::COLOR_RGBA2BGR);
  plot::write_png(bgr, out);  // encoded in memory, saved atomically
  std::printf("%s\n", out.c_str());
  return 0;
}

const Registration reg{{"pose", "render one still of a head with given AU and rotation values (PNG)",
                        "usage: upperface pose -o OUT.png [--head FILE.glb] [--mapping FILE.json]\n"
                        "                      [--AU01 X ... --AU07 X] [--RX RAD --RY RAD --RZ RAD]\n"
                        "                      [--width 640] [--height 480] [--mouth still|blur] [--msaa N]\n"
                        "  AU intensities 0..5 (OpenFace scale), rotations in radians with OpenFace's\n"
                        "  axes and signs: +RX looks down, +RY turns to the image's left, +RZ tilts the\n"
                        "  top of the head to the image's right.\n",
                        &run_pose}};
}  // namespace
}  // namespace upperface::cli
