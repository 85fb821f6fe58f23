// The commands that share their work between MPI ranks, under `mpirun --oversubscribe -np 2`:
// `train` (two ranks take the steps of one process bit for bit; a run resumes under MPI, also one
// begun without it; a rank killed with -9 ends the run with an error from which it resumes to the
// parameters of an uninterrupted run), `corpus build` and `eval` (the files of one process, byte for byte).
#include <doctest/doctest.h>

#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <thread>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "small_corpus.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/lstm_model.hpp"
#include "upperface/train/trainer.hpp"

using namespace upperface::train;

namespace {
const std::string cli = UPPERFACE_CLI;

// mpirun as root needs Open MPI's two confirmations; vader's single-copy mechanism needs ptrace
// rights that containers often withhold.
std::string mpirun(int np) {
  return "OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 "
         "OMPI_MCA_btl_vader_single_copy_mechanism=none "
         "mpirun --oversubscribe -np " +
         std::to_string(np) + " ";
}

void require_mpirun() {
  const auto r = test::run("mpirun --version");
  INFO("mpirun (Debian openmpi-bin, installed by setup.sh) is needed: " << r.err);
  REQUIRE(r.code == 0);
}

std::filesystem::path make_corpus(const std::string& name) {
  auto dir = test::scratch(name);
  // synthetic data: 3 speakers x 2 recordings x 10 IPUs (48 training IPUs in the sd split)
  test::write_small_corpus(dir / "corpus");
  return dir;
}

const std::string kTransformer =
    " --arch transformer --d-model 16 --heads 2 --d-ff 24 --layers 1,1,1 --warmup 10";

std::string train(const std::filesystem::path& dir, const std::string& out, const std::string& extra) {
  return cli + " train --corpus " + (dir / "corpus").string() + " --out " + (dir / out).string() +
         " --epochs 50 --patience 50" + extra;
}

std::vector<float> state_params(const std::filesystem::path& state) {
  return load_state_model(state)->params();
}

// The optimiser step a state file records (its safetensors header's train_state).
long state_step(const std::filesystem::path& state) {
  const std::string bytes = test::slurp(state.string());
  REQUIRE(bytes.size() > 8);
  uint64_t n = 0;
  std::memcpy(&n, bytes.data(), 8);
  const auto header = nlohmann::json::parse(bytes.substr(8, size_t(n)));
  return nlohmann::json::parse(header["__metadata__"]["train_state"].get<std::string>())["step"].get<long>();
}
}  // namespace

TEST_CASE("mpi train: 2 ranks give the parameters, losses and checkpoint of one process, bit for bit") {
  require_mpirun();
  auto dir = make_corpus("mpi_equal");
  struct Case {
    std::string name, args;
    int threads_per_rank;
  };
  // --batch 10: the last batch of each epoch (8 IPUs) is split unevenly; 4 shards: two per rank;
  // --batch 47: the last batch has one IPU, so rank 1 has no shard of it.
  for (const Case& c : {Case{"transformer", kTransformer + " --batch 10", 1},
                        Case{"transformer_4", kTransformer + " --batch 10", 2},
                        Case{"transformer_idle", kTransformer + " --batch 47", 1},
                        Case{"lstm", " --batch 8 --enc-units 8,6 --dec-units 8,6", 1}}) {
    CAPTURE(c.name);
    const int shards = 2 * c.threads_per_rank;
    auto one = test::run(train(dir, c.name + "_1.safetensors", c.args) + " --max-steps 20 --threads " +
                         std::to_string(shards));
    INFO(one.err);
    REQUIRE(one.code == 0);
    auto two = test::run(mpirun(2) + train(dir, c.name + "_2.safetensors", c.args) +
                         " --max-steps 20 --threads " + std::to_string(c.threads_per_rank));
    INFO(two.err);
    REQUIRE(two.code == 0);
    CHECK(two.out.find("stopped after") != std::string::npos);  // rank 0's summary, printed once
    CHECK(two.out.find("stopped after") == two.out.rfind("stopped after"));
    const auto p1 = state_params(dir / (c.name + "_1.safetensors.state"));
    const auto p2 = state_params(dir / (c.name + "_2.safetensors.state"));
    REQUIRE(p1.size() == p2.size());
    CHECK(p1 == p2);
    CHECK(test::slurp((dir / (c.name + "_1.safetensors")).string()) ==
          test::slurp((dir / (c.name + "_2.safetensors")).string()));
    auto log1 = nlohmann::json::parse(test::slurp((dir / (c.name + "_1.safetensors.log.json")).string()));
    auto log2 = nlohmann::json::parse(test::slurp((dir / (c.name + "_2.safetensors.log.json")).string()));
    REQUIRE(log1["epochs"].size() >= 2);
    for (size_t e = 0; e < log1["epochs"].size(); ++e) {
      CHECK(log1["epochs"][e]["train_loss"] == log2["epochs"][e]["train_loss"]);
      CHECK(log1["epochs"][e]["val_loss"] == log2["epochs"][e]["val_loss"]);
    }
    CHECK(log2["options"]["threads"] == shards);  // the run's shard count, as one process records it
  }
}

TEST_CASE(
    "mpi train: a run resumes under mpirun, also one begun without it, to the uninterrupted parameters") {
  require_mpirun();
  auto dir = make_corpus("mpi_resume");
  auto straight =
      test::run(train(dir, "a.safetensors", kTransformer + " --batch 8") + " --max-steps 20 --threads 2");
  INFO(straight.err);
  REQUIRE(straight.code == 0);
  // Begun under MPI, stopped at step 7 (mid-epoch), resumed under MPI.
  auto first = test::run(mpirun(2) + train(dir, "b.safetensors", kTransformer + " --batch 8") +
                         " --max-steps 7 --threads 1");
  INFO(first.err);
  REQUIRE(first.code == 0);
  auto again = test::run(mpirun(2) + cli + " train --out " + (dir / "b.safetensors").string() +
                         " --resume --max-steps 20");
  INFO(again.err);
  REQUIRE(again.code == 0);
  CHECK(state_params(dir / "a.safetensors.state") == state_params(dir / "b.safetensors.state"));
  // Begun by one process with 2 threads, resumed by 2 ranks of one thread each.
  auto solo =
      test::run(train(dir, "c.safetensors", kTransformer + " --batch 8") + " --max-steps 9 --threads 2");
  INFO(solo.err);
  REQUIRE(solo.code == 0);
  auto ranks = test::run(mpirun(2) + cli + " train --out " + (dir / "c.safetensors").string() +
                         " --resume --max-steps 20");
  INFO(ranks.err);
  REQUIRE(ranks.code == 0);
  CHECK(state_params(dir / "a.safetensors.state") == state_params(dir / "c.safetensors.state"));
  // A shard count the ranks cannot share is refused with one clear message.
  auto odd = test::run(mpirun(2) + cli + " train --out " + (dir / "c.safetensors").string() +
                       " --resume --max-steps 30 --threads 3");
  CHECK(odd.code != 0);
  auto uneven = test::run(mpirun(3) + cli + " train --out " + (dir / "c.safetensors").string() +
                          " --resume --max-steps 30");
  CHECK(uneven.code != 0);
  CHECK(uneven.err.find("2 shards, which 3 ranks cannot share evenly") != std::string::npos);
}

TEST_CASE(
    "mpi train: a rank killed with -9 ends the run with an error, it resumes to the uninterrupted "
    "parameters") {
  require_mpirun();
  auto dir = make_corpus("mpi_kill");
  const auto state = dir / "b.safetensors.state";
  // A shell records mpirun's exit code; its pid is in `pid`, mpirun is its only child.
  std::ofstream(dir / "job.sh") << mpirun(2) << train(dir, "b.safetensors", kTransformer + " --batch 8")
                                << " --max-steps 100000 --threads 1 --checkpoint-every 1 >"
                                << (dir / "out").string() << " 2>" << (dir / "err").string() << "\necho $? > "
                                << (dir / "rc").string() << "\n";
  REQUIRE(test::run("(sh " + (dir / "job.sh").string() + " >/dev/null 2>&1 & echo $! > " +
                    (dir / "pid").string() + ")")
              .code == 0);
  for (int i = 0; i < 6000 && !std::filesystem::exists(state); ++i)  // up to 60 s on a loaded machine
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  REQUIRE(std::filesystem::exists(state));
  std::string sh_pid = test::slurp((dir / "pid").string());
  sh_pid.erase(sh_pid.find_last_not_of(" \n") + 1);
  // Rank 1: the child of mpirun whose environment says so.
  const auto kill =
      test::run("for p in $(pgrep -P $(pgrep -P " + sh_pid +
                ")); do if tr '\\0' '\\n' < /proc/$p/environ | grep -qx OMPI_COMM_WORLD_RANK=1; "
                "then kill -9 $p && echo killed; fi; done");
  REQUIRE(kill.out.find("killed") != std::string::npos);
  for (int i = 0; i < 6000 && !std::filesystem::exists(dir / "rc"); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  const std::string rc = test::slurp((dir / "rc").string());
  CHECK(!rc.empty());
  CHECK(rc != "0\n");
  const std::string err = test::slurp((dir / "err").string());
  INFO(err);
  CHECK(err.find("rank 1") != std::string::npos);
  CHECK(err.find("signal 9") != std::string::npos);
  // The last state survived; the run resumes from it and goes 10 steps further.
  const long killed_at = state_step(state);
  CHECK(killed_at >= 1);
  const std::string until = " --max-steps " + std::to_string(killed_at + 10);
  auto resumed =
      test::run(mpirun(2) + cli + " train --out " + (dir / "b.safetensors").string() + " --resume" + until);
  INFO(resumed.err);
  REQUIRE(resumed.code == 0);
  auto straight =
      test::run(train(dir, "a.safetensors", kTransformer + " --batch 8") + until + " --threads 2");
  INFO(straight.err);
  REQUIRE(straight.code == 0);
  CHECK(state_params(dir / "a.safetensors.state") == state_params(state));
  CHECK(test::slurp((dir / "a.safetensors").string()) == test::slurp((dir / "b.safetensors").string()));
}

TEST_CASE(
    "mpi train: SIGTERM to mpirun stops every rank at the same step, rank 0 saves and the run resumes") {
  require_mpirun();
  auto dir = make_corpus("mpi_term");
  const auto state = dir / "b.safetensors.state";
  std::ofstream(dir / "job.sh") << mpirun(2) << train(dir, "b.safetensors", kTransformer + " --batch 8")
                                << " --epochs 100000 --patience 100000 --threads 1 --checkpoint-every 1 >"
                                << (dir / "out").string() << " 2>" << (dir / "err").string() << "\necho $? > "
                                << (dir / "rc").string() << "\n";
  REQUIRE(test::run("(sh " + (dir / "job.sh").string() + " >/dev/null 2>&1 & echo $! > " +
                    (dir / "pid").string() + ")")
              .code == 0);
  for (int i = 0; i < 6000 && !std::filesystem::exists(state); ++i)  // up to 60 s on a loaded machine
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  REQUIRE(std::filesystem::exists(state));
  std::string sh_pid = test::slurp((dir / "pid").string());
  sh_pid.erase(sh_pid.find_last_not_of(" \n") + 1);
  test::run("kill -TERM $(pgrep -P " + sh_pid + ")");  // mpirun, the job shell's child; it forwards SIGTERM
  for (int i = 0; i < 6000 && !std::filesystem::exists(dir / "rc"); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  CHECK(test::slurp((dir / "rc").string()) == "1\n");
  CHECK(test::slurp((dir / "err").string()).find("--resume") != std::string::npos);
  CHECK(test::slurp((dir / "out").string()).find("stopped after") != std::string::npos);
  const auto log = nlohmann::json::parse(test::slurp((dir / "b.safetensors.log.json").string()));
  CHECK(log["status"].get<std::string>().find("interrupted") != std::string::npos);
  // The saved state is the stop step's: 5 more steps under MPI equal one process's straight run.
  const long stopped_at = state_step(state);
  CHECK(log["steps"] == stopped_at);
  const std::string until = " --max-steps " + std::to_string(stopped_at + 5);
  auto resumed =
      test::run(mpirun(2) + cli + " train --out " + (dir / "b.safetensors").string() + " --resume" + until);
  INFO(resumed.err);
  REQUIRE(resumed.code == 0);
  auto straight = test::run(train(dir, "a.safetensors", kTransformer + " --batch 8") + until +
                            " --threads 2" + " --epochs 100000 --patience 100000");
  INFO(straight.err);
  REQUIRE(straight.code == 0);
  CHECK(state_params(dir / "a.safetensors.state") == state_params(state));
}

namespace {
// A SYNTHETIC demo corpus (espeak-ng speech, rule-based ground truth, its sources kept) of 3 voices
// x 3 prompts in DIR/demo.
void make_demo_corpus(const std::filesystem::path& dir) {
  {
    std::ofstream f(dir / "prompts.data");
    f << "( arctic_a0001 \"Author of the danger trail, Philip Steels, etc.\" )\n"
      << "( arctic_a0002 \"Not at this particular case, Tom, apologized Whittemore.\" )\n"
      << "( arctic_a0003 \"For the twentieth time that evening the two men shook hands.\" )\n";
  }
  auto demo = test::run(cli + " corpus demo -o " + (dir / "demo").string() + " --voices 3 --prompts-file " +
                        (dir / "prompts.data").string() + " --jobs 2");
  INFO(demo.err);
  REQUIRE(demo.code == 0);
}

// The files of a corpus folder, name -> bytes.
std::map<std::string, std::string> folder_bytes(const std::filesystem::path& dir) {
  std::map<std::string, std::string> out;
  for (const auto& f : std::filesystem::recursive_directory_iterator(dir))
    if (f.is_regular_file())
      out[std::filesystem::relative(f.path(), dir).string()] = test::slurp(f.path().string());
  return out;
}
}  // namespace

TEST_CASE(
    "mpi corpus build: 2 ranks write the corpus of one process, byte for byte, a broken recording included") {
  require_mpirun();
  const auto dir = test::scratch("mpi_corpus_build");
  make_demo_corpus(dir);  // its sources: speech, word timings and ground truth per recording
  // The list, plus one recording whose OpenFace file is not a CSV.
  auto list = nlohmann::json::parse(test::slurp((dir / "demo" / "source" / "recordings.json").string()));
  REQUIRE(list["recordings"].size() == 9);
  for (auto& r : list["recordings"])
    for (const char* k : {"audio", "words", "openface"})
      r[k] = (dir / "demo" / "source" / r[k].get<std::string>()).string();
  auto broken = list["recordings"][4];
  broken["id"] = "broken";
  broken["openface"] = (dir / "broken.csv").string();
  std::ofstream(dir / "broken.csv") << "not a csv\n";
  list["recordings"].insert(list["recordings"].begin() + 5, broken);
  std::ofstream(dir / "list.json") << list.dump(1);

  const std::string build =
      cli + " corpus build --list " + (dir / "list.json").string() + " --threads 1 --out ";
  auto one = test::run(build + (dir / "one").string());
  INFO(one.err);
  REQUIRE(one.code == 0);
  auto two = test::run(mpirun(2) + build + (dir / "two").string());
  INFO(two.err);
  REQUIRE(two.code == 0);
  // The summary and the skipped recording are printed by rank 0 alone, once.
  CHECK(two.out.find("9 recordings built, 0 reused, 1 failed") != std::string::npos);
  CHECK(two.out.find("recordings built") == two.out.rfind("recordings built"));
  CHECK(two.err.find("skipped recording broken") == two.err.rfind("skipped recording broken"));
  const auto a = folder_bytes(dir / "one"), b = folder_bytes(dir / "two");
  CHECK(a.size() == 10);  // the manifest and 9 recordings
  REQUIRE(a.size() == b.size());
  for (const auto& [name, bytes] : a) {
    CAPTURE(name);
    REQUIRE(b.count(name) == 1);
    CHECK(bytes == b.at(name));
  }
  // Incremental under MPI too: nothing changed, every recording is reused.
  auto again = test::run(mpirun(2) + build + (dir / "two").string());
  INFO(again.err);
  REQUIRE(again.code == 0);
  CHECK(again.out.find("0 recordings built, 9 reused, 1 failed") != std::string::npos);
  CHECK(folder_bytes(dir / "two") == a);
}

TEST_CASE("mpi eval: 2 ranks write the reports of one process, byte for byte, the ceiling included") {
  require_mpirun();
  const auto dir = test::scratch("mpi_eval");
  make_demo_corpus(dir);
  // An autoregressive transformer (init-model) and an LSTM baseline with the demo corpus's data keys.
  const auto corpus = Corpus::open(dir / "demo");
  const auto& cc = corpus.config();
  {
    nlohmann::json cfg = {{"d_model", 8},
                          {"n_heads", 2},
                          {"d_ff", 16},
                          {"enc_layers", 1},
                          {"cmam_layers", 1},
                          {"dec_layers", 1},
                          {"bins", cc.bins},
                          {"f0_frames_per_word", cc.f0_frames_per_word},
                          {"text_dim", cc.text_dim},
                          {"max_frames", cc.max_frames},
                          {"max_words", cc.max_words}};
    std::ofstream(dir / "tiny.json") << cfg.dump();
  }
  auto r = test::run(cli + " init-model -o " + (dir / "tr.safetensors").string() + " --config " +
                     (dir / "tiny.json").string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  LstmConfig lc;
  lc.enc_units = {6}, lc.dec_units = {6};
  lc.bins = cc.bins, lc.f0_frames_per_word = cc.f0_frames_per_word, lc.text_dim = cc.text_dim;
  lc.max_frames = cc.max_frames, lc.max_words = cc.max_words;
  LstmModel(lc, 3).save(dir / "lstm.safetensors");
  // Every IPU in batches of 2: the passes have several batches to share.
  const std::string eval =
      cli + " eval --corpus " + (dir / "demo").string() + " --model tr=" + (dir / "tr.safetensors").string() +
      " --model lstm=" + (dir / "lstm.safetensors").string() +
      " --split all --batch 2 --threads 1 --bootstrap 20 --ceiling-draws 2 --sample 1 --no-plots -o ";
  auto one = test::run(eval + (dir / "one").string());
  INFO(one.err);
  REQUIRE(one.code == 0);
  auto two = test::run(mpirun(2) + eval + (dir / "two").string());
  INFO(two.err);
  REQUIRE(two.code == 0);
  CHECK(two.err.find("result rows") == two.err.rfind("result rows"));  // rank 0 alone reports
  const auto json = nlohmann::json::parse(test::slurp((dir / "one" / "eval.json").string()));
  CHECK(json["meta"]["splits"]["all"]["ceiling"]["available"] == true);
  CHECK(json["meta"]["splits"]["all"]["test_ipus"].get<int>() >= 6);
  for (const char* f : {"eval.json", "eval.csv", "eval.md"}) {
    CAPTURE(f);
    const std::string a = test::slurp((dir / "one" / f).string());
    CHECK(a.size() > 100);
    CHECK(a == test::slurp((dir / "two" / f).string()));
  }
}
