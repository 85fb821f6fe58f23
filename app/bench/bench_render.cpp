// `upperface bench --only render`: export speed (render + read-back + H.264 encode through ffmpeg)
// at 640x480 and 1280x720, with the render-only speed measured in the same run as the baseline.
// The curves are synthetic sinusoids (the speed does not depend on where the curves come from).
#include <sys/resource.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>

#include "bench.hpp"
#include "compose.hpp"
#include "export_video.hpp"
#include "upperface/render/video.hpp"

namespace upperface::cli {
namespace {

std::array<float, kNumChannels> synthetic_row(double t) {
  std::array<float, kNumChannels> v{};
  for (int c = 0; c < kNumAUs; ++c) v[size_t(c)] = float(2.5 + 2.5 * std::sin(t * (1.3 + 0.4 * c)));
  v[size_t(index(Channel::RX))] = float(0.15 * std::sin(t * 0.9));
  v[size_t(index(Channel::RY))] = float(0.25 * std::sin(t * 0.7));
  v[size_t(index(Channel::RZ))] = float(0.08 * std::sin(t * 1.1));
  return v;
}

// CPU seconds used so far by this process and its waited-for children (ffmpeg).
double cpu_seconds() {
  double s = 0;
  for (int who : {RUSAGE_SELF, RUSAGE_CHILDREN}) {
    rusage u{};
    getrusage(who, &u);
    s += double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
         1e-6 * double(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
  }
  return s;
}

// One export of `frames` synthetic frames; returns wall seconds, CPU seconds (this process and
// ffmpeg) and the file size.
struct ExportRun {
  double wall_s = 0, cpu_s = 0;
  long bytes = 0;
};
ExportRun timed_export(Compositor& comp, const Curves& curves, long frames, const render::VideoOptions& vo,
                       bool pipelined, const std::filesystem::path& tmp) {
  ExportJob job;
  job.panels = {&curves};
  job.frames = frames;
  job.pipelined = pipelined;
  const double cpu0 = cpu_seconds();
  const auto t0 = std::chrono::steady_clock::now();
  export_video(comp, job, vo, tmp);
  ExportRun r;
  r.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.cpu_s = cpu_seconds() - cpu0;
  r.bytes = long(std::filesystem::file_size(tmp));
  std::error_code ec;
  std::filesystem::remove(tmp, ec);
  return r;
}

void run(const BenchOptions& opt, nlohmann::json& out) {
  const render::Head head = load_head_or_default("");
  const long frames = opt.quick ? 48 : 192;
  const double fps = 24.0;
  // Synthetic sinusoid curves at the video's rate, labelled synthetic.
  Curves curves;
  curves.fps = fps;
  curves.synthetic = true;
  curves.source = "synthetic:bench-sinusoids";
  curves.values.resize(frames + 6, kNumChannels);
  for (long k = 0; k < curves.values.rows(); ++k) {
    const auto v = synthetic_row(double(k) / fps);
    for (int c = 0; c < kNumChannels; ++c) curves.values(k, c) = v[size_t(c)];
  }
  const auto tmp = std::filesystem::temp_directory_path() / "upperface_bench_render.mp4";
  nlohmann::json table = nlohmann::json::object();
  for (auto [w, h] : {std::pair{640, 480}, std::pair{1280, 720}}) {
    ComposeOptions co;
    co.width = w;
    co.height = h;
    co.labels = {"predicted"};
    Compositor comp(head, render::default_mapping(), co);
    using clock = std::chrono::steady_clock;
    // Warm-up: llvmpipe compiles shader variants on first use.
    for (long k = 0; k < 6; ++k) {
      auto v = synthetic_row(double(k) / fps);
      comp.compose({v.data()}, double(k) / fps);
    }
    // Render only (draw + glFinish), the in-run baseline.
    const double rcpu0 = cpu_seconds();
    auto t0 = clock::now();
    for (long k = 0; k < frames; ++k) {
      auto v = synthetic_row(double(k) / fps);
      comp.draw_only({v.data()}, double(k) / fps);
    }
    const double render_s = std::chrono::duration<double>(clock::now() - t0).count();
    const double render_cpu_s = cpu_seconds() - rcpu0;
    render::VideoOptions vo;
    vo.width = w;
    vo.height = h;
    vo.fps = fps;
    vo.threads = opt.threads;
    // Before: one thread draws, reads back synchronously, blurs, labels and pipes (superfast).
    vo.preset = "superfast";
    const ExportRun before = timed_export(comp, curves, frames, vo, false, tmp);
    // Pipelined (PBO read-back, encoding thread), same preset, then the default preset.
    const ExportRun piped = timed_export(comp, curves, frames, vo, true, tmp);
    vo.preset = default_preset(w, h);
    const ExportRun after =
        vo.preset == "superfast" ? piped : timed_export(comp, curves, frames, vo, true, tmp);
    const std::string size = std::to_string(w) + "x" + std::to_string(h);
    auto fps_of = [&](const ExportRun& r) { return double(frames) / r.wall_s; };
    out["export_fps_" + size] = fps_of(after);
    table[size] = {{"render_only_fps", double(frames) / render_s},
                   {"export_fps", fps_of(after)},
                   {"preset", vo.preset},
                   {"export_sync_superfast_fps", fps_of(before)},
                   {"export_pipelined_superfast_fps", fps_of(piped)},
                   {"pipelined_over_sync", before.wall_s / piped.wall_s},
                   {"export_over_render", render_s / after.wall_s},
                   {"realtime_factor_at_24fps", fps_of(after) / 24.0},
                   {"render_cpu_seconds_per_frame", render_cpu_s / double(frames)},
                   {"export_cpu_seconds_per_frame", after.cpu_s / double(frames)},
                   {"sync_superfast_cpu_seconds_per_frame", before.cpu_s / double(frames)},
                   {"bytes_per_frame", double(after.bytes) / double(frames)},
                   {"superfast_bytes_per_frame", double(piped.bytes) / double(frames)}};
    std::fprintf(stderr,
                 "  %-9s render only %6.1f fps | export: sync superfast %6.1f fps, pipelined superfast %6.1f "
                 "fps, pipelined %s %6.1f fps (%.1f ms CPU/frame)\n",
                 size.c_str(), double(frames) / render_s, fps_of(before), fps_of(piped), vo.preset.c_str(),
                 fps_of(after), 1000 * after.cpu_s / double(frames));
  }
  out["render"] = {{"frames", frames},
                   {"head", head.source.filename().string()},
                   {"vertices", head.vertex_count()},
                   {"curves", "synthetic sinusoids"},
                   {"encoder", "ffmpeg libx264 CRF 20, threads " + std::to_string(opt.threads) +
                                   "; preset superfast up to 640x480, ultrafast above"},
                   {"msaa", "4 at 640x480, 0 at 1280x720 (the render command's defaults)"},
                   {"sizes", table}};
}

const BenchRegistration reg{{"render", "offscreen export speed (OSMesa render + read-back + H.264)", &run}};

}  // namespace
}  // namespace upperface::cli
