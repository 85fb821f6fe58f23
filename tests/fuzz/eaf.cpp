// Fuzz harness: ELAN .eaf annotation files, parsed in memory.
#include "fuzz.hpp"
#include "upperface/formats/eaf.hpp"

UPPERFACE_FUZZER(eaf) {
  (void)upperface::parse_eaf(std::string_view(reinterpret_cast<const char*>(data), size), "in.eaf");
}
