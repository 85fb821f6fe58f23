// `upperface train` and `upperface corpus` run as a user would: training on a small synthetic
// corpus, kill -9 and resume to the same parameters, SIGTERM stop, and clear errors.
#include <doctest/doctest.h>

#include <chrono>
#include <fstream>
#include <thread>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "small_corpus.hpp"
#include "upperface/train/corpus.hpp"
#include "upperface/train/trainer.hpp"

using namespace upperface::train;

namespace {
const std::string cli = UPPERFACE_CLI;

std::filesystem::path make_corpus(const std::string& name) {
  auto dir = test::scratch(name);
  // synthetic data: 3 speakers x 2 recordings x 10 IPUs
  test::write_small_corpus(dir / "corpus");
  return dir;
}
std::string tiny(const std::filesystem::path& dir, const std::string& out) {
  return cli + " train --corpus " + (dir / "corpus").string() + " --out " + (dir / out).string() +
         " --batch 8 --enc-units 8,6 --dec-units 8,6 --threads 2";
}
}  // namespace

TEST_CASE("train CLI: trains / writes the best model / the state and a JSON log - labels synthetic data") {
  auto dir = make_corpus("cli_train");
  auto r = test::run(tiny(dir, "m.safetensors") + " --epochs 2");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.out.find("[synthetic data]") != std::string::npos);
  CHECK(r.err.find("epoch 2") != std::string::npos);
  CHECK(std::filesystem::exists(dir / "m.safetensors"));
  auto log = nlohmann::json::parse(test::slurp((dir / "m.safetensors.log.json").string()));
  CHECK(log["epochs"].size() == 2);
  CHECK(log["synthetic_data"] == true);
  CHECK(log["epochs"][1]["val_loss"].get<double>() > 0);

  auto info = test::run(cli + " corpus info " + (dir / "corpus").string());
  REQUIRE(info.code == 0);
  auto j = nlohmann::json::parse(info.out);
  CHECK(j["ipus"] == 60);
  CHECK(j["splits"]["sd"]["train"] == 48);
  CHECK(j["synthetic"] == true);
}

TEST_CASE("train CLI: --keep-epochs keeps every epoch's model, --out the best one or with --select last the last") {
  auto dir = make_corpus("cli_keep_epochs");
  auto r = test::run(tiny(dir, "m.safetensors") + " --epochs 3 --keep-epochs");
  INFO(r.err);
  REQUIRE(r.code == 0);
  auto log = nlohmann::json::parse(test::slurp((dir / "m.safetensors.log.json").string()));
  REQUIRE(log["epochs"].size() == 3);
  const int best = log["best_epoch"];
  for (int e = 1; e <= 3; ++e) {
    const auto p = dir / ("m.epoch" + std::to_string(e) + ".safetensors");
    REQUIRE(std::filesystem::exists(p));
    const bool same = test::slurp(p.string()) == test::slurp((dir / "m.safetensors").string());
    CHECK(same == (e == best));  // each epoch's own parameters; the best is byte-identical to --out
  }
  // --select last: --out is the last epoch's model, whichever had the lowest validation loss.
  auto last = test::run(tiny(dir, "l.safetensors") + " --epochs 3 --keep-epochs --select last");
  INFO(last.err);
  REQUIRE(last.code == 0);
  CHECK(last.out.find("the last epoch's model") != std::string::npos);
  CHECK(test::slurp((dir / "l.safetensors").string()) == test::slurp((dir / "l.epoch3.safetensors").string()));
  CHECK(test::slurp((dir / "l.epoch3.safetensors").string()) == test::slurp((dir / "m.epoch3.safetensors").string()));
  CHECK(test::run(tiny(dir, "x.safetensors") + " --epochs 1 --select worst").code == 2);
  // Without the option, no epoch files.
  auto plain = test::run(tiny(dir, "n.safetensors") + " --epochs 1");
  REQUIRE(plain.code == 0);
  CHECK(!std::filesystem::exists(dir / "n.epoch1.safetensors"));
}

namespace {
// Trains 30 steps straight, and again killed with -9 mid-run then resumed: both end with the same state.
void kill_and_resume(const std::string& name, const std::string& arch_args) {
  auto dir = make_corpus(name);
  auto tiny = [&](const std::filesystem::path& d, const std::string& out) {
    return ::tiny(d, out) + arch_args;
  };
  // 30 steps straight (48 training IPUs / 8 = 6 steps per epoch: five epochs and validations).
  auto straight = test::run(tiny(dir, "a.safetensors") + " --epochs 50 --patience 50 --max-steps 30");
  INFO(straight.err);
  REQUIRE(straight.code == 0);

  const auto state = dir / "b.safetensors.state";
  const std::string bg =
      tiny(dir, "b.safetensors") + " --epochs 50 --patience 50 --max-steps 30 --checkpoint-every 1";
  REQUIRE(test::run("(" + bg + " >/dev/null 2>&1 & echo $! > " + (dir / "pid").string() + ")").code == 0);
  const std::string pid = test::slurp((dir / "pid").string());
  for (int i = 0; i < 6000 && !std::filesystem::exists(state); ++i)  // up to 60 s on a loaded machine
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  REQUIRE(std::filesystem::exists(state));
  test::run("kill -9 " + pid);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  CHECK(read_state_options(state).batch == 8);  // a readable state survived the kill
  auto resumed =
      test::run(cli + " train --out " + (dir / "b.safetensors").string() + " --resume --max-steps 30");
  INFO(resumed.err);
  REQUIRE(resumed.code == 0);
  CHECK(load_state_model(dir / "a.safetensors.state")->params() == load_state_model(state)->params());
  // The best checkpoints agree too.
  CHECK(test::slurp((dir / "a.safetensors").string()) == test::slurp((dir / "b.safetensors").string()));
}
}  // namespace

TEST_CASE("train CLI: killed with -9 mid-run / resumed / ends with the parameters of an uninterrupted run") {
  kill_and_resume("cli_kill", "");
}

TEST_CASE("train CLI: a transformer run killed with -9 resumes to the parameters of an uninterrupted run") {
  kill_and_resume("cli_kill_tf",
                  " --arch transformer --d-model 16 --heads 2 --d-ff 24 --layers 1,1,1 --warmup 10");
}

TEST_CASE("train CLI: a frame-decoder run with --frame-text resumes from --out and --resume alone") {
  kill_and_resume("cli_kill_fd",
                  " --arch transformer --d-model 16 --heads 2 --d-ff 24 --layers 1,1,1 --warmup 10"
                  " --extension frame_decoder --frame-channels 8 --frame-layers 1 --frame-words 3 --frame-text");
}

TEST_CASE("train CLI: a run with the text read at rank 2 resumes to the parameters of an uninterrupted run") {
  kill_and_resume("cli_kill_rank",
                  " --arch transformer --d-model 16 --heads 2 --d-ff 24 --layers 1,1,1 --warmup 10"
                  " --extension frame_decoder --frame-channels 8 --frame-layers 1 --frame-text --text-rank 2");
}

TEST_CASE("train CLI: SIGTERM saves the state and exits 1 with a resume hint") {
  auto dir = make_corpus("cli_term");
  const auto state = dir / "c.safetensors.state";
  const std::string bg = tiny(dir, "c.safetensors") + " --epochs 1000 --patience 1000 --checkpoint-every 1";
  // A shell records the exit code; its pid is in `pid`, upperface is its only child.
  std::ofstream(dir / "job.sh") << bg << " >" << (dir / "out").string() << " 2>" << (dir / "err").string()
                                << "\necho $? > " << (dir / "rc").string() << "\n";
  REQUIRE(test::run("(sh " + (dir / "job.sh").string() + " >/dev/null 2>&1 & echo $! > " +
                    (dir / "pid").string() + ")")
              .code == 0);
  for (int i = 0; i < 6000 && !std::filesystem::exists(state); ++i)  // up to 60 s on a loaded machine
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  REQUIRE(std::filesystem::exists(state));
  std::string sh_pid = test::slurp((dir / "pid").string());
  sh_pid.erase(sh_pid.find_last_not_of(" \n") + 1);
  test::run("kill -TERM $(pgrep -P " + sh_pid + ")");  // upperface, the job shell's child
  for (int i = 0; i < 500 && !std::filesystem::exists(dir / "rc"); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  CHECK(test::slurp((dir / "rc").string()) == "1\n");
  CHECK(test::slurp((dir / "err").string()).find("--resume") != std::string::npos);
  CHECK(test::slurp((dir / "out").string()).find("stopped") != std::string::npos);
}

TEST_CASE("train and corpus CLI: bad inputs give one clear error and the right exit code") {
  auto dir = make_corpus("cli_bad");
  auto r = test::run(cli + " train --corpus " + (dir / "nope").string() + " --out " +
                     (dir / "m.safetensors").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("manifest.json is missing") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --ablate cmam");
  CHECK(r.code == 2);
  CHECK(r.err.find("transformer only") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --memory-variance 1");  // the LSTM has no CMAM memory
  CHECK(r.code == 2);
  CHECK(r.err.find("--memory-variance applies to the transformer only") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --memory-variance -1");
  CHECK(r.code == 2);
  r = test::run(tiny(dir, "m.safetensors") + " --text-noise 0.3");  // the LSTM has none
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-noise applies to the transformer only") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --text-noise -0.1");
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-noise must be in [0, 10]") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --text-swap 0.5");  // the LSTM has no text stream to swap
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-swap applies to the transformer only") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --text-swap 1.5");
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-swap must be in [0, 1]") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --text-swap 0.5 --text-swap-k 0");
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-swap-k must be in [1, 100]") != std::string::npos);
  // This corpus's text does not come from the built-in table, so it has no neighbours to draw.
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --text-swap 0.5");
  CHECK(r.code == 1);
  CHECK(r.err.find("not the table 'wink-glove-100d-50k'") != std::string::npos);
  CHECK(r.err.find("corpus") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --text-rank 2");
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-rank applies to the transformer only") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --text-rank 4");  // text_dim 4
  CHECK(r.code == 2);
  CHECK(r.err.find("--text-rank must be in [1, 3]") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --heads 3");
  CHECK(r.code == 2);
  CHECK(r.err.find("not a multiple of n_heads") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --arch transformer --layers 1,1");
  CHECK(r.code == 2);
  CHECK(r.err.find("--layers needs three counts") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --enc-units 8,x");
  CHECK(r.code == 2);
  r = test::run(cli + " train --out " + (dir / "z.safetensors").string() + " --resume");
  CHECK(r.code == 1);
  CHECK(r.err.find("no training state") != std::string::npos);
  r = test::run(tiny(dir, "m.safetensors") + " --split si --epochs 1");
  CHECK(r.code == 0);  // three speakers: one validation, one test, one training speaker
  r = test::run(cli + " train --help");
  CHECK(r.code == 0);
  CHECK(r.out.find("--resume") != std::string::npos);

  std::ofstream(dir / "list.json") << "{\"recordings\": [{\"speaker\": \"a\", \"id\": \"x\"}]}";
  r = test::run(cli + " corpus build --list " + (dir / "list.json").string() + " --out " +
                (dir / "c2").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("list.json: recording 1 has no \"audio\"") != std::string::npos);
  r = test::run(cli + " corpus frobnicate");
  CHECK(r.code == 2);
  r = test::run(cli + " corpus build --out x");
  CHECK(r.code == 2);
}
