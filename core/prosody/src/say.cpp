// The `say` pipeline: synthesis, F0, synthetic ground truth, and the files of a session.
#include "upperface/prosody/say.hpp"

#include <algorithm>

#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"

namespace upperface {

Utterance synthesize_utterance(std::string_view text, const SayOptions& options, const Progress& progress) {
  Utterance u;
  const SpeakerStyle speaker = make_speaker(options.style, options.speaker_seed);  // checks the style first
  u.speech = synthesize(text, options.voice, options.synth);
  progress(1, 3, "F0");
  u.f0 = track_f0(u.speech.audio);
  progress(2, 3, "synthetic ground truth");
  ProsodyGenOptions g;
  g.duration_s = u.speech.audio.duration_s();
  u.truth = generate_visual_prosody(u.speech.words, u.f0, speaker, options.seed, g);
  progress(3, 3, "done");
  return u;
}

SayResult say_to_folder(std::string_view text, const std::filesystem::path& dir, const SayOptions& options,
                        const Progress& progress) {
  SayResult r;
  std::error_code ec;  // the folder first: fail before the work
  std::filesystem::create_directories(dir, ec);
  if (ec || !std::filesystem::is_directory(dir)) throw FileError(dir, "cannot create the output folder");
  r.dir = std::filesystem::absolute(dir);
  r.utterance = synthesize_utterance(text, options, progress);
  const auto& sp = r.utterance.speech;

  write_wav(r.dir / "speech.wav", sp.audio);
  TextGrid tg;
  tg.xmin = 0;
  tg.xmax = sp.audio.duration_s();
  tg.tiers.push_back(Tier{"words", false, sp.words});
  write_textgrid(tg, r.dir / "words.TextGrid");
  write_curves_csv(r.utterance.truth.curves, r.dir / "ground_truth_synthetic.csv");

  Session& s = r.session;
  std::string name(text.substr(0, 60));
  s.name = name + (text.size() > 60 ? "..." : "");
  s.audio = r.dir / "speech.wav";
  s.words.path = r.dir / "words.TextGrid";
  s.words.tier = "words";
  SessionGroundTruth gt;
  gt.path = r.dir / "ground_truth_synthetic.csv";
  gt.synthetic = true;
  gt.extra = {{"generator", kProsodyGeneratorName},
              {"style", options.style},
              {"speaker_seed", options.speaker_seed},
              {"seed", options.seed}};
  s.ground_truth = gt;
  s.extra = {{"text", std::string(text)},
             {"voice", options.voice.spec()},
             {"voice_pitch", options.voice.pitch},
             {"voice_rate", options.voice.rate},
             {"synthesizer", "espeak-ng"}};
  r.session_path = r.dir / "session.json";
  save_session(s, r.session_path);
  return r;
}

void attach_prediction(SayResult& r, const std::string& name, const Curves& curves, const std::string& model,
                       const nlohmann::json& decoding) {
  if (name.empty() || name.find_first_of("/\\") != std::string::npos)
    throw Error("prediction name '" + name + "' must be non-empty and contain no slash");
  const auto path = r.dir / ("prediction_" + name + ".csv");
  write_curves_csv(curves, path);
  auto& preds = r.session.predictions;
  preds.erase(
      std::remove_if(preds.begin(), preds.end(), [&](const SessionPrediction& p) { return p.name == name; }),
      preds.end());
  SessionPrediction p;
  p.name = name;
  p.path = path;
  p.model = model;
  p.decoding = decoding;
  p.created = now_utc_iso8601();
  preds.push_back(p);
  save_session(r.session, r.session_path);
}

}  // namespace upperface
