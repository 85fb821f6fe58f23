// From audio and a word tier to model inputs per IPU; the mean of several draws.
#include "upperface/model/predict.hpp"

#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/text/ipu.hpp"

namespace upperface {

F0Reference choose_f0_reference(const ModelConfig& cfg, const F0Track& track, const PredictOptions& opt) {
  F0Reference r;
  if (!cfg.f0_relative()) return r;
  r.relative = true;
  if (opt.f0_ref_hz != 0.0) {
    if (!(opt.f0_ref_hz > 0.0) || std::isinf(opt.f0_ref_hz))
      throw Error("predict: the F0 reference must be a positive number of Hz, got " +
                  std::to_string(opt.f0_ref_hz));
    r.hz = opt.f0_ref_hz;
    r.source = "given";
    return r;
  }
  const std::vector<float> voiced = voiced_f0_hz(track);
  r.hz = f0_reference_hz(voiced);
  r.source = voiced.empty() ? "fallback" : "recording";
  return r;
}

void record_f0_reference(nlohmann::json& decoding, const F0Reference& ref) {
  if (!ref.relative) return;
  decoding["f0_ref_hz"] = ref.hz;
  decoding["f0_ref"] = ref.source;
}

std::string f0_reference_label(const F0Reference& ref) {
  if (!ref.relative) return "absolute F0";
  if (ref.source == "given") return "given";
  if (ref.source == "fallback") return "no voiced frame: " + std::to_string(int(kF0RefFallbackHz)) + " Hz";
  return "the recording's median voiced F0";
}

std::vector<PlacedIpu> prepare_ipus(const ModelConfig& cfg, const Audio& audio, const Tier& words,
                                    const WordEmbeddings& emb, const PredictOptions& opt,
                                    const Progress& progress, F0Reference* f0_ref) {
  if (audio.samples.empty() || audio.sample_rate <= 0) throw Error("predict: empty audio");
  F0Options fo;
  fo.hop_s = cfg.f0_hop_s;
  const F0Track track = track_f0(audio, fo, progress);
  const std::vector<float> hz = interpolate_f0(track, cfg.f0_min_hz, cfg.f0_max_hz);
  const F0Reference ref = choose_f0_reference(cfg, track, opt);
  if (f0_ref) *f0_ref = ref;
  NormParams np;
  np.f0_min_hz = cfg.f0_min_hz;
  np.f0_max_hz = cfg.f0_max_hz;
  np.f0_relative = ref.relative;
  if (ref.relative) np.f0_ref_hz = ref.hz;

  IpuOptions io;
  io.min_pause_s = opt.min_pause_s;
  io.fps = cfg.fps;
  io.max_frames = cfg.max_frames;
  io.max_words = cfg.max_words;
  const std::vector<Ipu> ipus = segment_ipus(words, io);

  std::vector<PlacedIpu> out;
  const int L = cfg.f0_frames_per_word;
  const long n_f0 = long(hz.size());
  long prev_end = 0;
  for (const Ipu& ipu : ipus) {
    const int W = int(ipu.words.size());
    PlacedIpu p;
    IpuInputs& in = p.inputs;
    in.f0 = nn::RowMat::Zero(W, L);
    in.f0_mask = nn::RowMat::Zero(W, L);
    in.word_pos.resize(W);
    in.word_mask = Eigen::VectorXf::Ones(W);
    for (int w = 0; w < W; ++w) {
      const Interval& word = ipu.words[size_t(w)];
      // F0 frame i is centred at i * hop: the word's frames start at the first centre >= its start.
      const long i0 =
          std::clamp<long>(long(std::ceil(word.start_s / cfg.f0_hop_s - 1e-9)), 0, std::max(0L, n_f0 - 1));
      const long want = std::max<long>(1, long(std::ceil(word.duration_s() / cfg.f0_hop_s - 1e-9)));
      const long n = std::clamp<long>(std::min<long>(want, n_f0 - i0), 1, L);
      for (long i = 0; i < n; ++i) {
        in.f0(w, i) = float(normalise_f0(hz[size_t(std::min(i0 + i, n_f0 - 1))], np));
        in.f0_mask(w, i) = 1.0f;
      }
      in.word_pos(w) = float((word.start_s - ipu.start_s) * cfg.fps);
    }
    const Eigen::MatrixXf text = emb.embed(word_refs(ipu, words));
    if (text.rows() != W || text.cols() != cfg.text_dim)
      throw Error("word embeddings \"" + emb.name() + "\" returned " + std::to_string(text.rows()) + "x" +
                  std::to_string(text.cols()) + " for " + std::to_string(W) + " words");
    in.text = text;  // column-major -> row-major
    if (opt.drop_speech) in.f0.setZero();
    if (opt.drop_text) in.text.setZero();
    in.frames = int(ipu_frames(ipu.duration_s(), cfg.fps));
    // Frame k is at k / fps; an IPU never starts before the previous one ends (rounding at splits).
    p.start_frame = std::max(prev_end, long(std::lround(ipu.start_s * cfg.fps)));
    prev_end = p.start_frame + in.frames;
    out.push_back(std::move(p));
  }
  return out;
}

Curves mean_of_draws(const PredictOptions& opt, BinProbabilities* probs,
                     const std::function<Curves(const UtteranceOptions&, BinProbabilities*)>& decode) {
  if (opt.draws < 1 || opt.draws > 1000) throw Error("predict: draws must be 1..1000");
  if (opt.draws > 1 && !opt.utterance.decode.sample) throw Error("predict: several draws need sampling");
  Curves out = decode(opt.utterance, probs);
  UtteranceOptions u = opt.utterance;
  for (int i = 1; i < opt.draws; ++i) {
    u.decode.seed = opt.utterance.decode.seed + uint64_t(i);
    out.values += decode(u, nullptr).values;
  }
  if (opt.draws > 1) out.values /= float(opt.draws);
  return out;
}

PredictOptions demo_predict_options() {
  PredictOptions o;
  o.utterance.decode.sample = true;
  o.utterance.decode.temperature = 1.0f;
  o.utterance.decode.seed = 0;
  o.draws = 8;
  return o;
}

}  // namespace upperface
