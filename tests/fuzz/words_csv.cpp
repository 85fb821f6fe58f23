// Fuzz harness: word-timing CSVs.
#include "fuzz.hpp"
#include "upperface/formats/textgrid.hpp"

UPPERFACE_FUZZER(words_csv) {
  upperface::read_words_csv(upperface::fuzz::write_input(data, size, "in.words.csv"));
}
