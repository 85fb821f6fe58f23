// Benchmark registry for `upperface bench`: each capability adds its own measurements.
#pragma once
#include <nlohmann/json.hpp>
#include <string>

namespace upperface::cli {

struct BenchOptions {
  bool quick = false;    // fewer repetitions (for smoke tests)
  int threads = 2;
  std::string shared;    // path of ../shared (data for accuracy benchmarks), may not exist
};

// A benchmark adds keys to `out` (numbers, plus nested objects for tables) and may print a
// human-readable table to stderr. Baselines are measured in the same run, so ratios are reported.
struct Bench {
  const char* name;     // selectable with --only NAME
  const char* summary;
  void (*run)(const BenchOptions& opt, nlohmann::json& out);
};

struct BenchRegistration {
  explicit BenchRegistration(Bench b);
};

const std::vector<Bench>& benches();

}  // namespace upperface::cli
