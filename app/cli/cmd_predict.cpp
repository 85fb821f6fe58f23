// `upperface predict`: speech + words -> the nine curves (OpenFace columns), recorded in a session.
#include <Eigen/Core>
#include <cmath>
#include <cstdio>
#include <memory>
#include <sstream>

#include "command.hpp"
#include "progress_line.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/bin_probabilities.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/text/ipu.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

namespace upperface::cli {

namespace {
namespace fs = std::filesystem;

std::unique_ptr<WordEmbeddings> open_embeddings(const Predictor& m, const Tier& words,
                                                const std::optional<std::string>& vectors,
                                                const std::optional<std::string>& table) {
  if (vectors) {
    long n = 0;
    for (const auto& w : words.items) n += !is_silence_label(w.label);
    return std::make_unique<PrecomputedEmbeddings>(*vectors, n);
  }
  if (m.config().text_embedding == "precomputed")
    throw UsageError(
        "the model expects per-word vectors (text_embedding \"precomputed\"): pass --vectors FILE.npy");
  const fs::path p = table ? fs::path(*table) : fs::path(UPPERFACE_ASSETS_DIR) / kBuiltinEmbeddingFile;
  return std::make_unique<EmbeddingTable>(EmbeddingTable::load(p));
}

RotationCentre parse_centre(const std::string& s) {
  RotationCentre c;
  std::stringstream ss(s);
  std::string part;
  int i = 0;
  while (std::getline(ss, part, ',')) {
    if (i >= 3) throw UsageError("--centre takes three numbers RX,RY,RZ (radians)");
    try {
      size_t used = 0;
      c.rad[size_t(i)] = std::stod(part, &used);
      if (used != part.size()) throw std::invalid_argument("trailing");
    } catch (const std::exception&) {
      throw UsageError("--centre: '" + part + "' is not a number");
    }
    ++i;
  }
  if (i != 3) throw UsageError("--centre takes three numbers RX,RY,RZ (radians)");
  return c;
}

int run_predict(Args& args) {
  const std::string model_path = args.required({"--model", "-m"});
  auto audio_path = args.value({"--audio"});
  auto words_path = args.value({"--words"});
  auto tier = args.value({"--tier"});
  auto out_path = args.value({"-o", "--output"});
  auto pred_name = args.value({"--name"});
  auto vectors = args.value({"--vectors"});
  auto table = args.value({"--table"});
  auto centre = args.value({"--centre"});
  const auto drops = args.values({"--drop"});
  PredictOptions opt;
  auto& d = opt.utterance.decode;
  d.sample = args.flag({"--sample"});
  d.temperature = float(args.number({"--temperature"}, 1.0));
  d.top_p = float(args.number({"--top-p"}, 1.0));
  d.seed = uint64_t(args.integer({"--seed"}, 0));
  const long draws = args.integer({"--draws"}, 1);
  if (draws < 1 || draws > 1000) throw UsageError("--draws must be 1..1000");
  if (draws > 1 && !d.sample) throw UsageError("--draws needs --sample");
  opt.draws = int(draws);
  opt.utterance.expected = args.flag({"--expected"});
  if (opt.utterance.expected && (d.sample || draws > 1))
    throw UsageError("--expected takes neither --sample nor --draws (it is the mean of the distribution itself)");
  opt.f0_ref_hz = args.number({"--f0-ref"}, 0.0);
  if (!(opt.f0_ref_hz >= 0) || std::isinf(opt.f0_ref_hz))
    throw UsageError("--f0-ref must be a positive number of Hz (the speaker's F0 reference)");
  opt.utterance.threads = int(args.integer({"--threads"}, 2));
  opt.utterance.rest_ramp_s = args.number({"--rest-ramp"}, 0.5);
  const auto pos = args.positionals(0, 1);
  if (opt.utterance.threads < 1 || opt.utterance.threads > 256) throw UsageError("--threads must be 1..256");
  if (d.sample && !(d.temperature > 0)) throw UsageError("--temperature must be > 0");
  if (d.sample && !(d.top_p > 0 && d.top_p <= 1)) throw UsageError("--top-p must be in (0, 1]");
  if (!(opt.utterance.rest_ramp_s >= 0)) throw UsageError("--rest-ramp must be >= 0 seconds");
  if (centre) opt.utterance.centre = parse_centre(*centre);
  for (const auto& dr : drops) {
    if (dr == "speech")
      opt.drop_speech = true;
    else if (dr == "text")
      opt.drop_text = true;
    else
      throw UsageError("--drop takes speech or text, got '" + dr + "'");
  }

  std::optional<fs::path> session_path;
  Session session;
  if (!pos.empty()) {
    if (audio_path || words_path || tier) throw UsageError("give either SESSION.json or --audio and --words");
    session_path = pos[0];
    session = load_session(*session_path);
    audio_path = session.audio.string();
    words_path = session.words.path.string();
    tier = session.words.tier;
  } else {
    if (!audio_path || !words_path)
      throw UsageError("need SESSION.json, or --audio A.wav --words W.TextGrid");
    if (!out_path) throw UsageError("without a session, -o PRED.csv is required");
  }
  const std::string name =
      pred_name.value_or(opt.utterance.expected ? "expected" : d.sample ? "sampled" : "greedy");
  if (session_path && !out_path)
    out_path = (session_path->parent_path() / (session_path->stem().string() + "." + name + ".csv")).string();

  Eigen::setNbThreads(1);                               // parallel over IPUs, never inside one
  const Predictor model = Predictor::load(model_path);  // the transformer or the LSTM baseline
  const Audio audio = read_audio(*audio_path);
  const Tier words = read_words(*words_path, tier.value_or("words"));
  const auto emb = open_embeddings(model, words, vectors, table);
  install_stop_handler();
  ProgressLine line("predict");
  BinProbabilities probs;
  F0Reference f0_ref;
  Curves c = predict_curves(model, audio, words, *emb, opt, line.sink(), &probs, &f0_ref);
  c.source = "model:" + fs::path(model_path).filename().string();
  c.synthetic = false;
  write_curves_csv(c, *out_path);
  write_bin_probabilities(probs, bin_probabilities_path(*out_path));
  std::fprintf(stderr, "%s: %ld frames at %g fps (%.2f s)\n", out_path->c_str(), c.frames(), c.fps,
               c.duration_s());
  if (f0_ref.relative)
    std::fprintf(stderr, "F0 relative to %.1f Hz (%s)\n", f0_ref.hz, f0_reference_label(f0_ref).c_str());

  if (session_path) {
    SessionPrediction p;
    p.name = name;
    p.path = fs::absolute(*out_path);
    p.model = model_path;
    p.decoding = d.sample ? nlohmann::json{{"mode", "sample"},
                                           {"temperature", d.temperature},
                                           {"top_p", d.top_p},
                                           {"seed", d.seed}}
                          : nlohmann::json{{"mode", "greedy"}};
    if (opt.draws > 1) p.decoding["mode"] = "sampled-mean", p.decoding["draws"] = opt.draws;
    if (opt.utterance.expected) p.decoding = {{"mode", "expected"}};
    p.decoding["embeddings"] = emb->name();
    record_f0_reference(p.decoding, f0_ref);
    if (opt.drop_speech || opt.drop_text) {
      p.decoding["dropped"] = nlohmann::json::array();
      if (opt.drop_speech) p.decoding["dropped"].push_back("speech");
      if (opt.drop_text) p.decoding["dropped"].push_back("text");
    }
    p.created = now_utc_iso8601();
    bool replaced = false;
    for (auto& q : session.predictions)
      if (q.name == p.name) {
        q = p;
        replaced = true;
      }
    if (!replaced) session.predictions.push_back(p);
    save_session(session, *session_path);
    std::fprintf(stderr, "%s prediction '%s' in %s\n", replaced ? "replaced" : "added", name.c_str(),
                 session_path->c_str());
  }
  return 0;
}

const Registration reg{
    {"predict", "predict the nine curves from speech and words with a model; record them in a session",
     "usage: upperface predict SESSION.json --model M.safetensors [--name NAME] [-o PRED.csv] [options]\n"
     "       upperface predict --audio A.wav --words W.TextGrid [--tier words] --model M.safetensors -o "
     "PRED.csv\n"
     "  M is a transformer (upperface-transformer) or an LSTM baseline (upperface-lstm) checkpoint.\n"
     "  Tracks F0, cuts the words into IPUs (silences > 0.2 s), embeds the words, decodes every IPU\n"
     "  (transformer: KV-cached; LSTM: argmax or a sample of its per-frame logits; IPUs in parallel)\n"
     "  and writes AU01..AU07 and pose_Rx..Rz at the model's fps in\n"
     "  OpenFace's columns. Between IPUs the face eases to rest (AU 0, rotation = centre) and back.\n"
     "  With a session, the CSV (default SESSION.NAME.csv beside it) is recorded as prediction NAME\n"
     "  (default 'greedy', 'sampled' or 'expected'), replacing one of the same name.\n"
     "  --vectors F.npy      per-word vectors (one row per word of the tier; models trained on "
     "'precomputed')\n"
     "  --table T.ufemb      word-embedding table (default: the built-in assets/"
     "wink-glove-100d-50k.ufemb)\n"
     "  --sample             top-p sampling instead of greedy; --temperature T (1), --top-p P (1), --seed N "
     "(0)\n"
     "  --draws N            with --sample: the mean curve of N draws (seeds S..S+N-1; default 1)\n"
     "  --expected           the curves are the expectation of the model's distribution over bins at\n"
     "                       every frame (the greedy tokens are what an autoregressive model feeds back)\n"
     "  --centre RX,RY,RZ    rotation centre added back, radians (default 0,0,0)\n"
     "  --drop speech|text   zero the F0 values (speech) or the word embeddings (text), as training's\n"
     "                       --ablate does; repeatable\n"
     "  --f0-ref HZ          models with the f0_relative extension: the speaker's F0 reference (e.g. the\n"
     "                       corpus manifest's value for that speaker); default the recording's own\n"
     "                       median voiced F0 (150 Hz when nothing is voiced). The session records the\n"
     "                       reference used (decoding.f0_ref_hz, decoding.f0_ref)\n"
     "  The model's probability over bins per channel and frame goes beside the CSV as\n"
     "  PRED.probs.safetensors (the viewer's heat strip).\n"
     "  --rest-ramp S        longest ease to/from rest between IPUs, seconds (default 0.5)\n"
     "  --threads N          decoding threads (default 2)\n",
     &run_predict}};
}  // namespace

}  // namespace upperface::cli
