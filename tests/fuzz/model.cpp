// Fuzz harness: checkpoints through Predictor::load (the transformer's Model::load and the LSTM's).
#include "fuzz.hpp"
#include "upperface/model/predictor.hpp"

UPPERFACE_FUZZER(model) {
  upperface::Predictor::load(upperface::fuzz::write_input(data, size, "in.safetensors"));
}
