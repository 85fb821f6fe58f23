// `upperface corpus build|info`: builds the training corpus from a recordings list, or summarises one.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <optional>

#include "command.hpp"
#include "mpi_run.hpp"
#include "progress_line.hpp"
#include "upperface/text/arctic.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/train/corpus_build.hpp"
#include "upperface/train/demo_corpus.hpp"

namespace upperface::cli {

namespace {

constexpr const char* kUsage =
    "usage: upperface corpus build --list recordings.json --out DIR [options]\n"
    "       upperface corpus demo -o DIR [--voices N | --speakers ID,...] [--speaker-seed-offset N]\n"
    "                             [--prompts N] [--prompts-file F] [--gesture-draws K] [--jobs N]\n"
    "                             [--seed N] [--force]\n"
    "       upperface corpus info DIR\n"
    "  build: extracts per-word F0, embeddings and target tokens of every IPU of every listed\n"
    "  recording into DIR (recordings/<id>.safetensors + manifest.json with the SD and SI splits).\n"
    "  Recordings whose inputs are unchanged since the last build are reused; a recording that\n"
    "  fails is reported and skipped. The manifest keeps each recording's and each speaker's F0\n"
    "  reference (median voiced F0, Hz) for f0_relative models; a corpus cached without them gets\n"
    "  them from an incremental build, which tracks F0 again and recomputes nothing else.\n"
    "  The list (JSON):\n"
    "    {\"recordings\": [{\"speaker\": \"s1\", \"id\": \"s1_a\", \"audio\": \"a.wav\",\n"
    "      \"words\": \"a.TextGrid\", \"openface\": \"a.csv\", \"embeddings\": \"a.npy\"}]}\n"
    "  paths relative to the list's folder; embeddings optional (.npy [words, dim], one row per\n"
    "  non-silence word of the tier, optionally one more for \",\").\n"
    "  --list FILE          the recordings list\n"
    "  --out DIR            the corpus folder\n"
    "  --tier NAME          word tier of the TextGrids (default words)\n"
    "  --text SOURCE        word embeddings: precomputed (the listed .npy files), builtin (the\n"
    "                       bundled GloVe table), none (no text input), auto (default: precomputed\n"
    "                       when every recording lists a .npy, builtin when none does)\n"
    "  --bins N             tokens per channel (default 64)\n"
    "  --fps X              output frame rate (default 24)\n"
    "  --f0-frames-per-word N  F0 frames kept per word (default 100)\n"
    "  --max-words N        most word tokens per IPU (default 64)\n"
    "  --max-frames N       most frames per IPU (default 124)\n"
    "  --seed N             the SD shuffle and the SI speaker draw (default 1)\n"
    "  --si-val SPK         a validation speaker of the SI split (repeatable; default drawn)\n"
    "  --si-test SPK        a test speaker of the SI split (repeatable; default drawn)\n"
    "  --threads N          recordings processed in parallel (default 2); under mpirun/srun each rank\n"
    "                       builds its share of the list on N threads, into one --out every rank sees\n"
    "  --force              rebuild every recording\n"
    "  demo: the SYNTHETIC demo corpus in one command: the CMU ARCTIC prompts spoken by N espeak-ng\n"
    "  voices (speakers with their own language, gender variant, pitch, rate and gesture style),\n"
    "  synthetic ground truth from the rule-based generator, then the corpus as `build` makes it\n"
    "  (built-in GloVe embeddings; SI: the last two speakers are the test set, the one before them\n"
    "  validation). Sources go to DIR/source/. Re-running skips what exists; Ctrl-C stops, the\n"
    "  next run continues.\n"
    "  --voices N           speakers, 1..12 (default 8): the first N of the table s01..s12\n"
    "  --speakers ID,...    these speakers of the table instead (e.g. s09-us-m2,s10-rp-f3,s11-sc-f1,\n"
    "                       s12-029-m4: voices the default 8 do not have, for a check corpus)\n"
    "  --speaker-seed-offset N  added to every gesture speaker seed: new gesture speakers (default 0)\n"
    "  --prompts N          the first N prompts (default 0: all 1,132)\n"
    "  --prompts-file FILE  prompts in cmuarctic.data syntax (default: the bundled ARCTIC list)\n"
    "  --gesture-draws K    ground truths per utterance, 1..16 (default 1): draws 2..K by other\n"
    "                       gesture speakers (a style and speaker seed drawn per utterance) as\n"
    "                       training-only recordings <id>_g<k> that augment <id>: never validation\n"
    "                       or test, and the splits of the originals do not change\n"
    "  --jobs N             worker threads (default 2; espeak-ng itself runs one at a time)\n"
    "  --seed, --si-val, --si-test, --force, --bins, --fps, ...: as for build\n"
    "  info: prints the corpus summary as JSON (recordings, speakers, IPUs per split).\n";

// `corpus demo`: synthesis stage, then the corpus build, each with its own progress line.
int run_demo(const std::filesystem::path& out, train::DemoCorpusOptions opt,
             const std::string& prompts_file) {
  const auto prompts = read_arctic_prompts(prompts_file);
  const auto table = load_builtin_embeddings(UPPERFACE_ASSETS_DIR);
  opt.embeddings = &table;
  install_stop_handler();
  ProgressLine synth_line("demo corpus: speech + synthetic ground truth");
  std::optional<ProgressLine> build_line;  // started when the stage starts, so its rate is its own
  const Progress build_sink{[&](long d, long t, std::string_view what) {
                              if (!build_line) build_line.emplace("demo corpus: features");
                              (*build_line)(d, t, what);
                            },
                            &stop_flag()};
  const auto t0 = std::chrono::steady_clock::now();
  train::DemoCorpusReport rep;
  try {
    rep = train::build_demo_corpus(prompts, out, opt, synth_line.sink(), build_sink);
  } catch (const Interrupted&) {
    std::fprintf(stderr,
                 "\nupperface corpus demo: interrupted; what is finished is kept, run the same command "
                 "again to continue\n");
    return 1;
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  for (const auto& [id, err] : rep.failed)
    std::fprintf(stderr, "skipped utterance %s: %s\n", id.c_str(), err.c_str());
  for (const auto& [id, err] : rep.build.failed)
    std::fprintf(stderr, "skipped recording %s: %s\n", id.c_str(), err.c_str());
  std::string test, val;
  for (const auto& s : rep.si_test_speakers) test += " " + s;
  for (const auto& s : rep.si_val_speakers) val += " " + s;
  std::printf(
      "%s: SYNTHETIC demo corpus, %d speakers; %d utterances generated, %d reused, %zu failed "
      "(%.0f s of speech); corpus: %d recordings built, %d reused, %zu failed, %ld IPUs; SI test:%s, "
      "SI val:%s; %.1f s\n",
      out.c_str(), opt.speakers, rep.generated, rep.reused, rep.failed.size(), rep.speech_s, rep.build.built,
      rep.build.reused, rep.build.failed.size(), rep.build.ipus, test.c_str(), val.c_str(), secs);
  if (rep.build.f0_refs_added > 0)
    std::printf("%s: F0 references added to %d reused recordings\n", out.c_str(), rep.build.f0_refs_added);
  return 0;
}

int run_corpus(Args& args) {
  using namespace upperface::train;
  // Every option first (the registry's Args reads options before positionals), then the subcommand.
  const auto list = args.value({"--list"});
  const auto out = args.value({"--out", "-o"});
  BuildOptions opt;
  opt.words_tier = args.value_or({"--tier"}, "words");
  const std::string text = args.value_or({"--text"}, "auto");
  opt.cfg.bins = int(args.integer({"--bins"}, opt.cfg.bins));
  opt.cfg.fps = args.number({"--fps"}, opt.cfg.fps);
  opt.cfg.f0_frames_per_word = int(args.integer({"--f0-frames-per-word"}, opt.cfg.f0_frames_per_word));
  opt.cfg.max_words = int(args.integer({"--max-words"}, opt.cfg.max_words));
  opt.cfg.max_frames = int(args.integer({"--max-frames"}, opt.cfg.max_frames));
  const long seed = args.integer({"--seed"}, 1);
  opt.split.si_val_speakers = args.values({"--si-val"});
  opt.split.si_test_speakers = args.values({"--si-test"});
  opt.threads = int(args.integer({"--threads"}, 2));
  opt.force = args.flag({"--force"});
  const long voices = args.integer({"--voices"}, -1);  // -1: not given
  const long prompts = args.integer({"--prompts"}, 0), jobs = args.integer({"--jobs"}, 2);
  const auto prompts_file = args.value({"--prompts-file"});
  const auto speaker_ids = args.value({"--speakers"});
  const long seed_offset = args.integer({"--speaker-seed-offset"}, 0);
  const long gesture_draws = args.integer({"--gesture-draws"}, 1);
  const auto pos = args.positionals(1, 2);
  const std::string& sub = pos[0];
  if (sub != "demo" &&
      (voices != -1 || prompts_file || prompts != 0 || jobs != 2 || speaker_ids || seed_offset != 0 ||
       gesture_draws != 1))
    throw UsageError(
        "--voices, --speakers, --speaker-seed-offset, --prompts, --prompts-file, --gesture-draws and --jobs "
        "apply only to 'corpus demo'");

  if (sub == "info") {
    if (pos.size() != 2) throw UsageError("corpus info needs the corpus folder");
    if (list || out) throw UsageError("--list/--out do not apply to 'corpus info'");
    const auto c = Corpus::open(pos[1]);
    nlohmann::json j = {{"recordings", c.recordings().size()},
                        {"ipus", c.num_ipus()},
                        {"synthetic", c.synthetic()},
                        {"config", c.config().to_json()}};
    std::vector<std::string> speakers;
    for (const auto& r : c.recordings())
      if (std::find(speakers.begin(), speakers.end(), r.speaker) == speakers.end())
        speakers.push_back(r.speaker);
    j["speakers"] = speakers;
    if (c.has_f0_refs()) j["speaker_f0_ref_hz"] = speaker_f0_refs_json(c.speaker_refs());
    for (const auto& s : c.splits()) {
      j["splits"][s.name] = {{"train", s.train.size()}, {"val", s.val.size()}, {"test", s.test.size()}};
      if (s.name == "si") {
        j["splits"][s.name]["val_speakers"] = s.val_speakers;
        j["splits"][s.name]["test_speakers"] = s.test_speakers;
      }
    }
    std::cout << j.dump(2) << "\n";
    return 0;
  }
  if (sub != "build" && sub != "demo")
    throw UsageError("unknown corpus subcommand '" + sub + "' (build, demo, info)");
  if (pos.size() != 1) throw UsageError("corpus " + sub + " takes no positional argument");
  if (sub == "build" && !list) throw UsageError("missing required option --list");
  if (!out) throw UsageError("missing required option --out");
  if (seed < 0) throw UsageError("--seed must be non-negative");
  opt.split.seed = uint64_t(seed);
  if (opt.cfg.bins < 2 || opt.cfg.bins > 4096) throw UsageError("--bins must be 2..4096");
  if (!(opt.cfg.fps > 0 && opt.cfg.fps <= 1000)) throw UsageError("--fps must be in (0, 1000]");
  if (opt.cfg.f0_frames_per_word < 1 || opt.cfg.f0_frames_per_word > 10000)
    throw UsageError("--f0-frames-per-word must be 1..10000");
  if (opt.cfg.max_words < 1 || opt.cfg.max_frames < 1)
    throw UsageError("--max-words and --max-frames must be positive");

  if (sub == "demo") {
    if (list || text != "auto" || opt.words_tier != "words" || opt.threads != 2)
      throw UsageError(
          "--list, --text, --tier and --threads do not apply to 'corpus demo' (--jobs sets threads)");
    DemoCorpusOptions d;
    const long n = voices == -1 ? 8 : voices;
    if (n < 1 || n > kMaxDemoSpeakers)
      throw UsageError("--voices must be 1.." + std::to_string(kMaxDemoSpeakers));
    if (prompts < 0 || prompts > 100000) throw UsageError("--prompts must be 0..100000");
    if (jobs < 1 || jobs > 64) throw UsageError("--jobs must be 1..64");
    d.speakers = int(n);
    if (speaker_ids) {
      if (voices != -1) throw UsageError("give --voices or --speakers, not both");
      std::string rest = *speaker_ids;
      for (size_t b = 0; b <= rest.size();) {
        const size_t e = std::min(rest.find(',', b), rest.size());
        if (e > b) d.speaker_ids.push_back(rest.substr(b, e - b));
        b = e + 1;
      }
      if (d.speaker_ids.empty()) throw UsageError("--speakers needs at least one speaker id");
      try {
        d.speakers = int(demo_speakers(d.speaker_ids).size());  // unknown or repeated ids: a usage error
      } catch (const Error& e) {
        throw UsageError(std::string("--speakers: ") + e.what());
      }
    }
    if (seed_offset < 0) throw UsageError("--speaker-seed-offset must be non-negative");
    d.speaker_seed_offset = uint64_t(seed_offset);
    d.prompts = int(prompts);
    if (gesture_draws < 1 || gesture_draws > 16) throw UsageError("--gesture-draws must be 1..16");
    d.gesture_draws = int(gesture_draws);
    d.jobs = int(jobs);
    d.seed = uint64_t(seed);
    d.force = opt.force;
    d.cfg = opt.cfg;
    d.si_test_speakers = opt.split.si_test_speakers;
    d.si_val_speakers = opt.split.si_val_speakers;
    return run_demo(*out, d,
                    prompts_file ? *prompts_file
                                 : (std::filesystem::path(UPPERFACE_ASSETS_DIR) / "cmuarctic.data").string());
  }
  auto recs = read_recordings_list(*list);
  size_t with_npy = 0;
  for (const auto& r : recs) with_npy += !r.embeddings.empty();
  std::string mode = text;
  if (mode == "auto") {
    if (with_npy != 0 && with_npy != recs.size())
      throw UsageError(std::to_string(with_npy) + " of " + std::to_string(recs.size()) +
                       " recordings list an embeddings file: choose --text precomputed or --text builtin");
    mode = with_npy ? "precomputed" : "builtin";
  }
  std::unique_ptr<EmbeddingTable> table;
  if (mode == "precomputed") {
    if (with_npy == 0) throw UsageError("--text precomputed: no recording lists an embeddings file");
    for (const auto& r : recs)
      if (!r.embeddings.empty()) {
        opt.cfg.text_dim = int(npy_columns(r.embeddings));
        break;
      }
    opt.cfg.text_embedding = "precomputed";
  } else if (mode == "builtin") {
    table = std::make_unique<EmbeddingTable>(load_builtin_embeddings(UPPERFACE_ASSETS_DIR));
    for (auto& r : recs) r.embeddings.clear();  // the table embeds every word
    opt.embeddings = table.get();
    opt.cfg.text_dim = table->dim();
    opt.cfg.text_embedding = table->name();
  } else if (mode == "none") {
    opt.cfg.text_dim = 0;
  } else {
    throw UsageError("--text must be auto, builtin, precomputed or none");
  }

  MpiRun mpi;  // under mpirun/srun the ranks share the recordings; rank 0 writes the manifest
  install_stop_handler();
  ProgressLine line("corpus");
  BuildReport rep;
  try {
    rep = build_corpus(recs, *out, opt, mpi.root() ? line.sink() : Progress{{}, &stop_flag()}, mpi.comm());
  } catch (const Interrupted&) {
    if (!mpi.root()) return 1;
    std::fprintf(
        stderr,
        "\nupperface corpus build: interrupted; finished recordings are kept, run again to continue\n");
    return 1;
  }
  if (!mpi.root()) return 0;
  for (const auto& [id, err] : rep.failed)
    std::fprintf(stderr, "skipped recording %s: %s\n", id.c_str(), err.c_str());
  std::printf(
      "%s: %d recordings built, %d reused, %zu failed; %ld IPUs (%ld beyond the ground truth skipped)\n",
      out->c_str(), rep.built, rep.reused, rep.failed.size(), rep.ipus, rep.skipped_ipus);
  if (rep.f0_refs_added > 0)
    std::printf("%s: F0 references added to %d reused recordings\n", out->c_str(), rep.f0_refs_added);
  return 0;
}

const Registration reg{
    {"corpus", "build a training corpus from recordings, or summarise one", kUsage, &run_corpus}};

}  // namespace
}  // namespace upperface::cli
