// Scripted runs of the real UI loop: synthetic mouse and key input, assertions and screenshots.
//
// One command per line (`#` starts a comment); times in seconds. Input commands go through
// ImGui exactly as a user's mouse and keyboard do:
//   open PATH | reopen | close | quit | wait FRAMES | recover-autosave
//   predict MODEL [TEMPERATURE SEED] [no-text] [no-speech]
//                                greedy (or sampled) prediction on a worker thread, inputs dropped; waits
//   keep-comparison | compare PREDICTION | clear-comparison | heads pred-gt|pred-compared|all
//   spectrogram off|wide|narrow [RANGE_DB [MAX_HZ]] | wait-spectrogram (until the visible tiles are drawn)
//   video-offset S | wait-video  (until the video panel shows the playhead's frame)
//   export-video OUT.mp4 [pred-vs-gt|single|video-pred-gt] [WxH]   `upperface render` in a child process; waits
//                                (refused, e.g. with unsaved edits: "error: ..." in the status)
//   key SPEC                     e.g. space, ctrl+z, ctrl+shift+z, right, f2, enter, escape, d, 3
//   type TEXT                    characters into the focused text field
//   play SECONDS                 Space, SECONDS of manual clock, Space
//   speed X | zoom T0 T1 | fit
//   scrub T0 T1                  drag on the time ruler
//   drag-boundary TIER ITEM start|end T
//   select TIER ITEM             click inside an interval
//   select-span T0 T1            drag on the waveform (time selection)
//   drag-tier TIER T0 T1         drag along a tier lane (in empty annotation space: a new interval)
//   draw-stroke CH T0 V0 T1 V1   drag in a curve lane with the Draw tool
//   screenshot NAME [PANEL]      PANEL: window head video toolbar timeline ruler waveform spectrogram f0 words ipus
//                                annotations status metrics AU01..RZ (default window)
// Assertions (a failure stops the run with the line number and exit code 1):
//   expect playhead T TOL | expect playing 0|1 | expect head-lod 0|1 (the LOD head is shown)
//   expect modified 0|1 | expect title-modified 0|1
//   expect boundary TIER ITEM start|end T TOL | expect label TIER ITEM TEXT | expect count TIER N
//   expect curve truth|prediction CH T V TOL | expect undo-depth N | expect synthetic 0|1
//   expect file PATH | expect status-contains TEXT | expect no-error | expect session-open 0|1
//   expect comparison NAME|none | expect prediction-name NAME | expect probabilities 0|1
//   expect metric 0|1 CH rmse|pcc|ahr|nahr V TOL   (0: the prediction, 1: the compared one)
//   expect video-frame K | expect video-pixel X Y R G B TOL (the shown frame, source pixels)
//   expect video-offset S TOL
#pragma once
#include <imgui.h>

#include <filesystem>
#include <string>
#include <vector>

#include "viewer.hpp"

namespace upperface::viewer {

class Script {
 public:
  // Throws UsageError naming the line of an unknown command or a bad argument count.
  Script(const std::filesystem::path& path, std::filesystem::path screenshot_dir);

  // Before ImGui::NewFrame (after the platform backend's NewFrame): injects this frame's input.
  void before_frame(Viewer& v, ImGuiIO& io);
  // After rendering, before the buffer swap: screenshots and assertions of this frame.
  void after_render(Viewer& v, int fb_width, int fb_height);
  bool done() const { return pc_ >= cmds_.size() || failed_; }
  bool failed() const { return failed_; }
  const std::string& error() const { return error_; }
  const std::vector<std::string>& log() const { return log_; }

  // What one op of the table in script.cpp sees during one UI frame.
  struct Frame;

 private:
  struct Cmd {
    int line;
    std::vector<std::string> w;
  };
  void fail(const std::string& what);
  void next();
  ImVec2 tier_point(Viewer& v, const std::string& tier, double t) const;

  std::filesystem::path path_, shots_;
  std::vector<Cmd> cmds_;
  size_t pc_ = 0;
  int sub_ = 0;  // frame within a multi-frame command
  bool failed_ = false;
  std::string error_;
  std::vector<std::string> log_;
  std::filesystem::path last_opened_;
  // Input of the current frame.
  ImVec2 mouse_{-1, -1};
  bool mouse_down_ = false;
  // Mouse path of a drag: from, to, and frames to move.
  ImVec2 from_{}, to_{};
  std::string pending_shot_, pending_panel_;
};

}  // namespace upperface::viewer
