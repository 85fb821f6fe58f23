// `upperface demo`: the main job of the quick start. Speaks the bundled sentence into a session,
// with the default model's prediction when one is bundled, then opens the session in the viewer
// when a display exists, or renders it to a video with sound when there is none.
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "command.hpp"
#include "upperface/formats/session.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

const char* kUsage =
    "usage: upperface demo [-o DIR] [--text \"TEXT\"] [--voice V] [--model M] [--video] [--width W --height "
    "H]\n"
    "  1. speaks the bundled sentence (assets/demo_sentence.txt) or TEXT with espeak-ng into\n"
    "     DIR/session.json (default DIR: ./upperface-demo), with SYNTHETIC ground truth;\n"
    "  2. with it, the prediction of the default model (assets/model.safetensors, else the LSTM\n"
    "     baseline assets/baseline-lstm.safetensors; --model as for `say`);\n"
    "  3. opens the session in upperface-view when $DISPLAY is set (close the window to finish),\n"
    "     otherwise (or with --video) renders DIR/demo.mp4 with sound.\n";

// Runs another registered subcommand in-process, as `upperface NAME TOKENS...` would.
int run_sub(const std::string& name, std::vector<std::string> tokens) {
  for (const auto& c : commands())
    if (name == c.name) {
      Args a(name, std::move(tokens));
      std::fprintf(stderr, "demo: upperface %s\n", name.c_str());
      return c.run(a);
    }
  throw Error("this build has no '" + name + "' command");
}

std::string read_sentence(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw FileError(p, "cannot open the bundled demo sentence");
  std::string s;
  std::getline(f, s);
  if (s.empty()) throw FileError(p, "the demo sentence is empty");
  return s;
}

// The viewer lives next to this executable (build/app/upperface-view).
fs::path viewer_path() {
  std::error_code ec;
  fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (ec) return {};
  fs::path v = self.parent_path() / "upperface-view";
  return fs::exists(v) ? v : fs::path();
}

int run_demo(Args& args) {
  const fs::path assets = UPPERFACE_ASSETS_DIR;
  const fs::path out = args.value_or({"-o", "--output"}, "upperface-demo");
  auto text = args.value({"--text"});
  const std::string voice = args.value_or({"--voice"}, "en-us");
  const bool video = args.flag({"--video"});
  const auto model = args.value({"--model", "-m"});
  const std::string width = std::to_string(args.integer({"--width"}, 640));
  const std::string height = std::to_string(args.integer({"--height"}, 480));
  args.positionals(0, 0);
  const std::string sentence = text ? *text : read_sentence(assets / "demo_sentence.txt");

  std::vector<std::string> say = {sentence, "-o", out.string(), "--voice", voice};
  if (model) say.insert(say.end(), {"--model", *model});
  if (int rc = run_sub("say", say)) return rc;
  const fs::path session = out / "session.json";
  const bool predicted = !load_session(session).predictions.empty();
  if (!predicted) std::fprintf(stderr, "demo: no model bundled; showing the synthetic ground truth\n");

  const char* display = std::getenv("DISPLAY");
  fs::path viewer = viewer_path();
  if (!video && display && *display && !viewer.empty()) {
    std::fprintf(stderr, "demo: opening %s in %s\n", session.string().c_str(), viewer.string().c_str());
    std::fflush(nullptr);
    std::string s = session.string(), v = viewer.string();
    execl(v.c_str(), v.c_str(), s.c_str(), static_cast<char*>(nullptr));
    throw Error("cannot start the viewer " + v);
  }
  const fs::path mp4 = out / "demo.mp4";
  std::vector<std::string> r = {session.string(), "-o", mp4.string(), "--width", width, "--height", height};
  if (predicted) {
    r.insert(r.end(), {"--layout", "pred-vs-gt"});
  } else {
    r.insert(r.end(), {"--show", "gt"});
  }
  if (int rc = run_sub("render", r)) return rc;
  std::printf("demo: wrote %s (no display; open %s in upperface-view to explore it)\n", mp4.string().c_str(),
              session.string().c_str());
  return 0;
}

const Registration reg{{"demo",
                        "the quick start's main job: say the bundled sentence, predict, view or render",
                        kUsage, &run_demo}};

}  // namespace
}  // namespace upperface::cli
