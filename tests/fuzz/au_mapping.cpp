// Fuzz harness: AU-to-blendshape mapping JSON.
#include "fuzz.hpp"
#include "upperface/render/mapping.hpp"

UPPERFACE_FUZZER(au_mapping) {
  upperface::render::load_mapping(upperface::fuzz::write_input(data, size, "in.mapping.json"));
}
