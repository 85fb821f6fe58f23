// One harness per parser: UPPERFACE_FUZZER(name) { ... } defines the body that gets the bytes.
// Built with -DUPPERFACE_LIBFUZZER (clang, -fsanitize=fuzzer) it is LLVMFuzzerTestOneInput; in the
// ordinary build it registers itself with the replay program, which runs the seed and regression
// corpora (tests/fuzz/corpus/<name>, tests/fuzz/regressions/<name>).
//
// A harness accepts only the project's own errors (upperface::Error and its FileError, UsageError);
// any other exception escapes and aborts: libFuzzer reports it as a crash, the replay as a failure.
#pragma once
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <string_view>

#include "upperface/base/error.hpp"

namespace upperface::fuzz {

using Harness = int (*)(const uint8_t*, size_t);

inline std::map<std::string, Harness>& registry() {
  static std::map<std::string, Harness> r;
  return r;
}
inline bool register_harness(const char* name, Harness h) {
  registry()[name] = h;
  return true;
}

// A private scratch folder for this process (tmpfs when there is one), removed when it exits.
inline const std::filesystem::path& scratch() {
  // Never destroyed, so that the exit handler can still read it.
  static const std::filesystem::path* dir = [] {
    std::error_code ec;
    std::filesystem::path base = std::filesystem::is_directory("/dev/shm", ec)
                                     ? std::filesystem::path("/dev/shm")
                                     : std::filesystem::temp_directory_path();
    auto* d = new std::filesystem::path(base / ("upperface-fuzz-" + std::to_string(::getpid())));
    std::filesystem::create_directories(*d);
    return d;
  }();
  static const bool cleanup = [] {
    std::atexit([] {
      std::error_code ec;
      std::filesystem::remove_all(*dir, ec);
    });
    return true;
  }();
  (void)cleanup;
  return *dir;
}

// Writes the input to scratch()/name and returns that path.
inline std::filesystem::path write_input(const uint8_t* data, size_t size, const std::string& name) {
  const auto p = scratch() / name;
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(data), std::streamsize(size));
  return p;
}

// Runs `parse`; the project's own errors are the expected outcome of a bad input.
// UPPERFACE_FUZZ_VERBOSE=1 prints each refusal (to see how far the seeds get).
template <class F>
int expect_clean(F&& parse) {
  try {
    parse();
    if (std::getenv("UPPERFACE_FUZZ_VERBOSE")) std::fprintf(stderr, "  accepted\n");
  } catch (const upperface::Error& e) {
    if (std::getenv("UPPERFACE_FUZZ_VERBOSE")) std::fprintf(stderr, "  refused: %s\n", e.what());
  } catch (const upperface::UsageError& e) {
    if (std::getenv("UPPERFACE_FUZZ_VERBOSE")) std::fprintf(stderr, "  refused: %s\n", e.what());
  }
  return 0;
}

}  // namespace upperface::fuzz

#ifdef UPPERFACE_LIBFUZZER
#define UPPERFACE_FUZZ_ENTRY(NAME) \
  extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) { return fuzz_##NAME(data, size); }
#else
#define UPPERFACE_FUZZ_ENTRY(NAME)                              \
  [[maybe_unused]] static const bool fuzz_##NAME##_registered = \
      upperface::fuzz::register_harness(#NAME, fuzz_##NAME);
#endif

#define UPPERFACE_FUZZER(NAME)                                                     \
  static void fuzz_##NAME##_body(const uint8_t* data, size_t size);                \
  static int fuzz_##NAME(const uint8_t* data, size_t size) {                       \
    return upperface::fuzz::expect_clean([&] { fuzz_##NAME##_body(data, size); }); \
  }                                                                                \
  UPPERFACE_FUZZ_ENTRY(NAME)                                                       \
  static void fuzz_##NAME##_body(const uint8_t* data, size_t size)
