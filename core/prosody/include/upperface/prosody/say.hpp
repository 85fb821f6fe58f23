// Text to a viewable session: espeak-ng speech, its word tier, F0 and the synthetic ground truth.
//
//   upperface::SayOptions opt;                      // voice en-us, speaker "neutral" #1, seed 1
//   auto r = upperface::say_to_folder("Hello there.", "out/hello", opt);
//   // out/hello/{speech.wav, words.TextGrid, ground_truth_synthetic.csv, session.json}
//   upperface::attach_prediction(r, "default", predicted_curves, "assets/default.safetensors");
//
// The same pieces without files (for building a corpus): synthesize_utterance().
#pragma once
#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "upperface/base/progress.hpp"
#include "upperface/base/types.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/synth.hpp"

namespace upperface {

struct SayOptions {
  Voice voice;
  std::string style = "neutral";  // speaker style of the synthetic ground truth (prosody_gen.hpp)
  uint64_t speaker_seed = 1;
  uint64_t seed = 1;
  SynthOptions synth;
};

struct Utterance {
  Speech speech;     // audio (22050 Hz) and words
  F0Track f0;        // track_f0 of the audio, 5 ms hop
  ProsodyGen truth;  // synthetic ground truth, 24 fps, lasting as long as the audio
};

// Synthesises `text`, tracks its F0 and generates the synthetic ground truth. Deterministic.
Utterance synthesize_utterance(std::string_view text, const SayOptions& options,
                               const Progress& progress = {});

struct SayResult {
  Utterance utterance;
  std::filesystem::path dir, session_path;
  Session session;  // as saved (paths absolute)
};

// Writes speech.wav, words.TextGrid (tier "words"), ground_truth_synthetic.csv and session.json
// into `dir` (created if needed; files are replaced atomically). Throws Error / FileError.
SayResult say_to_folder(std::string_view text, const std::filesystem::path& dir, const SayOptions& options,
                        const Progress& progress = {});

// Adds model output to a say session: writes prediction_<name>.csv beside it and saves the
// session with the new entry (replacing one of the same name).
void attach_prediction(SayResult& result, const std::string& name, const Curves& curves,
                       const std::string& model, const nlohmann::json& decoding = nlohmann::json::object());

}  // namespace upperface
