// The options of a prediction and its first step, speech + words to the model's inputs per IPU (F0,
// IPU segmentation, word embeddings). The prediction itself goes through Predictor (predictor.hpp):
//
//   auto p = upperface::Predictor::load("m.safetensors");
//   auto emb = upperface::EmbeddingTable::load("assets/wink-glove-100d-50k.ufemb");
//   upperface::Curves c = upperface::predict_curves(p, upperface::read_audio("a.wav"),
//                                                   upperface::read_words("a.TextGrid"), emb, {});
#pragma once
#include <functional>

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
};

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
// f0_hop_s, interpolated and normalised with the config's bounds; per word the F0 frames from its
// start (at most f0_frames_per_word, at least one); embeddings from `emb` (not checked against the
// checkpoint here: predict_curves checks them); word_pos = (word start - IPU start) * fps.
std::vector<PlacedIpu> prepare_ipus(const ModelConfig& cfg, const Audio& audio, const Tier& words,
                                    const WordEmbeddings& emb, const PredictOptions& opt,
                                    const Progress& progress = {});

}  // namespace upperface
