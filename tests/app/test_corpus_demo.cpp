// `upperface corpus demo` on a small subset: the files, the labels, the splits, incremental re-runs,
// a broken prompt skipped, an interrupted run resumed to the same result, usage errors.
#include <doctest/doctest.h>

#include <nlohmann/json.hpp>
#include <set>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/prosody/generator_truth.hpp"
#include "upperface/train/corpus.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

// Three real ARCTIC prompts and one that has no word to speak (a broken item).
fs::path write_prompts(const fs::path& dir, bool with_bad) {
  const fs::path p = dir / "prompts.data";
  std::ofstream f(p);
  f << "( arctic_a0001 \"Author of the danger trail, Philip Steels, etc.\" )\n"
    << "( arctic_a0002 \"Not at this particular case, Tom, apologized Whittemore.\" )\n";
  if (with_bad) f << "( broken_0001 \" ... \" )\n";
  f << "( arctic_a0003 \"For the twentieth time that evening the two men shook hands.\" )\n";
  return p;
}

nlohmann::json manifest(const fs::path& dir) {
  return nlohmann::json::parse(test::slurp((dir / "manifest.json").string()));
}

}  // namespace

TEST_CASE("corpus demo builds a labelled synthetic corpus from a few prompts and voices") {
  const auto dir = test::scratch("corpus_demo");
  const std::string cli = UPPERFACE_CLI;
  const auto prompts = write_prompts(dir, true);
  const std::string cmd = cli + " corpus demo -o " + (dir / "c").string() + " --voices 3 --prompts-file " +
                          prompts.string() + " --jobs 2";
  auto r = test::run(cmd);
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("SYNTHETIC") != std::string::npos);
  // The prompt without a word is reported once per speaker and skipped, the rest is built.
  CHECK(r.err.find("skipped utterance s01-us-m3_broken_0001") != std::string::npos);
  CHECK(r.out.find("9 utterances generated, 0 reused, 3 failed") != std::string::npos);

  const auto m = manifest(dir / "c");
  CHECK(m.at("synthetic") == true);
  CHECK(m.at("demo").at("synthetic") == true);
  CHECK(m.at("demo").at("note").get<std::string>().find("SYNTHETIC") == 0);
  CHECK(m.at("demo").at("failed_synthesis").size() == 3);
  const auto& spk = m.at("demo").at("speakers");
  REQUIRE(spk.size() == 3);
  std::set<std::string> voices, pitches, leads;
  for (const auto& s : spk) {
    voices.insert(s.at("voice").get<std::string>());
    pitches.insert(std::to_string(s.at("pitch").get<int>()) + "/" + std::to_string(s.at("rate").get<int>()));
    leads.insert(std::to_string(s.at("parameters").at("brow_lead_s").get<double>()));
  }
  CHECK(voices.size() == 3);   // three espeak-ng voices
  CHECK(pitches.size() == 3);  // with their own pitch and rate
  CHECK(leads.size() == 3);    // and their own gesture latencies
  // SI: with three speakers one is the test set and one validation, named in the manifest.
  CHECK(m.at("demo").at("si_test_speakers") == nlohmann::json::array({"s03-sc-m1"}));
  CHECK(m.at("demo").at("si_val_speakers") == nlohmann::json::array({"s02-gb-f2"}));

  const auto corpus = train::Corpus::open(dir / "c");
  CHECK(corpus.synthetic());
  CHECK(corpus.recordings().size() == 9);
  CHECK(corpus.config().text_dim == 100);
  CHECK(corpus.config().text_embedding == "wink-glove-100d-50k");
  const auto& sd = corpus.split("sd");
  const long n = corpus.num_ipus();
  CHECK(long(sd.train.size() + sd.val.size() + sd.test.size()) == n);
  CHECK(long(sd.val.size()) == std::lround(0.1 * double(n)));
  const auto& si = corpus.split("si");
  CHECK(si.test_speakers == std::vector<std::string>{"s03-sc-m1"});
  for (const auto& ref : si.test) CHECK(corpus.recordings()[size_t(ref.recording)].speaker == "s03-sc-m1");
  for (const auto& ref : si.train) CHECK(corpus.recordings()[size_t(ref.recording)].speaker == "s01-us-m3");

  // Each source item: speech, its word timings and the ground truth, labelled synthetic in the file.
  const fs::path item = dir / "c" / "source" / "s02-gb-f2" / "arctic_a0002";
  const auto gt = read_curves_csv(item.string() + ".gt.csv");
  CHECK(gt.synthetic);
  CHECK(gt.source.find("synthetic:upperface-rules-v1 style=expressive") == 0);
  const auto words = read_words(item.string() + ".TextGrid", "words");
  int spoken = 0;
  for (const auto& w : words.items) spoken += w.label.empty() ? 0 : 1;
  CHECK(spoken == 8);  // Not at this particular case Tom apologized Whittemore

  // Re-running changes nothing and reuses everything.
  const std::string before = test::slurp(item.string() + ".gt.csv");
  auto again = test::run(cmd);
  REQUIRE(again.code == 0);
  CHECK(again.out.find("0 utterances generated, 9 reused") != std::string::npos);
  CHECK(again.out.find("0 recordings built, 9 reused") != std::string::npos);
  CHECK(test::slurp(item.string() + ".gt.csv") == before);
  // A lost source file is made again, bit-identical (per-item seeds).
  fs::remove(item.string() + ".gt.csv");
  auto third = test::run(cmd);
  REQUIRE(third.code == 0);
  CHECK(third.out.find("1 utterances generated, 8 reused") != std::string::npos);
  CHECK(test::slurp(item.string() + ".gt.csv") == before);

  // --gesture-draws 2: a second ground truth per utterance by another gesture speaker, as a
  // training-only copy; the originals, their features and their splits stay as they were.
  // A split's IPUs by recording id (the recording indices move: each copy follows its original).
  auto by_id = [](const train::Corpus& k, const std::vector<train::IpuRef>& v) {
    std::vector<std::pair<std::string, int>> out;
    for (const auto& x : v) out.push_back({k.recordings()[size_t(x.recording)].id, x.ipu});
    return out;
  };
  const auto sd_val = by_id(corpus, corpus.split("sd").val), sd_test = by_id(corpus, corpus.split("sd").test);
  const auto si_train = corpus.split("si").train;
  auto drawn = test::run(cmd + " --gesture-draws 2");
  INFO(drawn.err);
  REQUIRE(drawn.code == 0);
  CHECK(drawn.out.find("9 utterances generated, 0 reused") != std::string::npos);
  CHECK(drawn.out.find("9 recordings built, 9 reused") != std::string::npos);
  CHECK(test::slurp(item.string() + ".gt.csv") == before);
  const auto g2 = read_curves_csv(item.string() + ".g2.gt.csv");
  CHECK(g2.synthetic);
  const auto o = parse_generator_source(gt.source), c = parse_generator_source(g2.source);
  REQUIRE(o);
  REQUIRE(c);
  CHECK(c->speaker_seed != o->speaker_seed);  // another gesture speaker, same speech
  CHECK(g2.frames() == gt.frames());
  const auto aug = train::Corpus::open(dir / "c");
  REQUIRE(aug.recordings().size() == 18);
  CHECK(manifest(dir / "c").at("demo").at("gesture_draws") == 2);
  CHECK(by_id(aug, aug.split("sd").val) == sd_val);  // the originals keep their sets
  CHECK(by_id(aug, aug.split("sd").test) == sd_test);
  long copies = 0;
  for (const auto* part : {&aug.split("sd").val, &aug.split("sd").test, &aug.split("si").val, &aug.split("si").test})
    for (const auto& ref : *part) CHECK(aug.recordings()[size_t(ref.recording)].id.find("_g2") == std::string::npos);
  for (const auto& ref : aug.split("si").train) {
    const auto& rec = aug.recordings()[size_t(ref.recording)];
    CHECK(rec.speaker == "s01-us-m3");
    copies += rec.id.find("_g2") != std::string::npos;
  }
  CHECK(copies == long(si_train.size()));
}

TEST_CASE("corpus demo stopped by a signal resumes to the same corpus") {
  const auto dir = test::scratch("corpus_demo_stop");
  const std::string cli = UPPERFACE_CLI;
  const auto prompts = write_prompts(dir, false);
  const std::string args = " --voices 2 --prompts-file " + prompts.string() + " --jobs 2";
  // SIGTERM soon after the start: whatever was finished is kept (exit 1 and a resume hint), or
  // the run was already over (exit 0), or it was still starting (killed by the signal, 143);
  // in every case the next run completes it.
  auto stopped = test::run("timeout --preserve-status -s TERM 0.4 " + cli + " corpus demo -o " +
                           (dir / "a").string() + args);
  CHECK((stopped.code == 1 || stopped.code == 0 || stopped.code == 143));
  if (stopped.code == 1) CHECK(stopped.err.find("interrupted") != std::string::npos);
  auto resumed = test::run(cli + " corpus demo -o " + (dir / "a").string() + args);
  INFO(resumed.err);
  REQUIRE(resumed.code == 0);
  auto fresh = test::run(cli + " corpus demo -o " + (dir / "b").string() + args);
  REQUIRE(fresh.code == 0);
  for (const char* f :
       {"s01-us-m3/arctic_a0001.gt.csv", "s02-gb-f2/arctic_a0003.gt.csv", "s02-gb-f2/arctic_a0002.TextGrid"})
    CHECK(test::slurp((dir / "a" / "source" / f).string()) ==
          test::slurp((dir / "b" / "source" / f).string()));
  auto ma = manifest(dir / "a"), mb = manifest(dir / "b");
  CHECK(ma.at("splits") == mb.at("splits"));
}

TEST_CASE("corpus demo: usage errors exit 2, a missing prompts file exits 1") {
  const auto dir = test::scratch("corpus_demo_bad");
  const std::string cli = UPPERFACE_CLI;
  const std::string out = " -o " + (dir / "c").string();
  CHECK(test::run(cli + " corpus demo" + out + " --voices 13").code == 2);
  CHECK(test::run(cli + " corpus demo" + out + " --voices 0").code == 2);
  CHECK(test::run(cli + " corpus demo" + out + " --jobs 0").code == 2);
  CHECK(test::run(cli + " corpus demo").code == 2);  // no -o
  CHECK(test::run(cli + " corpus demo" + out + " --list x.json").code == 2);
  CHECK(test::run(cli + " corpus build --list x.json" + out + " --voices 3").code == 2);
  auto r = test::run(cli + " corpus demo" + out + " --prompts-file " + (dir / "none.data").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("none.data") != std::string::npos);
  auto h = test::run(cli + " corpus --help");
  CHECK(h.code == 0);
  CHECK(h.out.find("corpus demo") != std::string::npos);
}
