// The generator's ground truth for any recording, one draw or the mean of several (generator_truth.hpp).
#include "upperface/prosody/generator_truth.hpp"

#include <charconv>

#include "upperface/base/error.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/f0.hpp"

namespace upperface {

F0Track generator_f0(const Audio& audio) { return track_f0(audio); }

Curves generator_truth(const std::vector<Interval>& words, const F0Track& f0, double duration_s,
                       const GeneratorTruthOptions& opt) {
  if (opt.draws < 1 || opt.draws > 1000)
    throw Error("generator truth: draws must be 1..1000, not " + std::to_string(opt.draws));
  const SpeakerStyle speaker = make_speaker(opt.style, opt.speaker_seed);  // checks the style
  ProsodyGenOptions g;
  g.duration_s = duration_s;
  Curves out = generate_visual_prosody(words, f0, speaker, opt.seed, g).curves;
  if (opt.draws == 1) return out;
  for (int k = 1; k < opt.draws; ++k) {
    const Curves c = generate_visual_prosody(words, f0, speaker, opt.seed + uint64_t(k), g).curves;
    if (c.frames() != out.frames()) throw Error("generator truth: draws of different lengths");
    out.values += c.values;
  }
  out.values /= float(opt.draws);
  out.source = std::string("synthetic:") + kProsodyGeneratorName + " style=" + opt.style +
               " speaker=" + std::to_string(opt.speaker_seed) + " seeds=" + std::to_string(opt.seed) + ".." +
               std::to_string(opt.seed + uint64_t(opt.draws) - 1) + " mean of " + std::to_string(opt.draws) +
               " draws";
  return out;
}

Curves generator_truth(const Audio& audio, const std::vector<Interval>& words,
                       const GeneratorTruthOptions& opt) {
  make_speaker(opt.style, opt.speaker_seed);  // an unknown style fails before the F0 work
  return generator_truth(words, generator_f0(audio), audio.duration_s(), opt);
}

std::optional<GeneratorTruthOptions> parse_generator_source(std::string_view s) {
  const std::string head = std::string("synthetic:") + kProsodyGeneratorName + " ";
  if (s.substr(0, head.size()) != head) return std::nullopt;
  s.remove_prefix(head.size());
  GeneratorTruthOptions o;
  bool style = false, speaker = false, seed = false;
  auto number = [](std::string_view v, uint64_t* out) {
    const auto r = std::from_chars(v.data(), v.data() + v.size(), *out);
    return r.ec == std::errc() && r.ptr == v.data() + v.size() && !v.empty();
  };
  while (!s.empty()) {
    const size_t sp = s.find(' ');
    const std::string_view field = s.substr(0, sp);
    s = sp == std::string_view::npos ? std::string_view() : s.substr(sp + 1);
    const size_t eq = field.find('=');
    if (eq == std::string_view::npos) return std::nullopt;
    const std::string_view k = field.substr(0, eq), v = field.substr(eq + 1);
    if (k == "style" && !v.empty())
      o.style = std::string(v), style = true;
    else if (k == "speaker")
      speaker = number(v, &o.speaker_seed);
    else if (k == "seed")
      seed = number(v, &o.seed);
    else
      return std::nullopt;  // "seeds=" (a mean of draws) or anything unknown
  }
  if (!(style && speaker && seed)) return std::nullopt;
  return o;
}

}  // namespace upperface
