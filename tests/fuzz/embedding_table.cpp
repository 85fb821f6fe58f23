// Fuzz harness: the word-embedding table (.ufemb). The harness rewrites the header's checksum to
// match the body, so that mutations reach the rows and the word block instead of stopping there.
#include "upperface/text/embedding_table.hpp"

#include <vector>

#include "fuzz.hpp"

UPPERFACE_FUZZER(embedding_table) {
  std::vector<uint8_t> in(data, data + size);
  if (in.size() >= 64) {
    const uint64_t h = upperface::fnv1a64(in.data() + 64, in.size() - 64);
    for (int i = 0; i < 8; ++i) in[size_t(24 + i)] = uint8_t(h >> (8 * i));
  }
  const auto t =
      upperface::EmbeddingTable::load(upperface::fuzz::write_input(in.data(), in.size(), "in.ufemb"));
  (void)t.dim();
}
