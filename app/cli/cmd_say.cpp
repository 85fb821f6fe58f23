// `upperface say "TEXT" -o DIR`: speech, words, synthetic ground truth and a session from text.
#include <Eigen/Core>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <optional>

#include "command.hpp"
#include "progress_line.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/prosody/say.hpp"
#include "upperface/text/embedding_table.hpp"

namespace upperface::cli {
namespace {

const char* kUsage =
    "usage: upperface say \"TEXT\" -o DIR [--voice V] [--pitch P] [--rate R] [--range G]\n"
    "                     [--style S] [--speaker N] [--seed N] [--model M|default|baseline|none]\n"
    "                     [--expected | --greedy | --draws N [--temperature T]] [--list-voices]\n"
    "  Speaks TEXT with espeak-ng and writes into DIR:\n"
    "    speech.wav                  22050 Hz mono, 16-bit\n"
    "    words.TextGrid              tier \"words\": espeak-ng's word timings, pauses as empty intervals\n"
    "    ground_truth_synthetic.csv  SYNTHETIC curves from the rule-based generator (24 fps)\n"
    "    prediction_NAME.csv         the model's prediction (NAME: the checkpoint's file stem)\n"
    "    session.json                opens in upperface-view and `upperface render`\n"
    "  --voice V      LANG[+VARIANT]: en-us (default), en-gb, en-sc (Scottish), en-gb-x-rp, en-029,\n"
    "                 en-us-nyc, ...; variants m1..m8, f1..f5, klatt, ... (e.g. en-gb+f2)\n"
    "  --pitch P      base pitch 0..100 (default 50)     --range G  pitch range 0..100 (default 50)\n"
    "  --rate R       words per minute 80..450 (default 175)\n"
    "  --style S      speaker style of the synthetic ground truth: neutral (default), expressive,\n"
    "                 reserved, nodder, frowner\n"
    "  --speaker N    speaker seed (default 1): each (style, N) is its own speaker\n"
    "  --seed N       seed of the gestures' randomness (default 1); the same seed gives the same curves\n"
    "  --model M      the checkpoint that predicts (transformer or LSTM baseline): a file, 'default'\n"
    "                 (assets/model.safetensors), 'baseline' (assets/baseline-lstm.safetensors) or\n"
    "                 'none'. Without --model: the default model, else the baseline, else none.\n"
    "  The decoding defaults to the model's own: the expectation of its distribution at every frame\n"
    "  for a model that scores every frame at once (frame_decoder, the LSTM baseline), the mean of 8\n"
    "  sampled decodes for the paper's autoregressive transformer (docs/model.md, \"Decoding\").\n"
    "  --expected     the expectation of the model's distribution over bins at every frame\n"
    "  --draws N      the mean of N sampled decodes (seeds 0..N-1) at --temperature T (default 1)\n"
    "  --greedy       greedy decoding (argmax per frame)\n"
    "  --f0-ref HZ    models with the f0_relative extension: the speaker's F0 reference; default the\n"
    "                 utterance's own median voiced F0 (recorded in session.json as f0_ref_hz)\n"
    "  --list-voices  print the English voices and the variants, then exit\n";

namespace fs = std::filesystem;

// The checkpoint `say` predicts with, or empty for none (see --model).
fs::path choose_model(const std::optional<std::string>& arg) {
  const fs::path assets = UPPERFACE_ASSETS_DIR;
  const fs::path def = assets / "model.safetensors", base = assets / "baseline-lstm.safetensors";
  if (!arg) return fs::exists(def) ? def : fs::exists(base) ? base : fs::path();
  if (*arg == "none") return {};
  const fs::path p = *arg == "default" ? def : *arg == "baseline" ? base : fs::path(*arg);
  if (!fs::exists(p)) throw FileError(p, "no such checkpoint (--model)");
  return p;
}

uint64_t seed_arg(Args& args, std::initializer_list<std::string_view> names, long fallback) {
  long v = args.integer(names, fallback);
  if (v < 0) throw UsageError("seeds must be non-negative");
  return uint64_t(v);
}

int run(Args& args) {
  if (args.flag({"--list-voices"})) {
    args.positionals(0, 0);
    std::printf("languages:");
    for (const auto& l : synth_languages()) std::printf(" %s", l.c_str());
    std::printf(" en-sc\nvariants:");
    for (const auto& v : synth_variants()) std::printf(" %s", v.c_str());
    std::printf("\n");
    return 0;
  }
  const std::string out = args.required({"-o", "--output"});
  SayOptions opt;
  const std::string voice = args.value_or({"--voice"}, "en-us");
  const long pitch = args.integer({"--pitch"}, 50), rate = args.integer({"--rate"}, 175),
             range = args.integer({"--range"}, 50);
  opt.style = args.value_or({"--style"}, "neutral");
  opt.speaker_seed = seed_arg(args, {"--speaker"}, 1);
  opt.seed = seed_arg(args, {"--seed"}, 1);
  const auto model_arg = args.value({"--model", "-m"});
  // The decoding: the model's own default (demo_predict_options(Predictor)) unless one is asked for.
  const bool greedy = args.flag({"--greedy"}), expected = args.flag({"--expected"});
  constexpr long kUnset = std::numeric_limits<long>::min();
  const long draws_v = args.integer({"--draws"}, kUnset);
  const double temp_v = args.number({"--temperature"}, std::numeric_limits<double>::quiet_NaN());
  const bool draws_arg = draws_v != kUnset, temp_arg = !std::isnan(temp_v);
  if (greedy + expected > 1) throw UsageError("--greedy and --expected exclude each other");
  if ((greedy || expected) && (draws_arg || temp_arg))
    throw UsageError(std::string(greedy ? "--greedy" : "--expected") + " takes neither --draws nor --temperature");
  const long draws = draws_arg ? draws_v : 8;
  const float temperature = temp_arg ? float(temp_v) : 1.0f;
  if (draws < 1 || draws > 1000) throw UsageError("--draws must be 1..1000");
  if (!(temperature > 0) || temperature > 100) throw UsageError("--temperature must be in (0, 100]");
  const double f0_ref_hz = args.number({"--f0-ref"}, 0.0);
  if (!(f0_ref_hz >= 0) || std::isinf(f0_ref_hz))
    throw UsageError("--f0-ref must be a positive number of Hz (the speaker's F0 reference)");
  auto text = args.positionals(1, 1);
  if (pitch < 0 || pitch > 100) throw UsageError("--pitch must be 0..100");
  if (range < 0 || range > 100) throw UsageError("--range must be 0..100");
  if (rate < 80 || rate > 450) throw UsageError("--rate must be 80..450");
  try {
    opt.voice = Voice::parse(voice);
    make_speaker(opt.style, opt.speaker_seed);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
  opt.voice.pitch = int(pitch);
  opt.voice.rate = int(rate);
  opt.voice.range = int(range);

  const fs::path model_path = choose_model(model_arg);
  // Loaded before anything is written: a broken checkpoint fails the command, not half of it.
  std::optional<Predictor> model;
  std::optional<EmbeddingTable> table;
  if (!model_path.empty()) {
    model.emplace(Predictor::load(model_path));
    table.emplace(load_builtin_embeddings(UPPERFACE_ASSETS_DIR));
    model->check_embeddings(*table, model_path.string());
  }
  PredictOptions popt = model ? demo_predict_options(*model) : PredictOptions{};
  if (greedy) {
    popt = PredictOptions{};
  } else if (expected) {
    popt = PredictOptions{};
    popt.utterance.expected = true;
  } else if (draws_arg || temp_arg) {
    popt = demo_predict_options();  // the mean of sampled draws
    popt.draws = int(draws);
    popt.utterance.decode.temperature = temperature;
  }
  popt.f0_ref_hz = f0_ref_hz;

  ProgressLine line("say");
  SayResult r = say_to_folder(text[0], out, opt, line.sink());
  if (model) {
    Eigen::setNbThreads(1);  // parallel over IPUs, never inside one
    const Tier words{"words", false, r.utterance.speech.words};
    F0Reference f0_ref;
    Curves c = predict_curves(*model, r.utterance.speech.audio, words, *table, popt, {}, nullptr, &f0_ref);
    c.source = "model:" + model_path.filename().string();
    c.synthetic = false;
    nlohmann::json meta = {{"mode", popt.utterance.expected           ? "expected"
                                    : popt.utterance.decode.sample ? "sampled-mean"
                                                                   : "greedy"},
                           {"arch", model->arch()},
                           {"embeddings", table->name()}};
    if (popt.utterance.decode.sample) {
      meta["draws"] = popt.draws;
      meta["temperature"] = popt.utterance.decode.temperature;
      meta["seed"] = popt.utterance.decode.seed;
    }
    record_f0_reference(meta, f0_ref);
    attach_prediction(r, model_path.stem().string(), c, model_path.string(), meta);
    std::printf("%s: prediction of %s (%s)\n", r.session.predictions.back().path.string().c_str(),
                model_path.string().c_str(), model->arch().c_str());
  } else {
    std::printf(
        "no model to predict with (--model, or assets/model.safetensors / "
        "assets/baseline-lstm.safetensors): ground truth only\n");
  }
  std::printf("%s: %zu words, %.2f s of speech (%s); ground truth is SYNTHETIC (%s, style %s)\n",
              r.session_path.string().c_str(), r.utterance.speech.words.size(),
              r.utterance.speech.audio.duration_s(), opt.voice.spec().c_str(), kProsodyGeneratorName,
              opt.style.c_str());
  return 0;
}

const Registration reg{
    {"say", "speak a sentence with espeak-ng into a session (audio, words, synthetic truth, prediction)",
     kUsage, &run}};

}  // namespace
}  // namespace upperface::cli
