// upperface-view: the GLFW + Dear ImGui viewer and annotation tool (interactive, scripted, benchmark).
#include <GLFW/glfw3.h>
#include <imgui.h>
#include <imgui_impl_glfw.h>
#include <imgui_impl_opengl3.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "script.hpp"
#include "upperface/base/error.hpp"
#include "viewer.hpp"

namespace {

const char* kUsage =
    "usage: upperface-view [SESSION.json] [options]\n"
    "\n"
    "Opens a session (audio, words, ground truth, predictions, annotations) for viewing,\n"
    "playback with sound, and annotation. Without SESSION, type a path in the path field,\n"
    "pick File > Open recent, or drop a session file on the window.\n"
    "\n"
    "options:\n"
    "  --script FILE         run a scripted sequence of UI input and assertions, then exit\n"
    "                        (0: every assertion held, 1: one failed, 2: a bad script)\n"
    "  --screenshots DIR     where the script's `screenshot` commands write PNGs (default .)\n"
    "  --bench-frames N      draw N frames in each phase (no session; playing with the whole\n"
    "                        recording in view; playing in a 10 s view; zooming between half and\n"
    "                        all of it; zooming from all of it to 2 s and back), print the\n"
    "                        frame rate and CPU time per frame of each as JSON\n"
    "  --bench-profile       also time the head and timeline redraws (glFinish around each, which\n"
    "                        itself costs some fps)\n"
    "  --bench-load N        while benchmarking, run N busy-loop processes (one core each) and\n"
    "                        report the CPU share they got (default 0)\n"
    "  --size WxH            window size (default 1280x800)\n"
    "  --head-2d             start with the 2D schematic head instead of the 3D head\n"
    "  --head-scale S        render the 3D heads at S times the panel's resolution (0.25..2,\n"
    "                        default 1; below 1 is cheaper on software GL, upscaled smoothly)\n"
    "  --head-lod R          while playing, draw a copy of the 3D head simplified to R of its\n"
    "                        triangles (0.05..1, default 0.3; 1: always the full head); paused,\n"
    "                        the full head is drawn\n"
    "  --autosave-every S    seconds between autosaves to SESSION.autosave (default 20)\n"
    "  -h, --help            this text\n";

struct Options {
  std::string session, script, shots, size = "1280x800";
  long bench_frames = 0;
  double autosave_every = 20;
  double head_scale = 1.0;
  double head_lod = 0.3;
  long bench_load = 0;
  bool head_2d = false, bench_profile = false;
  int width = 1280, height = 800;
};

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw upperface::UsageError(a + " needs a value");
      return argv[++i];
    };
    if (a == "-h" || a == "--help") {
      std::cout << kUsage;
      std::exit(0);
    } else if (a == "--script") {
      o.script = value();
    } else if (a == "--screenshots") {
      o.shots = value();
    } else if (a == "--bench-frames") {
      const std::string v = value();
      char* end = nullptr;
      o.bench_frames = std::strtol(v.c_str(), &end, 10);
      if (*end || o.bench_frames <= 0 || o.bench_frames > 1000000)
        throw upperface::UsageError("--bench-frames needs a count in 1..1000000, got '" + v + "'");
    } else if (a == "--head-scale") {
      const std::string v = value();
      char* end = nullptr;
      o.head_scale = std::strtod(v.c_str(), &end);
      if (*end || !(o.head_scale >= 0.25 && o.head_scale <= 2))
        throw upperface::UsageError("--head-scale needs a factor in 0.25..2, got '" + v + "'");
    } else if (a == "--head-lod") {
      const std::string v = value();
      char* end = nullptr;
      o.head_lod = std::strtod(v.c_str(), &end);
      if (*end || !(o.head_lod >= 0.05 && o.head_lod <= 1))
        throw upperface::UsageError("--head-lod needs a share of triangles in 0.05..1, got '" + v + "'");
    } else if (a == "--bench-load") {
      const std::string v = value();
      char* end = nullptr;
      o.bench_load = std::strtol(v.c_str(), &end, 10);
      if (*end || v.empty() || o.bench_load < 0 || o.bench_load > 64)
        throw upperface::UsageError("--bench-load needs a process count in 0..64, got '" + v + "'");
    } else if (a == "--bench-profile") {
      o.bench_profile = true;
    } else if (a == "--head-2d") {
      o.head_2d = true;
    } else if (a == "--autosave-every") {
      const std::string v = value();
      char* end = nullptr;
      o.autosave_every = std::strtod(v.c_str(), &end);
      if (*end || !(o.autosave_every >= 0) || o.autosave_every > 86400)
        throw upperface::UsageError("--autosave-every needs seconds in 0..86400, got '" + v + "'");
    } else if (a == "--size") {
      o.size = value();
      if (std::sscanf(o.size.c_str(), "%dx%d", &o.width, &o.height) != 2 || o.width < 320 || o.height < 240 ||
          o.width > 8192 || o.height > 8192)
        throw upperface::UsageError("--size needs WxH between 320x240 and 8192x8192, got '" + o.size + "'");
    } else if (!a.empty() && a[0] == '-') {
      throw upperface::UsageError("unknown option '" + a + "'");
    } else if (o.session.empty()) {
      o.session = a;
    } else {
      throw upperface::UsageError("one session at a time (got '" + o.session + "' and '" + a + "')");
    }
  }
  if (o.bench_frames > 0 && o.session.empty()) throw upperface::UsageError("--bench-frames needs a SESSION");
  if (o.bench_profile && o.bench_frames == 0)
    throw upperface::UsageError("--bench-profile needs --bench-frames");
  if (o.bench_load > 0 && o.bench_frames == 0)
    throw upperface::UsageError("--bench-load needs --bench-frames");
  return o;
}

upperface::viewer::Viewer* g_viewer = nullptr;

// CPU seconds used by every thread of this process (llvmpipe's rasteriser threads included): the
// benchmark's load-independent cost, since wall time on a shared machine depends on the others.
double process_cpu_s() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
         1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

// --bench-load: busy-loop processes, one core each, for the benchmark's "while other work runs"
// phases; started before the window (a fork of a process with a GL context and threads is not
// safe), killed by their ids when the benchmark ends or fails (and by the kernel if it dies).
class BusyLoad {
 public:
  explicit BusyLoad(long n) {
    for (long i = 0; i < n; ++i) {
      const pid_t pid = fork();
      if (pid < 0)
        throw upperface::Error(std::string("--bench-load: cannot start a load process: ") +
                               std::strerror(errno));
      if (pid == 0) {
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        volatile unsigned long spin = 0;
        for (;;) spin = spin + 1;
      }
      pids_.push_back(pid);
    }
  }
  ~BusyLoad() {
    for (pid_t p : pids_) kill(p, SIGKILL);
    for (pid_t p : pids_) waitpid(p, nullptr, 0);
  }
  BusyLoad(const BusyLoad&) = delete;
  BusyLoad& operator=(const BusyLoad&) = delete;
  long processes() const { return long(pids_.size()); }
  // CPU seconds the load processes have used so far (user + system, from /proc/PID/stat).
  double cpu_s() const {
    double s = 0;
    for (pid_t p : pids_) {
      std::ifstream f("/proc/" + std::to_string(p) + "/stat");
      std::string line;
      std::getline(f, line);
      const auto close = line.rfind(')');
      if (close == std::string::npos) continue;
      std::istringstream rest(line.substr(close + 2));
      std::string field;
      double ut = 0, st = 0;
      for (int k = 3; k <= 15 && rest >> field; ++k) {
        if (k == 14) ut = std::atof(field.c_str());
        if (k == 15) st = std::atof(field.c_str());
      }
      s += (ut + st) / double(sysconf(_SC_CLK_TCK));
    }
    return s;
  }

 private:
  std::vector<pid_t> pids_;
};

void on_drop(GLFWwindow*, int count, const char** paths) {
  std::vector<std::string> v(paths, paths + count);
  if (g_viewer) g_viewer->on_drop(v);
}

void on_close(GLFWwindow* w) {
  if (g_viewer && !g_viewer->request_close()) glfwSetWindowShouldClose(w, GLFW_FALSE);
}

// GLFW and an OpenGL 3.3 core window of o.width x o.height (fixed size and no vsync for a script or
// the benchmark). The caller terminates GLFW.
GLFWwindow* open_window(const Options& o, bool headless_run) {
  glfwSetErrorCallback(
      [](int code, const char* msg) { std::fprintf(stderr, "upperface-view: GLFW %d: %s\n", code, msg); });
  if (!glfwInit()) throw upperface::Error("cannot initialise GLFW (no display? run under xvfb-run -a)");
  glfwWindowHint(GLFW_CONTEXT_VERSION_MAJOR, 3);
  glfwWindowHint(GLFW_CONTEXT_VERSION_MINOR, 3);
  glfwWindowHint(GLFW_OPENGL_PROFILE, GLFW_OPENGL_CORE_PROFILE);
  glfwWindowHint(GLFW_OPENGL_FORWARD_COMPAT, GLFW_TRUE);
  if (headless_run) glfwWindowHint(GLFW_RESIZABLE, GLFW_FALSE);
  GLFWwindow* win = glfwCreateWindow(o.width, o.height, "upperface-view", nullptr, nullptr);
  if (!win) {
    glfwTerminate();
    throw upperface::Error("cannot create a " + o.size + " OpenGL 3.3 core window");
  }
  glfwMakeContextCurrent(win);
  glfwSwapInterval(headless_run ? 0 : 1);
  return win;
}

void init_imgui(GLFWwindow* win) {
  IMGUI_CHECKVERSION();
  ImGui::CreateContext();
  ImGui::GetIO().IniFilename = nullptr;  // no imgui.ini in the user's folder: the layout is fixed
  ImGui::StyleColorsDark();
  ImGui_ImplGlfw_InitForOpenGL(win, true);
  ImGui_ImplOpenGL3_Init("#version 330 core");
}

// The 1-minute load average of the machine (/proc/loadavg), -1 when unknown: printed beside each
// phase, since the wall-clock numbers of a shared machine depend on it.
double load_average() {
  std::FILE* f = std::fopen("/proc/loadavg", "r");
  if (!f) return -1;
  double l = -1;
  if (std::fscanf(f, "%lf", &l) != 1) l = -1;
  std::fclose(f);
  return l;
}

// --bench-frames: phases of N frames each, after 10 warm-up frames: the window with no session (the
// baseline of this machine's GL and X server); the session playing with the whole recording in view
// (as it opens: the timeline reused from its texture); playing in a 10 s view that pages with the
// playhead (new spectrogram tiles and a timeline redraw at each page); playing while the view zooms
// on every frame between half and all of the recording ("zooming": every panel redrawn at its most
// zoomed out, the worst case); and playing while it zooms on every frame from the whole recording
// to 2 s around the playhead and back ("zooming_in": every zoom level, as with the wheel).
class Bench {
 public:
  Bench(const Options& o, const BusyLoad& load) : o_(o), load_(load) {}

  // Before the UI: play through the session by the frame clock (1/30 s of playback per frame); set
  // the phase's view.
  void drive(upperface::viewer::Viewer& viewer) const {
    if (phase_ == 0) return;
    viewer.playback().step(1.0 / 30.0);
    if (!viewer.playback().playing()) {
      viewer.set_playhead(0);
      viewer.playback().play();
    }
    const double d = viewer.data()->audio.duration_s();
    auto& ax = viewer.axis();
    if (phase_ == 1) {
      ax.t0 = 0;
      ax.t1 = d;
    } else if (phase_ == 2 && phase_frame_ == 0) {
      // The playhead at 80% of a 10 s view: the viewer pages it 2 s later, then every 9 s.
      const double w = std::min(d, 10.0);
      ax.t0 = std::clamp(viewer.playhead() - 0.8 * w, 0.0, std::max(0.0, d - w));
      ax.t1 = ax.t0 + w;
    } else if (phase_ == 3) {
      // Half to all of the recording from its start (every panel at its most zoomed out).
      ax.t0 = 0;
      ax.t1 = d * (0.5 + 0.5 * std::abs(std::sin(double(phase_frame_) * 0.05)));
    } else if (phase_ == 4) {
      // Log-spaced widths, whole recording to 2 s and back every 120 frames, around the playhead.
      const double lo = std::log(std::min(d, 2.0)), hi = std::log(d);
      const double u = 0.5 + 0.5 * std::cos(2 * M_PI * double(phase_frame_) / 120.0);
      const double w = std::exp(lo + (hi - lo) * u), ph = viewer.playhead();
      ax.t0 = std::clamp(ph - w / 2, 0.0, std::max(0.0, d - w));
      ax.t1 = ax.t0 + w;
    }
  }

  // After the draw calls: the frame's UI time (t_ui0..t_ui1) and GL time.
  void time_frame(upperface::viewer::Viewer& viewer, double t_ui0, double t_ui1) {
    glFinish();  // so the draw time is the GL work, not just its submission
    const double t_gl = upperface::viewer::wall_seconds();
    if (phase_frame_ >= 10) {
      ui_s_ += t_ui1 - t_ui0;
      gl_s_ += t_gl - t_ui1;
      vertices_ += ImGui::GetDrawData()->TotalVtxCount;
      if (phase_ > 0) {
        spec_partial_ += viewer.spectrogram().band() != upperface::viewer::SpectrogramBand::kOff &&
                         viewer.spectrogram().missing() > 0;
        const auto& v = viewer.video();
        video_late_ += v.has_video() && v.wanted() >= 0 && v.shown() != v.wanted();
      }
    }
  }

  // After the swap: the phase's bookkeeping; true once the last phase has printed the JSON.
  bool end_frame(upperface::viewer::Viewer& viewer, int fw, int fh) {
    ++phase_frame_;
    if (phase_frame_ == 10) {
      t0_ = upperface::viewer::wall_seconds();  // after warm-up
      cpu0_ = process_cpu_s();
      load0_ = load_average();
      load_cpu0_ = load_.cpu_s();
      ui_s_ = gl_s_ = 0;
      vertices_ = spec_partial_ = video_late_ = 0;
      viewer.profile() = {};
    }
    if (phase_frame_ != 10 + o_.bench_frames) return false;
    glFinish();
    record_phase(viewer);
    phase_frame_ = 0;
    if (++phase_ == 5) {
      print(viewer, fw, fh);
      return true;
    }
    if (phase_ == 1) {
      viewer.open(o_.session);
      viewer.playback().play();
    }
    return false;
  }

 private:
  void record_phase(upperface::viewer::Viewer& viewer) {
    const double n = double(o_.bench_frames);
    const double s = upperface::viewer::wall_seconds() - t0_;
    nlohmann::json j;
    j["fps"] = n / s;
    j["cpu_ms_per_frame"] = 1000 * (process_cpu_s() - cpu0_) / n;
    j["ui_ms_per_frame"] = 1000 * ui_s_ / n;
    j["gl_ms_per_frame"] = 1000 * gl_s_ / n;
    j["vertices_per_frame"] = vertices_ / o_.bench_frames;
    j["load_average"] = {load0_, load_average()};  // 1-minute load at the phase's start and end
    if (load_.processes() > 0)  // the share of a core each busy-loop process got during the phase
      j["busy_load_core_share"] = (load_.cpu_s() - load_cpu0_) / s / double(load_.processes());
    if (phase_ > 0) {
      // Frames drawn while a spectrogram tile was still being computed (a coarser one stood in),
      // and while the video panel still showed an earlier frame than the playhead's.
      j["frames_spectrogram_incomplete"] = spec_partial_;
      j["frames_video_behind"] = video_late_;
    }
    if (o_.bench_profile) {
      const auto& pr = viewer.profile();
      j["head_ms_per_frame"] = 1000 * pr.head_s / n;
      j["head_redraws"] = pr.head_draws;
      j["head_lod_redraws"] = pr.head_lod_draws;
      j["timeline_ms_per_frame"] = 1000 * pr.timeline_s / n;
      j["timeline_redraws"] = pr.timeline_draws;
      j["vertices_per_timeline_redraw"] = pr.timeline_draws ? pr.timeline_vertices / pr.timeline_draws : 0;
    }
    bench_[kPhases[phase_]] = j;
  }

  void print(upperface::viewer::Viewer& viewer, int fw, int fh) {
    bench_["frames_per_phase"] = o_.bench_frames;
    bench_["width"] = fw;
    bench_["height"] = fh;
    bench_["session_duration_s"] = viewer.data()->audio.duration_s();
    bench_["video"] = viewer.video().has_video();
    bench_["spectrogram"] = upperface::viewer::spectrogram_band_name(viewer.spectrogram().band());
    bench_["gl_renderer"] = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
    bench_["busy_load_processes"] = load_.processes();
    if (load_.processes() > 0)  // CPU seconds the busy loops used from their start to this report
      bench_["busy_load_cpu_s"] = load_.cpu_s();
    bench_["head_vertices"] = viewer.head_vertices(false);
    bench_["head_lod_vertices"] = viewer.head_vertices(true);
    bench_["head_lod_ratio"] = o_.head_lod;
    const double base = bench_["baseline_empty_window"]["fps"].get<double>();
    for (int p = 1; p < 5; ++p)
      bench_[std::string(kPhases[p]) + "_vs_baseline"] = bench_[kPhases[p]]["fps"].get<double>() / base;
    std::cout << bench_.dump() << "\n";
  }

  static constexpr const char* kPhases[] = {"baseline_empty_window", "playing", "playing_10s_view", "zooming",
                                            "zooming_in"};
  const Options& o_;
  const BusyLoad& load_;
  int phase_ = 0;
  long phase_frame_ = 0;
  double t0_ = 0, cpu0_ = 0, ui_s_ = 0, gl_s_ = 0, load0_ = -1, load_cpu0_ = 0;
  long vertices_ = 0, spec_partial_ = 0, video_late_ = 0;
  nlohmann::json bench_;
};

// After a frame's render: the script's checks; true once it is done (rc 1 when a step failed).
bool script_done(upperface::viewer::Script& script, upperface::viewer::Viewer& viewer, int fw, int fh,
                 int& rc) {
  script.after_render(viewer, fw, fh);
  if (!script.done()) return false;
  for (const auto& l : script.log()) std::fprintf(stderr, "%s\n", l.c_str());
  if (script.failed()) {
    std::fprintf(stderr, "upperface-view: %s\n", script.error().c_str());
    rc = 1;
  }
  return true;
}

int run(const Options& o) {
  const bool headless_run = !o.script.empty() || o.bench_frames > 0;
  const BusyLoad load(o.bench_load);
  GLFWwindow* win = open_window(o, headless_run);
  struct GlfwGuard {
    ~GlfwGuard() { glfwTerminate(); }
  } glfw_guard;
  init_imgui(win);
  struct ImGuiGuard {
    ~ImGuiGuard() {
      ImGui_ImplOpenGL3_Shutdown();
      ImGui_ImplGlfw_Shutdown();
      ImGui::DestroyContext();
    }
  } imgui_guard;

  upperface::viewer::ViewerOptions vo;
  vo.manual_clock = headless_run;
  vo.autosave_every_s = o.autosave_every;
  vo.head_3d = !o.head_2d;
  vo.head_scale = float(o.head_scale);
  vo.head_lod = o.head_lod;
  vo.profile = o.bench_profile;
  auto viewer = std::make_unique<upperface::viewer::Viewer>(vo);
  g_viewer = viewer.get();
  glfwSetDropCallback(win, on_drop);
  glfwSetWindowCloseCallback(win, on_close);
  // The benchmark opens the session after its baseline phase (but fails early on a bad one).
  if (!o.session.empty()) viewer->open(o.session);
  if (o.bench_frames > 0) viewer->close();

  std::optional<upperface::viewer::Script> script;
  if (!o.script.empty()) script.emplace(o.script, o.shots);
  std::optional<Bench> bench;
  if (o.bench_frames > 0) bench.emplace(o, load);

  std::string title;
  int rc = 0;
  while (!glfwWindowShouldClose(win) && !viewer->wants_quit()) {
    if (headless_run || viewer->playback().playing())
      glfwPollEvents();
    else
      glfwWaitEventsTimeout(1.0 / 30.0);  // idle: redraw for autosave, blinking cursors and the clock
    ImGui_ImplOpenGL3_NewFrame();
    ImGui_ImplGlfw_NewFrame();
    if (script) script->before_frame(*viewer, ImGui::GetIO());
    if (bench) bench->drive(*viewer);
    const double t_ui0 = upperface::viewer::wall_seconds();
    ImGui::NewFrame();
    viewer->frame();
    ImGui::Render();
    const double t_ui1 = upperface::viewer::wall_seconds();
    int fw = 0, fh = 0;
    glfwGetFramebufferSize(win, &fw, &fh);
    glViewport(0, 0, fw, fh);
    // The main window has no background quad (a full-window blended fill is a large share of a
    // software-GL frame): the clear colour is its background.
    const ImVec4 bg = ImGui::GetStyleColorVec4(ImGuiCol_WindowBg);
    glClearColor(bg.x, bg.y, bg.z, 1);
    glClear(GL_COLOR_BUFFER_BIT);
    ImGui_ImplOpenGL3_RenderDrawData(ImGui::GetDrawData());
    if (bench) bench->time_frame(*viewer, t_ui0, t_ui1);
    if (script && script_done(*script, *viewer, fw, fh, rc)) break;
    glfwSwapBuffers(win);
    if (const std::string t = viewer->title(); t != title) glfwSetWindowTitle(win, (title = t).c_str());
    if (bench && bench->end_frame(*viewer, fw, fh)) break;
  }
  g_viewer = nullptr;
  viewer.reset();
  glfwDestroyWindow(win);
  return rc;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(parse(argc, argv));
  } catch (const upperface::UsageError& e) {
    std::fprintf(stderr, "upperface-view: %s\n%s", e.what(), kUsage);
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "upperface-view: %s\n", upperface::describe(e).c_str());
    return 1;
  }
}
