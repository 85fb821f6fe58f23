// Fuzz harness: NumPy .npy matrices (precomputed per-word embeddings).
#include "fuzz.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

UPPERFACE_FUZZER(npy) { upperface::read_npy_matrix(upperface::fuzz::write_input(data, size, "in.npy")); }
