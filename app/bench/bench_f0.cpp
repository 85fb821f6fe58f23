// Bench `f0`: F0 accuracy (GPE, VDE) and speed on FDA-UE against its laryngograph reference,
// with Praat's "To Pitch (ac)" run on the same files and frames as the baseline.
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "bench.hpp"
#include "upperface/base/error.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

namespace upperface::cli {

namespace {

namespace fs = std::filesystem;

constexpr double kRefHopS = 0.015;  // FDA-UE reference: frame i at t = 0.015 * i

// The Praat script is generated here at run time (not read from the source tree) so that the
// benchmark works from any build or install location. Arguments: a list file with one WAV path
// per line, an output folder, and a repetition count. Each file's `To Pitch (ac)` is timed with
// Praat's own stopwatch (best of the repetitions, excluding file reading and writing); the
// frames of the last run go to OUT/<i>.txt as "time<TAB>Hz" (--undefined-- where unvoiced).
// Settings: Praat's standard ac parameters with a 5 ms step and a 50-550 Hz range.
constexpr const char* kPraatScript = R"(form Pitch of a list of files
  sentence listfile
  sentence outdir
  natural reps 1
endform
strings = Read Strings from raw text file: listfile$
n = Get number of strings
total = 0
for i to n
  selectObject: strings
  path$ = Get string: i
  snd = Read from file: path$
  best = 1e30
  for rep to reps
    selectObject: snd
    stopwatch
    pitch = To Pitch (ac): 0.005, 50, 15, "no", 0.03, 0.45, 0.01, 0.35, 0.14, 550
    elapsed = stopwatch
    if elapsed < best
      best = elapsed
    endif
    if rep < reps
      removeObject: pitch
    endif
  endfor
  total += best
  selectObject: pitch
  nf = Get number of frames
  text$ = ""
  for f to nf
    t = Get time from frame number: f
    v = Get value in frame: f, "Hertz"
    text$ = text$ + fixed$(t, 6) + tab$ + fixed$(v, 3) + newline$
  endfor
  writeFile: outdir$ + "/" + string$(i) + ".txt", text$
  removeObject: snd, pitch
endfor
writeInfoLine: fixed$(total, 6)
)";

struct Item {
  fs::path wav;
  std::vector<float> ref;
  Audio audio;
  F0Track ours, praat;
};

double thread_cpu_s() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) + 1e-9 * double(ts.tv_nsec);
}

std::string slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Praat's frames onto a 5 ms grid from t = 0 (nearest grid frame; Praat centres its frames in
// the signal, so they sit at most 2.5 ms off the grid).
F0Track praat_track(const fs::path& txt, double duration_s) {
  F0Track t;
  t.hop_s = 0.005;
  const size_t n = size_t(std::floor(duration_s / t.hop_s + 1e-9)) + 1;
  t.f0_hz.assign(n, 0.0f);
  t.voiced.assign(n, 0);
  std::ifstream in(txt);
  if (!in) throw FileError(txt, "Praat wrote no output for this file");
  std::string line;
  while (std::getline(in, line)) {
    const auto tab = line.find('\t');
    if (tab == std::string::npos) continue;
    const double time = std::stod(line.substr(0, tab));
    const std::string v = line.substr(tab + 1);
    const long k = std::lround(time / t.hop_s);
    if (k < 0 || size_t(k) >= n || v.find("undefined") != std::string::npos) continue;
    const float hz = std::stof(v);
    if (hz > 0) t.f0_hz[size_t(k)] = hz, t.voiced[size_t(k)] = 1;
  }
  return t;
}

// CPU time (user + system) of all waited-for child processes so far.
double children_cpu_s() {
  rusage ru{};
  getrusage(RUSAGE_CHILDREN, &ru);
  return double(ru.ru_utime.tv_sec + ru.ru_stime.tv_sec) +
         1e-6 * double(ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

struct PraatRun {
  double stopwatch_s = 0;  // summed best-of-reps `To Pitch (ac)` wall time, by Praat's stopwatch
  double cpu_s = 0;        // CPU time of the whole Praat process (start-up, reading, writing too)
};

// Runs Praat on every file (frames into items[].praat), or throws Error.
PraatRun run_praat(std::vector<Item>& items, int reps) {
  const fs::path dir = fs::temp_directory_path() / ("upperface-bench-f0-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  std::ofstream(dir / "pitch.praat") << kPraatScript;
  {
    std::ofstream list(dir / "list.txt");
    for (const auto& it : items) list << it.wav.string() << "\n";
  }
  const std::string cmd = "praat --run '" + (dir / "pitch.praat").string() + "' '" +
                          (dir / "list.txt").string() + "' '" + dir.string() + "' " + std::to_string(reps) +
                          " >'" + (dir / "stdout.txt").string() + "' 2>'" + (dir / "stderr.txt").string() +
                          "' </dev/null";
  const double cpu0 = children_cpu_s();
  const int rc = std::system(cmd.c_str());
  const double cpu = children_cpu_s() - cpu0;
  if (rc != 0) {
    const std::string err = slurp(dir / "stderr.txt");
    fs::remove_all(dir);
    throw Error("praat failed (exit status " + std::to_string(rc) + "): " + err.substr(0, 300));
  }
  const double total = std::atof(slurp(dir / "stdout.txt").c_str());
  for (size_t i = 0; i < items.size(); ++i)
    items[i].praat = praat_track(dir / (std::to_string(i + 1) + ".txt"), items[i].audio.duration_s());
  fs::remove_all(dir);
  if (!(total > 0)) throw Error("praat reported no analysis time");
  return {total, cpu};
}

bool have_praat() { return std::system("praat --version >/dev/null 2>&1") == 0; }

void run_f0_bench(const BenchOptions& opt, nlohmann::json& out) {
  const fs::path dir = fs::path(opt.shared) / "data/pitch/fda_ue";
  if (!fs::is_directory(dir)) {
    std::fprintf(stderr, "  skipped: %s is absent\n", dir.string().c_str());
    out["f0_skipped"] = dir.string() + " is absent";
    return;
  }
  std::vector<Item> items;
  for (const auto& e : fs::directory_iterator(dir)) {
    if (e.path().extension() != ".wav") continue;
    fs::path ref = e.path();
    ref.replace_extension(".f0ref");
    if (!fs::exists(ref)) continue;
    items.push_back({e.path(), read_f0_reference(ref), read_audio(e.path()), {}, {}});
  }
  std::sort(items.begin(), items.end(), [](const Item& a, const Item& b) { return a.wav < b.wav; });
  if (items.empty()) throw Error(dir.string() + ": no *.wav with a matching *.f0ref");

  // Ours: single thread, best of `reps` per file (wall clock and this thread's CPU time).
  const int reps = opt.quick ? 1 : 3;
  double audio_s = 0, wall_s = 0, cpu_s = 0;
  for (auto& it : items) {
    double best_wall = 1e30, sum_cpu = 0;
    for (int r = 0; r < reps; ++r) {
      const auto w0 = std::chrono::steady_clock::now();
      const double c0 = thread_cpu_s();
      it.ours = track_f0(it.audio);
      sum_cpu += thread_cpu_s() - c0;
      best_wall =
          std::min(best_wall, std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count());
    }
    audio_s += it.audio.duration_s();
    wall_s += best_wall;
    cpu_s += sum_cpu / reps;  // mean, to match Praat's CPU figure below
  }

  double praat_s = 0, praat_cpu_s = 0;
  std::string praat_error;
  if (!have_praat()) {
    praat_error = "praat is not installed";
  } else {
    try {
      const PraatRun run = run_praat(items, reps);
      praat_s = run.stopwatch_s;
      // Praat has no CPU clock of its own: two more repetitions per file cost this much more
      // CPU time, which is twice the CPU time of one `To Pitch (ac)` pass over all files.
      if (!opt.quick) praat_cpu_s = (run_praat(items, reps + 2).cpu_s - run.cpu_s) / 2;
    } catch (const std::exception& e) {
      praat_error = describe(e);
    }
  }
  const bool praat = praat_error.empty();

  // Error rates per group: all files, male (rl) / female (sb), the tuning half / held-out half.
  struct Group {
    const char* name;
    F0Errors ours, praat;
  };
  std::vector<Group> groups{{"all files", {}, {}},
                            {"male (rl)", {}, {}},
                            {"female (sb)", {}, {}},
                            {"tuning half", {}, {}},
                            {"held-out half", {}, {}}};
  for (size_t i = 0; i < items.size(); ++i) {
    const auto& it = items[i];
    const F0Errors a = compare_f0(it.ours, it.ref, kRefHopS);
    const F0Errors b = praat ? compare_f0(it.praat, it.ref, kRefHopS) : F0Errors{};
    const bool male = it.wav.filename().string().rfind("rl", 0) == 0;
    for (size_t g : {size_t(0), size_t(male ? 1 : 2), size_t(i % 2 == 0 ? 3 : 4)}) {
      groups[g].ours += a;
      groups[g].praat += b;
    }
  }

  const double ours_x = audio_s / wall_s, ours_cpu_x = audio_s / cpu_s;
  std::fprintf(stderr, "  FDA-UE: %zu files, %.1f s of speech, %ld reference frames (laryngograph, 15 ms)\n",
               items.size(), audio_s, groups[0].ours.frames);
  std::fprintf(stderr, "  %-14s | %-22s | %-22s\n", "", "upperface f0",
               praat ? "Praat 6.3 To Pitch (ac)" : "Praat");
  std::fprintf(stderr, "  %-14s | %9s %12s | %9s %12s\n", "frames", "GPE %", "VDE %", "GPE %", "VDE %");
  for (const auto& g : groups) {
    if (praat)
      std::fprintf(stderr, "  %-14s | %9.2f %12.2f | %9.2f %12.2f\n", g.name, g.ours.gpe_pct(),
                   g.ours.vde_pct(), g.praat.gpe_pct(), g.praat.vde_pct());
    else
      std::fprintf(stderr, "  %-14s | %9.2f %12.2f | %22s\n", g.name, g.ours.gpe_pct(), g.ours.vde_pct(),
                   "-");
  }
  std::fprintf(stderr, "  speed, wall clock, best of %d per file: upperface %.0fx real time (1 thread)", reps,
               ours_x);
  if (praat)
    std::fprintf(stderr, ", Praat %.0fx (its stopwatch): upperface %.1fx faster\n", audio_s / praat_s,
                 praat_s / wall_s);
  else
    std::fprintf(stderr, "\n  Praat baseline skipped: %s\n", praat_error.c_str());
  std::fprintf(stderr, "  speed, CPU time, mean of %d: upperface %.0fx real time", reps, ours_cpu_x);
  if (praat_cpu_s > 0)
    std::fprintf(stderr, ", Praat %.0fx: upperface %.1fx faster\n", audio_s / praat_cpu_s,
                 praat_cpu_s / cpu_s);
  else
    std::fprintf(stderr, "\n");

  out["f0_files"] = items.size();
  out["f0_audio_s"] = audio_s;
  out["f0_ref_frames"] = groups[0].ours.frames;
  out["f0_gpe_pct"] = groups[0].ours.gpe_pct();
  out["f0_vde_pct"] = groups[0].ours.vde_pct();
  out["f0_heldout_gpe_pct"] = groups[4].ours.gpe_pct();
  out["f0_heldout_vde_pct"] = groups[4].ours.vde_pct();
  out["f0_x_realtime"] = ours_x;
  out["f0_cpu_x_realtime"] = ours_cpu_x;
  if (praat) {
    out["praat_gpe_pct"] = groups[0].praat.gpe_pct();
    out["praat_vde_pct"] = groups[0].praat.vde_pct();
    out["praat_heldout_gpe_pct"] = groups[4].praat.gpe_pct();
    out["praat_heldout_vde_pct"] = groups[4].praat.vde_pct();
    out["praat_x_realtime"] = audio_s / praat_s;
    out["f0_speed_vs_praat"] = praat_s / wall_s;
    if (praat_cpu_s > 0) {
      out["praat_cpu_x_realtime"] = audio_s / praat_cpu_s;
      out["f0_cpu_speed_vs_praat"] = praat_cpu_s / cpu_s;
    }
  } else {
    out["praat_skipped"] = praat_error;
  }
}

const BenchRegistration reg{
    {"f0", "F0 accuracy (GPE, VDE) and speed on FDA-UE, Praat ac as the baseline", &run_f0_bench}};

}  // namespace

}  // namespace upperface::cli
