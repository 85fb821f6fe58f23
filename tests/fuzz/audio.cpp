// Fuzz harness: audio files through libsndfile (read_audio).
#include "upperface/speech/audio.hpp"

#include "fuzz.hpp"

UPPERFACE_FUZZER(audio) { upperface::read_audio(upperface::fuzz::write_input(data, size, "in.wav")); }
