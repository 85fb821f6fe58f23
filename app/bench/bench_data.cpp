// Bench `data`: reading speed of the word, OpenFace and curves formats and IPU segmentation, with
// Praat's own TextGrid reader (timed by its stopwatch) and the raw file read as baselines.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "bench.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/openface.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

// Best-of-`reps` wall time of f(), in seconds.
template <class F>
double best_of(int reps, F f) {
  double best = 1e30;
  for (int r = 0; r < reps; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    f();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

// Praat reads the TextGrid `reps` times and prints its best time (its own stopwatch, so the
// program start is excluded). Returns a negative number when Praat is absent or fails.
double praat_read_s(const fs::path& tg, int reps, const fs::path& tmp) {
  const fs::path script = tmp / "bench_read_textgrid.praat";
  std::ofstream(script) << "form Read\n  sentence file\n  natural reps 1\nendform\nbest = 1e30\n"
                           "for rep to reps\n  stopwatch\n  tg = Read from file: file$\n  t = stopwatch\n"
                           "  removeObject: tg\n  if t < best\n    best = t\n  endif\nendfor\n"
                           "writeInfoLine: fixed$(best, 9)\n";
  const fs::path out = tmp / "bench_read_textgrid.out";
  std::string cmd = "praat --run '" + script.string() + "' '" + tg.string() + "' " + std::to_string(reps) +
                    " >'" + out.string() + "' 2>/dev/null";
  if (std::system(cmd.c_str()) != 0) return -1;
  std::ifstream in(out);
  double s = -1;
  in >> s;
  return s;
}

void run_data_bench(const BenchOptions& opt, nlohmann::json& out) {
  const int reps = opt.quick ? 5 : 50;
  const fs::path shared = opt.shared;
  const fs::path tmp = fs::temp_directory_path() / ("upperface_bench_data_" + std::to_string(::getpid()));
  fs::create_directories(tmp);
  nlohmann::json j;
  j["reps"] = reps;
  j["timing"] = "best of reps, wall clock, one thread";

  // TextGrid: ours vs Praat's reader vs reading the bytes.
  const fs::path mfa = shared / "data/speech/mfa/cold_corpus.TextGrid";
  if (fs::exists(mfa)) {
    nlohmann::json t;
    t["file"] = "data/speech/mfa/cold_corpus.TextGrid";
    t["bytes"] = fs::file_size(mfa);
    const double ours = best_of(reps, [&] { (void)read_textgrid(mfa); });
    const double raw = best_of(reps, [&] { (void)read_file_bytes(mfa); });
    t["ours_s"] = ours;
    t["raw_read_s"] = raw;
    t["ours_over_raw_read"] = ours / raw;
    const double praat = praat_read_s(mfa, reps, tmp);
    if (praat > 0) {
      t["praat_s"] = praat;
      t["praat_over_ours"] = praat / ours;
    } else {
      t["praat_s"] = nullptr;
    }
    Tier words = read_words(mfa);
    const double seg = best_of(reps, [&] { (void)segment_ipus(words); });
    t["segment_ipus_s"] = seg;
    t["segment_over_read"] = seg / ours;
    j["textgrid"] = t;
    std::fprintf(stderr, "  TextGrid %s: ours %.1f us, Praat %.1f us, raw read %.1f us; IPUs %.1f us\n",
                 mfa.filename().c_str(), ours * 1e6, praat * 1e6, raw * 1e6, seg * 1e6);
  }

  // OpenFace 2.x (431 columns) -> curves.
  const fs::path of = shared / "data/openface/pyfeat_OpenFace_Test.csv";
  if (fs::exists(of)) {
    nlohmann::json t;
    t["file"] = "data/openface/pyfeat_OpenFace_Test.csv";
    t["bytes"] = fs::file_size(of);
    const double ours = best_of(reps, [&] { (void)read_openface(of); });
    const double raw = best_of(reps, [&] { (void)read_file_bytes(of); });
    t["ours_s"] = ours;
    t["raw_read_s"] = raw;
    t["ours_over_raw_read"] = ours / raw;
    t["mb_per_s"] = double(fs::file_size(of)) / ours / 1e6;
    j["openface"] = t;
    std::fprintf(stderr, "  OpenFace %s: %.2f ms (%.1f MB/s), raw read %.3f ms\n", of.filename().c_str(),
                 ours * 1e3, double(fs::file_size(of)) / ours / 1e6, raw * 1e3);
  }

  // Curves CSV: 10 minutes at 24 fps. The values are generated (synthetic), only the speed counts.
  {
    Curves c;
    c.fps = 24;
    c.synthetic = true;
    c.source = "synthetic:bench";
    const long n = 24 * 600;
    c.values.resize(n, kNumChannels);
    for (long k = 0; k < n; ++k)
      for (int ch = 0; ch < kNumChannels; ++ch)
        c.values(k, ch) = float(std::sin(0.01 * double(k) + ch)) * 2.0f;
    const fs::path p = tmp / "curves.csv";
    const int r = std::max(2, reps / 5);
    const double w = best_of(r, [&] { write_curves_csv(c, p); });
    const double rd = best_of(r, [&] { (void)read_curves_csv(p); });
    const double raw = best_of(r, [&] { (void)read_file_bytes(p); });
    nlohmann::json t;
    t["synthetic"] = true;
    t["frames"] = n;
    t["bytes"] = fs::file_size(p);
    t["write_s"] = w;
    t["read_s"] = rd;
    t["raw_read_s"] = raw;
    t["read_over_raw_read"] = rd / raw;
    t["sample_ns"] = best_of(r,
                             [&] {
                               float s = 0;
                               for (int i = 0; i < 100000; ++i) s += sample(c, Channel::RY, 0.0061 * i);
                               if (s == 12345.f) std::fprintf(stderr, " ");  // keep the loop
                             }) /
                     100000 * 1e9;
    j["curves_csv"] = t;
    std::fprintf(stderr,
                 "  curves CSV (synthetic, %ld frames): write %.1f ms, read %.1f ms, raw read %.2f ms\n", n,
                 w * 1e3, rd * 1e3, raw * 1e3);
  }
  fs::remove_all(tmp);
  out["data"] = j;
}

const BenchRegistration reg{{"data",
                             "TextGrid/OpenFace/curves reading and IPU segmentation speed (Praat baseline)",
                             &run_data_bench}};

}  // namespace
}  // namespace upperface::cli
