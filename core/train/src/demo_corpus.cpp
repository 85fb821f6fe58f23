// The demo corpus: espeak-ng speakers x ARCTIC prompts -> source files -> corpus (train/demo_corpus.hpp).
#include "upperface/train/demo_corpus.hpp"

#include <algorithm>
#include <atomic>
#include <mutex>
#include <optional>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/parallel.hpp"
#include "upperface/base/rng.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/prosody/say.hpp"
#include "upperface/speech/audio.hpp"

namespace upperface::train {

namespace fs = std::filesystem;

namespace {

struct SpeakerRow {
  const char* id;
  const char* voice;  // LANG+VARIANT
  int pitch, rate, range;
  const char* style;
};

// Languages and gender variants alternate, pitch (0..100) and rate (words per minute) differ, and
// the five gesture styles repeat with different speaker seeds, so no two speakers share a voice or
// a set of generator parameters. The last two of the first eight are the default SI test speakers.
constexpr SpeakerRow kSpeakers[kMaxDemoSpeakers] = {
    {"s01-us-m3", "en-us+m3", 45, 165, 55, "neutral"},
    {"s02-gb-f2", "en-gb+f2", 62, 175, 60, "expressive"},
    {"s03-sc-m1", "en-gb-scotland+m1", 40, 160, 45, "reserved"},
    {"s04-us-f4", "en-us+f4", 66, 185, 65, "nodder"},
    {"s05-rp-m5", "en-gb-x-rp+m5", 50, 170, 50, "frowner"},
    {"s06-029-f1", "en-029+f1", 58, 155, 70, "expressive"},
    {"s07-nyc-m7", "en-us-nyc+m7", 35, 190, 40, "neutral"},
    {"s08-gb-f5", "en-gb+f5", 70, 168, 55, "reserved"},
    {"s09-us-m2", "en-us+m2", 48, 180, 60, "nodder"},
    {"s10-rp-f3", "en-gb-x-rp+f3", 60, 162, 50, "frowner"},
    {"s11-sc-f1", "en-gb-scotland+f1", 64, 172, 58, "neutral"},
    {"s12-029-m4", "en-029+m4", 42, 178, 48, "expressive"},
};

nlohmann::json speaker_json(const DemoSpeaker& s, const DemoCorpusOptions& opt) {
  const SpeakerStyle p = make_speaker(s.style, s.speaker_seed);
  nlohmann::json rest = nlohmann::json::object();
  for (int c = 0; c < kNumChannels; ++c) rest[std::string(name(channel_at(c)))] = p.rest[c];
  const SynthOptions so;
  return {{"id", s.id},
          {"synthetic", true},
          {"synthesizer", "espeak-ng"},
          {"voice", s.voice.spec()},
          {"pitch", s.voice.pitch},
          {"rate", s.voice.rate},
          {"range", s.voice.range},
          {"lead_silence_s", so.lead_silence_s},
          {"tail_silence_s", so.tail_silence_s},
          {"generator", kProsodyGeneratorName},
          {"style", s.style},
          {"speaker_seed", s.speaker_seed},
          {"corpus_seed", opt.seed},
          // What make_speaker gives this (style, seed): the speaker's own amplitudes (raw units),
          // latencies and base rates.
          {"parameters",
           {{"brow_raise", p.brow_raise},
            {"outer_brow_ratio", p.outer_brow_ratio},
            {"brow_lead_s", p.brow_lead_s},
            {"brow_hold_s", p.brow_hold_s},
            {"brow_prob", p.brow_prob},
            {"spontaneous_brow_hz", p.spontaneous_brow_hz},
            {"frown", p.frown},
            {"lid_raise", p.lid_raise},
            {"emphasis_st", p.emphasis_st},
            {"cheek_raise", p.cheek_raise},
            {"lid_tighten", p.lid_tighten},
            {"nod_rad", p.nod_rad},
            {"nod_prob", p.nod_prob},
            {"drift_rad_per_st", p.drift_rad_per_st},
            {"shake_rad", p.shake_rad},
            {"shake_hz", p.shake_hz},
            {"tilt_rad", p.tilt_rad},
            {"tilt_right", p.tilt_right},
            {"au_noise", p.au_noise},
            {"rot_noise_rad", p.rot_noise_rad},
            {"rest", rest}}}};
}

struct Item {
  size_t speaker = 0, prompt = 0;
  std::string id;  // recording id: "<speaker>_<prompt>"
  fs::path base;   // source/<speaker>/<prompt> (add .wav, .TextGrid, .gt.csv)
  bool done = false;
};

fs::path with_ext(const fs::path& base, const char* ext) { return fs::path(base.string() + ext); }

// Written last (atomically), so its presence means the item is complete.
bool item_complete(const Item& it) {
  return fs::exists(with_ext(it.base, ".wav")) && fs::exists(with_ext(it.base, ".TextGrid")) &&
         fs::exists(with_ext(it.base, ".gt.csv"));
}

void generate_item(const Item& it, const std::string& text, const DemoSpeaker& spk, uint64_t seed) {
  SayOptions so;
  so.voice = spk.voice;
  so.style = spk.style;
  so.speaker_seed = spk.speaker_seed;
  so.seed = seed;
  so.synth.isolated = true;  // the same samples whatever was synthesised before, and in parallel
  const Utterance u = synthesize_utterance(text, so);
  write_wav(with_ext(it.base, ".wav"), u.speech.audio);
  TextGrid tg;
  tg.xmin = 0;
  tg.xmax = u.speech.audio.duration_s();
  tg.tiers.push_back(Tier{"words", false, u.speech.words});
  write_textgrid(tg, with_ext(it.base, ".TextGrid"));
  write_curves_csv(u.truth.curves, with_ext(it.base, ".gt.csv"));  // synthetic = 1, source names the rules
}

// Draw k (2..) of an item's ground truth: "<base>.g<k>.gt.csv".
fs::path draw_path(const Item& it, int k) { return fs::path(it.base.string() + ".g" + std::to_string(k) + ".gt.csv"); }

// The gesture speaker and seed of an item's draw k: a pure function of (corpus seed, speaker id,
// prompt, k), so re-runs and other speaker selections give the same files.
GeneratorTruthOptions draw_speaker(const DemoSpeaker& spk, size_t prompt, int k, uint64_t seed) {
  uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : spk.id) h = (h ^ c) * 0x100000001b3ull;
  Rng r(seed ^ h, 0x6a00 + uint64_t(k), uint64_t(prompt));
  const auto styles = speaker_styles();
  GeneratorTruthOptions g;
  g.style = styles[size_t(r.below(styles.size()))];
  g.speaker_seed = 1000 + r.below(1000000000ull);  // the table's speakers have seeds 1..12
  g.seed = r.next();
  return g;
}

// Writes the item's missing draws 2..n (the generator re-run on its speech and words).
void generate_draws(const Item& it, const DemoSpeaker& spk, int n, uint64_t seed) {
  if (n < 2) return;
  std::optional<F0Track> f0;  // tracked once for all the item's draws (the costly part)
  double duration_s = 0;
  std::vector<Interval> words;
  for (int k = 2; k <= n; ++k) {
    if (fs::exists(draw_path(it, k))) continue;
    if (!f0) {
      const Audio audio = read_audio(with_ext(it.base, ".wav"));
      duration_s = audio.duration_s();
      f0 = generator_f0(audio);
      words = read_words(with_ext(it.base, ".TextGrid"), "words").items;
    }
    write_curves_csv(generator_truth(words, *f0, duration_s, draw_speaker(spk, it.prompt, k, seed)),
                     draw_path(it, k));
  }
}

double wav_seconds(const fs::path& p) {
  std::error_code ec;
  const auto n = fs::file_size(p, ec);  // 16-bit mono PCM after a 44-byte header (write_wav)
  return ec || n < 44 ? 0.0 : double(n - 44) / 2.0 / kSynthSampleRate;
}

}  // namespace

std::vector<DemoSpeaker> demo_speakers(int n) {
  if (n < 1 || n > kMaxDemoSpeakers)
    throw Error("the demo corpus has 1.." + std::to_string(kMaxDemoSpeakers) + " speakers, not " +
                std::to_string(n));
  std::vector<DemoSpeaker> out;
  for (int i = 0; i < n; ++i) {
    const auto& r = kSpeakers[i];
    DemoSpeaker s;
    s.id = r.id;
    s.voice = Voice::parse(r.voice);
    s.voice.pitch = r.pitch;
    s.voice.rate = r.rate;
    s.voice.range = r.range;
    s.style = r.style;
    s.speaker_seed = uint64_t(i + 1);
    out.push_back(std::move(s));
  }
  return out;
}

std::vector<DemoSpeaker> demo_speakers(const std::vector<std::string>& ids, uint64_t speaker_seed_offset) {
  const auto table = demo_speakers(kMaxDemoSpeakers);
  std::vector<DemoSpeaker> out;
  for (const auto& id : ids) {
    const auto it =
        std::find_if(table.begin(), table.end(), [&](const DemoSpeaker& s) { return s.id == id; });
    if (it == table.end()) {
      std::string known;
      for (const auto& s : table) known += (known.empty() ? "" : ", ") + s.id;
      throw Error("the demo speaker table has no speaker '" + id + "' (" + known + ")");
    }
    if (std::any_of(out.begin(), out.end(), [&](const DemoSpeaker& s) { return s.id == id; }))
      throw Error("demo speaker '" + id + "' is listed twice");
    out.push_back(*it);
    out.back().speaker_seed += speaker_seed_offset;
  }
  if (out.empty()) throw Error("no demo speaker listed");
  return out;
}

namespace {

// Source folders: a speaker whose parameters changed (or --force) starts from an empty folder,
// so every item file present was made with the current parameters. Returns the speakers' records.
nlohmann::json prepare_speaker_folders(const std::vector<DemoSpeaker>& speakers, const fs::path& src,
                                       const DemoCorpusOptions& opt) {
  nlohmann::json speakers_json = nlohmann::json::array();
  for (const auto& s : speakers) {
    const fs::path dir = src / s.id;
    const nlohmann::json j = speaker_json(s, opt);
    speakers_json.push_back(j);
    bool same = false;
    if (!opt.force && fs::exists(dir / "speaker.json")) {
      try {
        same = nlohmann::json::parse(read_file_bytes(dir / "speaker.json")) == j;
      } catch (const std::exception&) {
        same = false;
      }
    }
    if (!same) {
      std::error_code ec;
      fs::remove_all(dir, ec);
      fs::create_directories(dir, ec);
      if (ec) throw FileError(dir, "cannot create the speaker folder: " + ec.message());
      write_file_atomic(dir / "speaker.json", j.dump(1) + "\n");
    }
  }
  return speakers_json;
}

}  // namespace

DemoCorpusReport build_demo_corpus(const std::vector<Prompt>& all_prompts, const fs::path& out,
                                   const DemoCorpusOptions& opt, const Progress& synthesis,
                                   const Progress& build) {
  if (!opt.embeddings) throw Error("demo corpus: no word embeddings given");
  if (opt.jobs < 1 || opt.jobs > 64) throw UsageError("--jobs must be 1..64");
  if (opt.prompts < 0) throw UsageError("--prompts must be non-negative");
  if (opt.gesture_draws < 1 || opt.gesture_draws > 16) throw UsageError("--gesture-draws must be 1..16");
  if (all_prompts.empty()) throw Error("demo corpus: no prompts");
  auto speakers = opt.speaker_ids.empty() ? demo_speakers(opt.speakers) : demo_speakers(opt.speaker_ids, 0);
  for (auto& s : speakers) s.speaker_seed += opt.speaker_seed_offset;
  const size_t np =
      opt.prompts == 0 ? all_prompts.size() : std::min<size_t>(size_t(opt.prompts), all_prompts.size());
  const std::vector<Prompt> prompts(all_prompts.begin(), all_prompts.begin() + long(np));

  DemoCorpusReport rep;
  // SI: whole speakers held out, from the end of the list (every speaker is as good as another).
  rep.si_test_speakers = opt.si_test_speakers;
  rep.si_val_speakers = opt.si_val_speakers;
  if (rep.si_test_speakers.empty() && rep.si_val_speakers.empty()) {
    const size_t n = speakers.size();
    const size_t ntest = n >= 4 ? 2 : n >= 2 ? 1 : 0, nval = n >= 3 ? 1 : 0;
    for (size_t i = 0; i < ntest; ++i) rep.si_test_speakers.push_back(speakers[n - 1 - i].id);
    for (size_t i = 0; i < nval; ++i) rep.si_val_speakers.push_back(speakers[n - 1 - ntest - i].id);
  }

  const fs::path src = out / "source";
  const nlohmann::json speakers_json = prepare_speaker_folders(speakers, src, opt);

  // Prompt-major order, so that a partial run already covers every speaker.
  std::vector<Item> items;
  for (size_t p = 0; p < prompts.size(); ++p)
    for (size_t s = 0; s < speakers.size(); ++s) {
      Item it;
      it.speaker = s;
      it.prompt = p;
      it.id = speakers[s].id + "_" + prompts[p].id;
      it.base = src / speakers[s].id / prompts[p].id;
      it.done = item_complete(it);
      for (int k = 2; k <= opt.gesture_draws && it.done; ++k) it.done = fs::exists(draw_path(it, k));
      items.push_back(std::move(it));
    }

  const size_t n = items.size();
  std::vector<std::string> errors(n);
  std::atomic<long> done{0};
  std::mutex report_mutex;
  std::atomic<int> generated{0}, reused{0};
  // An item's failure is recorded in errors[i], not thrown: the others still generate.
  parallel_for(n, opt.jobs, [&](size_t i) {
    if (synthesis.stop_requested()) return;
    const Item& it = items[i];
    if (it.done) {
      ++reused;
    } else {
      try {
        if (!item_complete(it)) {
          const uint64_t seed = Rng(opt.seed, 0xde30 + it.speaker, it.prompt).next();
          generate_item(it, prompts[it.prompt].text, speakers[it.speaker], seed);
        }
        generate_draws(it, speakers[it.speaker], opt.gesture_draws, opt.seed);
        ++generated;
      } catch (const std::exception& e) {
        errors[i] = describe(e);
      }
    }
    const long d = ++done;
    std::lock_guard<std::mutex> lock(report_mutex);
    synthesis(d, long(n), it.id);
  });
  if (synthesis.stop_requested() && done.load() < long(n)) throw Interrupted{};
  rep.generated = generated;
  rep.reused = reused;

  // The recordings list of what exists, for `corpus build` (and for anyone rebuilding by hand).
  nlohmann::json list = nlohmann::json::array();
  std::vector<RecordingSource> sources;
  for (size_t i = 0; i < n; ++i) {
    const Item& it = items[i];
    if (!errors[i].empty()) {
      rep.failed.push_back({it.id, errors[i]});
      continue;
    }
    const fs::path rel = fs::path(speakers[it.speaker].id) / prompts[it.prompt].id;
    list.push_back({{"speaker", speakers[it.speaker].id},
                    {"id", it.id},
                    {"audio", rel.string() + ".wav"},
                    {"words", rel.string() + ".TextGrid"},
                    {"openface", rel.string() + ".gt.csv"},
                    {"synthetic", true}});
    RecordingSource r;
    r.speaker = speakers[it.speaker].id;
    r.id = it.id;
    r.audio = with_ext(it.base, ".wav");
    r.words = with_ext(it.base, ".TextGrid");
    r.openface = with_ext(it.base, ".gt.csv");
    r.synthetic = true;
    rep.speech_s += wav_seconds(r.audio);
    sources.push_back(r);
    for (int k = 2; k <= opt.gesture_draws; ++k) {  // training-only copies with other gesture speakers
      const std::string g = ".g" + std::to_string(k);
      list.push_back({{"speaker", r.speaker},
                      {"id", it.id + "_g" + std::to_string(k)},
                      {"audio", rel.string() + ".wav"},
                      {"words", rel.string() + ".TextGrid"},
                      {"openface", rel.string() + g + ".gt.csv"},
                      {"synthetic", true},
                      {"augments", it.id}});
      RecordingSource c = r;
      c.id = it.id + "_g" + std::to_string(k);
      c.openface = draw_path(it, k);
      c.augments = it.id;
      sources.push_back(std::move(c));
    }
  }
  if (sources.empty())
    throw Error("demo corpus: every utterance failed; the first: " + rep.failed[0].first + ": " +
                rep.failed[0].second);
  write_file_atomic(src / "recordings.json",
                    nlohmann::json{{"synthetic", true}, {"recordings", list}}.dump(1) + "\n");

  BuildOptions bo;
  bo.cfg = opt.cfg;
  bo.cfg.text_dim = opt.embeddings->dim();
  bo.cfg.text_embedding = opt.embeddings->name();
  bo.embeddings = opt.embeddings;
  bo.split.seed = opt.seed;
  bo.split.si_test_speakers = rep.si_test_speakers;
  bo.split.si_val_speakers = rep.si_val_speakers;
  bo.threads = opt.jobs;
  bo.force = opt.force;
  rep.build = build_corpus(sources, out, bo, build);

  // The manifest says where the data came from and that all of it is synthetic.
  auto m = nlohmann::json::parse(read_file_bytes(out / "manifest.json"));
  nlohmann::json failed = nlohmann::json::array();
  for (const auto& [id, err] : rep.failed) failed.push_back({{"id", id}, {"error", err}});
  m["demo"] = {{"synthetic", true},
               {"note", "SYNTHETIC: speech by espeak-ng, ground truth by the rule-based generator " +
                            std::string(kProsodyGeneratorName) + "; no measured data"},
               {"prompts", {{"count", prompts.size()}, {"source", "CMU ARCTIC (assets/cmuarctic.data)"}}},
               {"speakers", speakers_json},
               {"si_test_speakers", rep.si_test_speakers},
               {"si_val_speakers", rep.si_val_speakers},
               {"seed", opt.seed},
               {"gesture_draws", opt.gesture_draws},
               {"recordings_list", "source/recordings.json"},
               {"speech_s", rep.speech_s},
               {"failed_synthesis", failed}};
  write_file_atomic(out / "manifest.json", m.dump(1) + "\n");
  return rep;
}

}  // namespace upperface::train
