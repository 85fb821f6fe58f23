// `upperface bench --only study`: SHA-256 throughput against coreutils' sha256sum on the same
// bytes, the analysis of a large synthetic ratings table, and exact vs approximate rank tests.
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>

#include "bench.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/sha256.hpp"
#include "upperface/base/stats.hpp"
#include "upperface/study/study_analysis.hpp"

namespace upperface::cli {

namespace {

using clock_type = std::chrono::steady_clock;

template <class F>
double best_of(int reps, F&& f) {
  double best = INFINITY;
  for (int r = 0; r < reps; ++r) {
    const auto t0 = clock_type::now();
    f();
    best = std::min(best, std::chrono::duration<double>(clock_type::now() - t0).count());
  }
  return best;
}

void run_study_bench(const BenchOptions& opt, nlohmann::json& out) {
  nlohmann::json j;
  const int reps = opt.quick ? 1 : 3;
  // SHA-256 over the same file: in-process (read + hash) vs the sha256sum program.
  const size_t mb = opt.quick ? 8 : 64;
  const auto path =
      std::filesystem::temp_directory_path() / ("upperface_bench_sha_" + std::to_string(::getpid()));
  {
    std::mt19937_64 g(1);
    std::ofstream f(path, std::ios::binary);
    std::vector<uint64_t> block(1 << 17);
    for (size_t i = 0; i < mb * 8; ++i) {  // 8 blocks of 128 KiB words = 1 MiB
      for (auto& w : block) w = g();
      f.write(reinterpret_cast<const char*>(block.data()),
              std::streamsize(block.size() / 8 * sizeof(uint64_t)));
    }
  }
  std::string ours;
  const double t_ours = best_of(reps, [&] { ours = sha256_file(path); });
  const std::string cmd = "sha256sum " + path.string() + " > /dev/null";
  const double t_coreutils = best_of(reps, [&] {
    if (std::system(cmd.c_str()) != 0) throw Error("bench: sha256sum failed");
  });
  std::filesystem::remove(path);
  j["sha256_mb"] = mb;
  j["sha256_mb_per_s"] = double(mb) / t_ours;
  j["sha256sum_mb_per_s"] = double(mb) / t_coreutils;
  j["sha256_speed_ratio_vs_sha256sum"] = t_coreutils / t_ours;

  // Analysis of a synthetic ratings table: 4 conditions x 5 factors, `n` ratings per condition.
  const int n = opt.quick ? 500 : 5000;
  std::string csv = "participant,condition,naturalness,coherence,human_likeness,synchronisation,alignment\n";
  std::mt19937_64 g(7);
  std::normal_distribution<double> noise(0, 1.3);
  const char* conds[] = {"M", "GT", "BASE", "E"};
  for (int c = 0; c < 4; ++c)
    for (int i = 0; i < n; ++i) {
      csv.push_back('P');
      csv.append(std::to_string(i % 200)).push_back(',');
      csv.append(conds[c]);
      for (int f = 0; f < 5; ++f) {
        csv.push_back(',');
        csv.append(std::to_string(std::clamp(int(std::lround(4 + 0.3 * c + noise(g))), 1, 7)));
      }
      csv.push_back('\n');
    }
  study::Ratings ratings;
  const double t_parse = best_of(reps, [&] { ratings = study::parse_ratings(csv, "synthetic.csv"); });
  const double t_analyze = best_of(reps, [&] { (void)study::analyze(ratings); });
  j["analysis_synthetic_ratings"] = 4 * n;
  j["analysis_parse_s"] = t_parse;
  j["analysis_s"] = t_analyze;

  // Mann-Whitney with 49 + 49 values: exact permutation distribution vs normal approximation.
  std::vector<double> x(49), y(49);
  for (size_t i = 0; i < 49; ++i) x[i] = double(2 * i), y[i] = double(2 * i + 3);
  const double t_exact = best_of(reps, [&] { (void)stats::mann_whitney(x, y); });
  const double t_normal =
      best_of(reps, [&] { (void)stats::mann_whitney(x, y, stats::Alternative::TwoSided, false); });
  j["mann_whitney_49x49_exact_s"] = t_exact;
  j["mann_whitney_49x49_normal_s"] = t_normal;
  j["mann_whitney_exact_cost_ratio"] = t_exact / std::max(t_normal, 1e-9);
  std::fprintf(
      stderr,
      "  sha256 %.0f MB/s (sha256sum %.0f MB/s, ratio %.2f); analysis of %d synthetic ratings %.3f s\n",
      double(mb) / t_ours, double(mb) / t_coreutils, t_coreutils / t_ours, 4 * n, t_analyze);
  out["study"] = j;
}

const BenchRegistration reg{
    {"study", "SHA-256 vs sha256sum, ratings analysis, exact rank test", &run_study_bench}};

}  // namespace

}  // namespace upperface::cli
