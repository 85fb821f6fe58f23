// Fuzz harness: channel-curve CSVs.
#include "upperface/formats/curves.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(curves) {
  upperface::read_curves_csv(upperface::fuzz::write_input(data, size, "in.curves.csv"));
}
