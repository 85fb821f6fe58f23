// Benchmarks of the synthesis slice: espeak-ng speed, the prosody generator, embedding lookups.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <filesystem>

#include "bench.hpp"
#include "upperface/prosody/prosody_gen.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/arctic.hpp"
#include "upperface/text/embedding_table.hpp"

namespace upperface::cli {
namespace {

using clock_type = std::chrono::steady_clock;
double since(clock_type::time_point t0) {
  return std::chrono::duration<double>(clock_type::now() - t0).count();
}

std::vector<Prompt> some_prompts(size_t n) {
  auto all = read_arctic_prompts(std::filesystem::path(UPPERFACE_ASSETS_DIR) / "cmuarctic.data");
  all.resize(std::min(n, all.size()));
  return all;
}

// Synthesis and generation, both against real time (the audio's duration) and F0 tracking.
void bench_synthesis(const BenchOptions& opt, nlohmann::json& out) {
  const auto prompts = some_prompts(opt.quick ? 3 : 20);
  double audio_s = 0, synth_s = 0, f0_s = 0, gen_s = 0;
  long frames = 0;
  const auto speaker = make_speaker("neutral", 1);
  for (size_t i = 0; i < prompts.size(); ++i) {
    auto t0 = clock_type::now();
    auto sp = synthesize(prompts[i].text, Voice::parse(i % 2 ? "en-gb+f2" : "en-us+m3"));
    synth_s += since(t0);
    audio_s += sp.audio.duration_s();
    t0 = clock_type::now();
    auto f0 = track_f0(sp.audio);
    f0_s += since(t0);
    t0 = clock_type::now();
    ProsodyGenOptions g;
    g.duration_s = sp.audio.duration_s();
    auto gen = generate_visual_prosody(sp.words, f0, speaker, i, g);
    gen_s += since(t0);
    frames += gen.curves.frames();
  }
  out["synthesis"] = {{"utterances", prompts.size()},
                      {"audio_s", audio_s},
                      {"espeak_s", synth_s},
                      {"espeak_x_realtime", audio_s / synth_s},
                      {"track_f0_s", f0_s},
                      {"generator_s", gen_s},
                      {"generator_x_realtime", audio_s / gen_s},
                      {"generator_frames_per_s", double(frames) / gen_s},
                      {"generator_vs_track_f0", gen_s / f0_s}};
  std::fprintf(stderr,
               "  espeak-ng %.0fx real time; generator %.0fx real time (%.2f of F0 tracking's time)\n",
               audio_s / synth_s, audio_s / gen_s, gen_s / f0_s);
}

// Lookups of real prompt words (mostly exact hits) against the same words misspelled (the
// fallback path: sub-word search or unknown).
void bench_embeddings(const BenchOptions& opt, nlohmann::json& out) {
  auto t0 = clock_type::now();
  const std::clock_t c0 = std::clock();
  auto table = EmbeddingTable::load(std::filesystem::path(UPPERFACE_ASSETS_DIR) / kBuiltinEmbeddingFile);
  const double load_s = since(t0), load_cpu_s = double(std::clock() - c0) / CLOCKS_PER_SEC;
  std::vector<std::string> words, odd;
  for (const auto& p : some_prompts(200)) {
    size_t b = 0;
    while (b < p.text.size()) {
      size_t e = p.text.find(' ', b);
      if (e == std::string::npos) e = p.text.size();
      if (e > b) words.push_back(p.text.substr(b, e - b));
      b = e + 1;
    }
  }
  for (const auto& w : words) odd.push_back("q" + w + "zx");
  const int reps = opt.quick ? 2 : 15;
  // The fastest of several repetitions: the machine is shared, the minimum is the least disturbed.
  auto time_lookups = [&](const std::vector<std::string>& ws) {
    double best = 1e300, sink = 0;
    for (int r = 0; r < reps; ++r) {
      auto t = clock_type::now();
      for (const auto& w : ws) sink += table.lookup(w).vector[0];
      best = std::min(best, since(t));
    }
    if (sink == 12345.678) std::fprintf(stderr, " ");
    return double(ws.size()) / best;
  };
  const double exact_rate = time_lookups(words), odd_rate = time_lookups(odd);
  long hits = 0;
  for (const auto& w : words) hits += table.lookup(w).match != EmbeddingMatch::unknown;
  out["embeddings"] = {{"table_load_s", load_s},
                       {"table_load_cpu_s", load_cpu_s},
                       {"words", words.size()},
                       {"prompt_words_found_share", double(hits) / double(words.size())},
                       {"lookups_per_s_prompt_words", exact_rate},
                       {"lookups_per_s_misspelled", odd_rate},
                       {"misspelled_vs_prompt_words_time", exact_rate / odd_rate}};
  std::fprintf(stderr,
               "  table load %.3f s; %.0f lookups/s (prompt words), %.0f/s misspelled (fallback path)\n",
               load_s, exact_rate, odd_rate);
}

const BenchRegistration reg_synth{
    {"synthesis", "espeak-ng speech and the synthetic prosody generator vs real time", &bench_synthesis}};
const BenchRegistration reg_emb{{"embeddings", "built-in table load and word lookups", &bench_embeddings}};

}  // namespace
}  // namespace upperface::cli
