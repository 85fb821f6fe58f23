// Fuzz harness: OpenFace CSVs into resampled ground-truth curves.
#include "upperface/formats/openface.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(openface) {
  upperface::read_openface(upperface::fuzz::write_input(data, size, "in.openface.csv"));
}
