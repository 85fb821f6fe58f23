// Replays fuzz inputs through the harnesses in the ordinary build (no sanitizers, no libFuzzer):
//   upperface_fuzz_replay NAME DIR...   runs every file in each DIR through harness NAME.
// Exits 0 when each input ended in success or one of the project's own errors; an escaped
// exception aborts (nonzero), naming the input first. Address space is capped at 4 GiB, so an
// input that makes a parser allocate absurdly fails here too.
#include <sys/resource.h>

#include <algorithm>
#include <cstdio>
#include <vector>

#include "fuzz.hpp"

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: upperface_fuzz_replay NAME DIR...\n");
    return 2;
  }
  const auto& reg = upperface::fuzz::registry();
  const auto it = reg.find(argv[1]);
  if (it == reg.end()) {
    std::fprintf(stderr, "upperface_fuzz_replay: no harness '%s'\n", argv[1]);
    return 2;
  }
  rlimit lim{rlim_t(4) << 30, rlim_t(4) << 30};
  setrlimit(RLIMIT_AS, &lim);
  std::vector<std::filesystem::path> inputs;
  for (int a = 2; a < argc; ++a) {
    std::error_code ec;
    if (!std::filesystem::is_directory(argv[a], ec)) {
      std::fprintf(stderr, "upperface_fuzz_replay: %s is not a folder\n", argv[a]);
      return 2;
    }
    for (const auto& e : std::filesystem::directory_iterator(argv[a]))
      if (e.is_regular_file() && e.path().filename().string()[0] != '.') inputs.push_back(e.path());
  }
  if (inputs.empty()) {
    std::fprintf(stderr, "upperface_fuzz_replay: no inputs for '%s'\n", argv[1]);
    return 1;
  }
  std::sort(inputs.begin(), inputs.end());
  for (const auto& p : inputs) {
    std::ifstream f(p, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    std::fprintf(stderr, "%s\n", p.string().c_str());
    it->second(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size());
  }
  std::printf("%s: %zu inputs replayed clean\n", argv[1], inputs.size());
  std::filesystem::remove_all(upperface::fuzz::scratch());
  return 0;
}
