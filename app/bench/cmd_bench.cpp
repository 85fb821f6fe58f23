// `upperface bench`: runs every registered benchmark and prints one JSON object.
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <thread>
#include <algorithm>

#include "bench.hpp"
#include "command.hpp"

namespace upperface::cli {

namespace {
std::vector<Bench>& bench_registry() {
  static std::vector<Bench> r;
  return r;
}

int run_bench(Args& args) {
  BenchOptions opt;
  opt.quick = args.flag({"--quick"});
  opt.threads = int(args.integer({"--threads"}, 2));
  opt.shared = args.value_or({"--shared"}, (std::filesystem::path(UPPERFACE_ASSETS_DIR) / "../../shared").string());
  const bool json = args.flag({"--json"});
  auto only = args.values({"--only"});
  args.positionals(0, 0);
  if (opt.threads < 1 || opt.threads > 256) throw UsageError("--threads must be 1..256");

  nlohmann::json out = nlohmann::json::object();
  out["machine"] = {{"hardware_concurrency", std::thread::hardware_concurrency()}};
  for (const auto& b : benches()) {
    if (!only.empty() && std::find(only.begin(), only.end(), b.name) == only.end()) continue;
    std::fprintf(stderr, "bench %s: %s\n", b.name, b.summary);
    b.run(opt, out);
  }
  if (json)
    std::cout << out.dump() << "\n";
  else
    std::cout << out.dump(2) << "\n";
  return 0;
}

const Registration reg{{"bench", "measure speed and accuracy; prints one JSON object",
                        "usage: upperface bench [--json] [--quick] [--only NAME]... [--threads N] [--shared DIR]\n"
                        "  Runs the registered benchmarks and prints one JSON object (--json: on one line).\n"
                        "  Speed figures come with a baseline measured in the same run.\n"
                        "  --only NAME   run only this benchmark (repeatable)\n"
                        "  --quick       fewer repetitions\n"
                        "  --threads N   threads where a benchmark is multi-threaded (default 2)\n"
                        "  --shared DIR  the shared data folder (default: ../shared beside the repository)\n",
                        &run_bench}};
}  // namespace

BenchRegistration::BenchRegistration(Bench b) { bench_registry().push_back(b); }
const std::vector<Bench>& benches() { return bench_registry(); }

}  // namespace upperface::cli
