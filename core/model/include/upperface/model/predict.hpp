// The options of a prediction and its first step, speech + words to the model's inputs per IPU (F0,
// IPU segmentation, word embeddings). The prediction itself goes through Predictor (predictor.hpp):
//
//   auto p = upperface::Predictor::load("m.safetensors");
//   auto emb = upperface::EmbeddingTable::load("assets/wink-glove-100d-50k.ufemb");
//   upperface::Curves c = upperface::predict_curves(p, upperface::read_audio("a.wav"),
//                                                   upperface::read_words("a.TextGrid"), emb, {});
#pragma once
#include <functional>
#include <string>

#include "upperface/base/progress.hpp"
#include "upperface/base/types.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/utterance.hpp"
#include "upperface/text/embeddings.hpp"

namespace upperface {

struct PredictOptions {
  UtteranceOptions utterance;  // decoding, threads, rotation centre, rest ramps
  double min_pause_s = 0.2;    // IPU threshold (MODEL.md)
  // Inputs dropped as `--ablate` defines them: speech = the F0 values zeroed (masks kept), text = the
  // word embeddings zeroed. What the model does without one modality, on the same checkpoint.
  bool drop_speech = false, drop_text = false;
  // Sampling only: the curves are the mean of `draws` decodes with seeds seed, seed+1, ... (a
  // Monte-Carlo estimate of the model's expected curve given the speech; deterministic).
  int draws = 1;
  // f0_relative models only: the speaker's F0 reference in Hz (`--f0-ref`); 0: the recording's own
  // median voiced F0 (150 Hz when no frame is voiced). Ignored by a model reading absolute F0.
  double f0_ref_hz = 0.0;
};

// The F0 reference an utterance's inputs were computed with (what a session records).
struct F0Reference {
  bool relative = false;  // false: the model reads absolute F0 and no reference applies
  double hz = 0.0;
  std::string source;  // "given" (PredictOptions::f0_ref_hz), "recording" (median voiced F0),
                       // "fallback" (no voiced frame: kF0RefFallbackHz)
};

// The reference an f0_relative model reads a recording with: opt.f0_ref_hz when set, else the
// track's median voiced F0, else 150 Hz. Throws Error on a given reference that is not positive.
F0Reference choose_f0_reference(const ModelConfig& cfg, const F0Track& track, const PredictOptions& opt);
// What a prediction's metadata (a session's `decoding`) records: "f0_ref_hz" and "f0_ref" (the
// source); nothing for a model reading absolute F0.
void record_f0_reference(nlohmann::json& decoding, const F0Reference& ref);
// The source in words ("given", "the recording's median voiced F0", "no voiced frame: 150 Hz").
std::string f0_reference_label(const F0Reference& ref);

// What `say` and `demo` predict with: the mean of 8 draws at temperature 1 (seed 0). Why not greedy:
// an autoregressive model over 64 bins at 24 fps puts most of its mass on "stay on the previous bin"
// and spreads the rest (a brow raise starting now, of any height) over many bins, so the argmax never
// leaves the first bin it picks even where the model expects a raise; one draw moves, but where and how
// high is a coin flip; the mean of several draws follows what the model expects (docs/results/
// transformer-ar.md).
PredictOptions demo_predict_options();

// opt.draws decodes of one utterance, averaged (one when draws is 1): `decode` runs one with the given
// options (seed, seed+1, ...); only the first gets `probs`. predict_curves goes through it.
Curves mean_of_draws(const PredictOptions& opt, BinProbabilities* probs,
                     const std::function<Curves(const UtteranceOptions&, BinProbabilities*)>& decode);

// The model's inputs for every IPU of an utterance, placed on its frame axis at the model's fps,
// from a checkpoint's data keys alone (any architecture, Predictor::config()): F0 tracked at
// f0_hop_s, interpolated and normalised with the config's bounds (relative to choose_f0_reference's
// reference with the f0_relative extension); per word the F0 frames from its start (at most
// f0_frames_per_word, at least one); embeddings from `emb` (not checked against the checkpoint
// here: predict_curves checks them); word_pos = (word start - IPU start) * fps. f0_ref (optional):
// the reference used.
std::vector<PlacedIpu> prepare_ipus(const ModelConfig& cfg, const Audio& audio, const Tier& words,
                                    const WordEmbeddings& emb, const PredictOptions& opt,
                                    const Progress& progress = {}, F0Reference* f0_ref = nullptr);

}  // namespace upperface
