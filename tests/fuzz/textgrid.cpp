// Fuzz harness: Praat TextGrids (long and short text forms).
#include "upperface/formats/textgrid.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(textgrid) {
  upperface::read_textgrid(upperface::fuzz::write_input(data, size, "in.TextGrid"));
}
