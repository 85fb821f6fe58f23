// The ceiling reference: the generator's expectation re-created from a recording's sources (ceiling.hpp).
#include "upperface/eval/ceiling.hpp"

#include <algorithm>
#include <cmath>

#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/train/corpus_build.hpp"

namespace upperface::eval {

namespace fs = std::filesystem;

const GeneratorSource& GeneratorSources::at(const std::string& id) const {
  const auto it = recordings.find(id);
  if (it == recordings.end()) throw Error("ceiling: recording '" + id + "' is not in the sources list");
  return it->second;
}

GeneratorSources find_generator_sources(const train::Corpus& corpus) {
  GeneratorSources out;
  if (!corpus.synthetic()) {
    out.why_not =
        "the corpus's ground truth is measured, not made by the generator: there is no ceiling to re-draw";
    return out;
  }
  const fs::path list = corpus.dir() / "source" / "recordings.json";
  if (!fs::exists(list)) {
    out.why_not = "the corpus keeps no generator inputs (" + list.string() +
                  " is absent), so the generator cannot be re-run on its recordings";
    return out;
  }
  for (const auto& r : train::read_recordings_list(list)) {
    GeneratorSource s;
    s.audio = r.audio, s.words = r.words, s.truth = r.openface;
    out.recordings[r.id] = s;
  }
  for (const auto& rec : corpus.recordings())
    if (!out.recordings.count(rec.id)) {
      out.recordings.clear();
      out.why_not = "recording '" + rec.id + "' is not in " + list.string();
      return out;
    }
  out.available = true;
  return out;
}

namespace {

// Generator curves -> per IPU of `rec`, [T, C] normalised values, as the corpus reads its ground
// truth (read_openface: rotations centred by the recording's median) and cuts it into IPUs.
std::vector<std::vector<float>> to_ipu_values(const train::CorpusConfig& cfg, const train::RecordingFeatures& rec,
                                              const GeneratorSource& src, Curves c) {
  if (c.fps != cfg.fps)
    throw FileError(src.truth, "the generator runs at 24 fps; the corpus uses another rate");
  const auto centre = rotation_centres(c);
  for (int i = 0; i < 3; ++i) c.values.col(index(Channel::RX) + i).array() -= float(centre[size_t(i)]);
  const NormParams np{cfg.f0_min_hz, cfg.f0_max_hz, cfg.au_max, cfg.rot_range_rad};
  std::vector<std::vector<float>> out;
  for (const auto& f : rec.ipus) {
    const int T = f.num_frames();
    std::vector<float> v(size_t(T) * kNumChannels);
    for (int t = 0; t < T; ++t) {  // the frame mapping of extract_recording
      const long k =
          std::clamp<long>(std::lround((f.start_s + double(t) / cfg.fps) * cfg.fps), 0, c.frames() - 1);
      for (int ch = 0; ch < kNumChannels; ++ch)
        v[size_t(t) * kNumChannels + size_t(ch)] = float(normalise(channel_at(ch), c.values(k, ch), 0.0, np));
    }
    out.push_back(std::move(v));
  }
  return out;
}

GeneratorTruthOptions truth_generator(const GeneratorSource& src) {
  const Curves truth = read_curves_csv(src.truth);
  auto gen = parse_generator_source(truth.source);
  if (!gen)
    throw FileError(src.truth, "its source '" + truth.source + "' does not name the generator (" +
                                   kProsodyGeneratorName + ") with its style, speaker and seed");
  return *gen;
}

// What the generator reads of a recording, read and F0-tracked once for every reference made from it.
struct GeneratorInputs {
  GeneratorTruthOptions truth;  // the ground truth's speaker and seed
  std::vector<Interval> words;
  F0Track f0;
  double duration_s = 0;
};

// Runs f (F0 tracking or a generator call) with its errors named after the audio file.
template <class F>
auto on_audio(const GeneratorSource& src, F&& f) -> decltype(f()) {
  try {
    return f();
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(src.audio, e.what());
  }
}

GeneratorInputs read_inputs(const GeneratorSource& src) {
  GeneratorInputs in;
  in.truth = truth_generator(src);
  in.words = read_words(src.words, src.tier).items;
  const Audio audio = read_audio(src.audio);
  in.duration_s = audio.duration_s();
  in.f0 = on_audio(src, [&] { return generator_f0(audio); });
  return in;
}

Curves ceiling_curves(const GeneratorSource& src, const GeneratorInputs& in, int draws, uint64_t seed_offset) {
  GeneratorTruthOptions gen = in.truth;
  gen.seed += seed_offset;
  gen.draws = draws;
  return on_audio(src, [&] { return generator_truth(in.words, in.f0, in.duration_s, gen); });
}

// The mean of `draws` draws by population speakers; drop_speech: every F0 frame unvoiced, so that
// the generator's F0 rules find no peak and no register.
Curves population_curves(const GeneratorSource& src, const GeneratorInputs& in, const std::string& id, int draws,
                         bool drop_speech) {
  if (draws < 1 || draws > 1000) throw Error("population ceiling: draws must be 1..1000");
  F0Track none;
  if (drop_speech) {
    none = in.f0;
    std::fill(none.f0_hz.begin(), none.f0_hz.end(), 0.f);
    std::fill(none.voiced.begin(), none.voiced.end(), uint8_t(0));
  }
  const F0Track& f0 = drop_speech ? none : in.f0;
  Curves mean;
  for (int k = 0; k < draws; ++k) {
    Curves c = on_audio(src, [&] { return generator_truth(in.words, f0, in.duration_s, population_speaker(id, k)); });
    if (k == 0)
      mean = std::move(c);
    else
      mean.values += c.values;
  }
  mean.values /= float(draws);
  return mean;
}

}  // namespace

std::vector<std::vector<float>> ceiling_values(const train::CorpusConfig& cfg,
                                               const train::RecordingFeatures& rec,
                                               const GeneratorSource& src, int draws, uint64_t seed_offset) {
  return to_ipu_values(cfg, rec, src, ceiling_curves(src, read_inputs(src), draws, seed_offset));
}

GeneratorTruthOptions population_speaker(const std::string& recording_id, int k) {
  uint64_t h = 0xcbf29ce484222325ull;  // FNV-1a of the id: the draws depend on the recording alone
  for (unsigned char ch : recording_id) h = (h ^ ch) * 0x100000001b3ull;
  Rng r(h, 0x7c00, uint64_t(k));
  const auto styles = speaker_styles();
  GeneratorTruthOptions g;
  g.style = styles[size_t(r.below(styles.size()))];
  g.speaker_seed = 1000 + r.below(1000000000ull);
  g.seed = r.next();
  return g;
}

std::vector<std::vector<float>> population_ceiling_values(const train::CorpusConfig& cfg,
                                                          const train::RecordingFeatures& rec,
                                                          const GeneratorSource& src, int draws,
                                                          bool drop_speech) {
  if (draws < 1 || draws > 1000) throw Error("population ceiling: draws must be 1..1000");
  return to_ipu_values(cfg, rec, src, population_curves(src, read_inputs(src), rec.id, draws, drop_speech));
}

GeneratorReferences generator_references(const train::CorpusConfig& cfg, const train::RecordingFeatures& rec,
                                         const GeneratorSource& src, int draws) {
  if (draws < 1 || draws > 1000) throw Error("ceiling: draws must be 1..1000");
  const GeneratorInputs in = read_inputs(src);
  GeneratorReferences r;
  r.ceiling = to_ipu_values(cfg, rec, src, ceiling_curves(src, in, draws, 1));
  r.population = to_ipu_values(cfg, rec, src, population_curves(src, in, rec.id, draws, false));
  r.population_no_speech = to_ipu_values(cfg, rec, src, population_curves(src, in, rec.id, draws, true));
  return r;
}

}  // namespace upperface::eval
