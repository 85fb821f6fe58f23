// Fuzz harness: a corpus folder's manifest.json (the recordings it names need not exist).
#include "fuzz.hpp"
#include "upperface/train/corpus.hpp"

UPPERFACE_FUZZER(corpus_manifest) {
  const auto dir = upperface::fuzz::scratch() / "corpus";
  std::filesystem::create_directories(dir);
  std::ofstream(dir / "manifest.json", std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(data), std::streamsize(size));
  (void)upperface::train::Corpus::open(dir);
}
