// The trainer on a small synthetic corpus: validation loss falls, runs are deterministic, and a
// stopped run resumes to exactly the parameters of an uninterrupted one.
#include <doctest/doctest.h>

#include <atomic>

#include "shared_data.hpp"
#include "small_corpus.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/train/lstm_model.hpp"
#include "upperface/train/trainer.hpp"
#include "upperface/train/transformer_model.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
std::filesystem::path small_corpus(const std::string& name, int ipus_per_recording = 10) {
  auto dir = test::scratch(name);
  // synthetic data: 3 speakers x 2 recordings x ipus_per_recording IPUs
  test::write_small_corpus(dir / "corpus", ipus_per_recording);
  return dir;
}
TrainOptions tiny_options(const std::filesystem::path& dir) {
  TrainOptions o;
  o.corpus = dir / "corpus";
  o.out = dir / "m.safetensors";
  o.batch = 8;
  o.threads = 2;
  o.enc_units = {8, 6};
  o.dec_units = {8, 6};
  o.lr = 3e-3;
  o.epochs = 2;
  o.checkpoint_every = 2;
  return o;
}
// Trains with `o` after measuring the validation loss of the untrained model (same seed, same init).
struct Learned {
  Corpus corpus;
  std::vector<IpuRef> val;
  double before;
  TrainResult res;
  std::vector<EpochLog> logs;
};
Learned train_and_compare(const TrainOptions& o) {
  Learned l{Corpus::open(o.corpus), {}, 0.0, {}, {}};
  l.val = l.corpus.split("sd").val;
  Rng r(0);
  l.before = make_model(o, l.corpus.config())->forward_backward(l.corpus.make_batch(l.val), false, r);
  l.res = run_training(o, Progress{}, [&](const EpochLog& e) { l.logs.push_back(e); });
  CHECK(l.res.finished);
  return l;
}
std::vector<float> state_params(const std::filesystem::path& state) {
  return load_state_model(state)->params();
}
}  // namespace

TEST_CASE("trainer: a short run lowers the validation loss and keeps the best checkpoint") {
  auto dir = small_corpus("trainer_learns", 20);
  auto o = tiny_options(dir);
  o.epochs = 12;
  o.patience = 12;
  o.lr = 1e-2;
  const Learned l = train_and_compare(o);
  const auto& [corpus, val, before, res, logs] = l;
  Rng r(0);
  REQUIRE(logs.size() == 12);
  MESSAGE("synthetic data: val loss " << before << " -> " << res.best_val_loss);
  CHECK(res.best_val_loss < before - 0.15);
  CHECK(logs.back().train_loss < logs.front().train_loss);
  // The best checkpoint on disk gives the best validation loss.
  auto best = LstmModel::load(o.out);
  CHECK(best->forward_backward(corpus.make_batch(val), false, r) ==
        doctest::Approx(res.best_val_loss).epsilon(1e-5));
  CHECK(std::filesystem::exists(o.log_path()));
}

TEST_CASE("trainer: the same seed gives the same parameters - a stopped run resumes bit for bit") {
  auto dir = small_corpus("trainer_resume");
  // 48 training IPUs / batch 8 = 6 steps per epoch: 9 steps cross an epoch boundary (and a validation).
  auto a = tiny_options(dir);
  a.out = dir / "a.safetensors";
  a.max_steps = 9;
  auto ra = run_training(a, Progress{});
  CHECK_FALSE(ra.finished);
  CHECK(ra.steps == 9);

  auto b = tiny_options(dir);
  b.out = dir / "b.safetensors";
  b.max_steps = 4;
  CHECK(run_training(b, Progress{}).steps == 4);
  b.resume = true;
  b.max_steps = 9;
  auto rb = run_training(b, Progress{});
  CHECK(rb.steps == 9);
  CHECK(state_params(a.state_path()) == state_params(b.state_path()));

  // Stopped through the Progress stop flag (what Ctrl-C sets) after 3 steps, then resumed.
  auto c = tiny_options(dir);
  c.out = dir / "c.safetensors";
  std::atomic<bool> stop{false};
  int calls = 0;
  Progress p{[&](long, long, std::string_view) {
               if (++calls == 3) stop = true;
             },
             &stop};
  auto rc = run_training(c, p);
  CHECK_FALSE(rc.finished);
  CHECK(rc.stop_reason == "interrupted");
  CHECK(rc.steps == 3);
  c.resume = true;
  c.max_steps = 9;
  run_training(c, Progress{});
  CHECK(state_params(a.state_path()) == state_params(c.state_path()));

  // Another seed gives other parameters.
  auto d = tiny_options(dir);
  d.out = dir / "d.safetensors";
  d.seed = 2;
  d.max_steps = 9;
  run_training(d, Progress{});
  CHECK(state_params(a.state_path()) != state_params(d.state_path()));
}

TEST_CASE("trainer: bad options and mismatched resumes are refused clearly") {
  auto dir = small_corpus("trainer_bad");
  auto o = tiny_options(dir);
  o.ablate = {"cmam"};
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}), doctest::Contains("transformer only"), UsageError);
  o.ablate = {"nose"};
  CHECK_THROWS_AS(run_training(o, Progress{}), UsageError);
  o.ablate = {};
  o.arch = "transformer";
  o.d_model = 10;
  o.n_heads = 3;
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}), doctest::Contains("not a multiple of n_heads"),
                       UsageError);
  o.arch = "gru";
  CHECK_THROWS_AS(run_training(o, Progress{}), UsageError);
  o.arch = "lstm";
  o.resume = true;
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}), doctest::Contains("no training state"), FileError);
  o.resume = false;
  o.max_steps = 1;
  run_training(o, Progress{});
  o.resume = true;
  o.batch = 4;
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}),
                       doctest::Contains("--batch is 4 but the run began with 8"), FileError);
  o.batch = 8;
  o.split = "si";
  CHECK_THROWS_AS(run_training(o, Progress{}), FileError);
  o.corpus = dir / "missing";
  CHECK_THROWS_WITH_AS(run_training(o, Progress{}), doctest::Contains("manifest.json is missing"), FileError);
  // The stored run options come back for --resume.
  auto back = read_state_options(o.state_path());
  CHECK(back.batch == 8);
  CHECK(back.enc_units == std::vector<int>{8, 6});
}

TEST_CASE("trainer: speech and text ablations train") {
  auto dir = small_corpus("trainer_ablate");
  for (const char* a : {"speech", "text"}) {
    auto o = tiny_options(dir);
    o.out = dir / (std::string(a) + ".safetensors");
    o.ablate = {a};
    o.epochs = 1;
    auto r = run_training(o, Progress{});
    CHECK(r.finished);
    auto m = LstmModel::load(o.out);
    CHECK(m->config()["ablate"] == nlohmann::json::array({a}));
  }
}

namespace {
TrainOptions tiny_transformer(const std::filesystem::path& dir) {
  auto o = tiny_options(dir);
  o.arch = "transformer";
  o.d_model = 16;
  o.n_heads = 2;
  o.d_ff = 24;
  o.enc_layers = o.cmam_layers = o.dec_layers = 1;
  o.warmup = 10;
  o.lr_scale = 0.3;
  return o;
}
}  // namespace

TEST_CASE("trainer: a short transformer run lowers the validation loss - its checkpoint is a Model") {
  auto dir = small_corpus("trainer_tf_learns", 20);
  auto o = tiny_transformer(dir);
  o.epochs = 12;
  o.patience = 12;
  const Learned l = train_and_compare(o);
  const auto& [corpus, val, before, res, logs] = l;
  Rng r(0);
  MESSAGE("synthetic data, transformer: val loss " << before << " -> " << res.best_val_loss);
  CHECK(res.best_val_loss < before - 0.1);
  // The inference core reads the checkpoint and computes the same validation loss.
  const Model best = Model::load(o.out);
  CHECK(best.config().d_model == 16);
  auto tm = TransformerModel::load(o.out);
  CHECK(tm->forward_backward(corpus.make_batch(val), false, r) ==
        doctest::Approx(res.best_val_loss).epsilon(1e-5));
}

TEST_CASE("trainer: a stopped transformer run resumes bit for bit") {
  auto dir = small_corpus("trainer_tf_resume");
  auto a = tiny_transformer(dir);
  a.out = dir / "a.safetensors";
  a.max_steps = 8;  // 6 steps per epoch: crosses an epoch end
  CHECK(run_training(a, Progress{}).steps == 8);
  auto b = tiny_transformer(dir);
  b.out = dir / "b.safetensors";
  b.max_steps = 3;
  CHECK(run_training(b, Progress{}).steps == 3);
  b.resume = true;
  b.max_steps = 8;
  CHECK(run_training(b, Progress{}).steps == 8);
  CHECK(state_params(a.state_path()) == state_params(b.state_path()));
  CHECK(read_state_options(b.state_path()).d_model == 16);
}

TEST_CASE("trainer: transformer ablations train and their checkpoints say so") {
  auto dir = small_corpus("trainer_tf_ablate");
  for (const char* a : {"speech", "text", "cmam", "aur"}) {
    CAPTURE(a);
    auto o = tiny_transformer(dir);
    o.out = dir / (std::string(a) + ".safetensors");
    o.ablate = {a};
    o.epochs = 1;
    CHECK(run_training(o, Progress{}).finished);
    const Model m = Model::load(o.out);
    CHECK(m.config().ablations() == std::vector<std::string>{a});
    CHECK(m.config().to_json()["ablate"] == nlohmann::json::array({a}));
  }
}
