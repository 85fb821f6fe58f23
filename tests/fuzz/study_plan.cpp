// Fuzz harness: listening-study plans. The model and session files the seed names exist as
// stand-ins beside it, so that mutations get past the existence checks into the plan's structure.
#include "fuzz.hpp"
#include "upperface/study/study.hpp"

UPPERFACE_FUZZER(study_plan) {
  static const bool stand_ins = [] {
    for (const char* f : {"m.safetensors", "a.json", "b.json"})
      std::ofstream(upperface::fuzz::scratch() / f) << "stand-in";
    return true;
  }();
  (void)stand_ins;
  upperface::study::load_plan(upperface::fuzz::write_input(data, size, "in.plan.json"));
}
