// The model commands as a user runs them: infer-tensors reproduces the PyTorch fixture, init-model
// writes a loadable checkpoint, and bad input gets exit codes 1/2 with one clear message.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "app/run.hpp"
#include "shared_data.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/model.hpp"
#include "upperface/nn/kv_cache.hpp"

namespace {
std::string cli() { return std::string(UPPERFACE_CLI); }
}  // namespace

TEST_CASE("infer-tensors on the parity fixture writes memory, logits, loss and greedy that match PyTorch") {
  REQUIRE_SHARED("fixtures/parity/small/inputs.safetensors");
  const auto dir = test::scratch("infer_tensors");
  const auto fx = test::shared("fixtures/parity/small");
  const auto out = dir / "out.safetensors";
  auto r = test::run(cli() + " infer-tensors --model " + (fx / "model.safetensors").string() + " --inputs " +
                     (fx / "inputs.safetensors").string() + " -o " + out.string());
  REQUIRE(r.code == 0);
  const auto got = upperface::SafeTensors::read(out);
  const auto want = upperface::SafeTensors::read(fx / "expected.safetensors");
  const auto inputs = upperface::SafeTensors::read(fx / "inputs.safetensors");
  REQUIRE(got.at("logits").shape == want.at("logits").shape);
  REQUIRE(got.at("memory").shape == want.at("memory").shape);
  // Memory on real words and logits on real frames, value by value, as the core parity test does.
  const auto wm = inputs.floats("word_mask"), frm = inputs.floats("frame_mask");
  const auto& ms = want.at("memory").shape;  // [B, W, d]
  const auto gm = got.floats("memory"), em = want.floats("memory");
  double max_mem = 0;
  for (int64_t b = 0; b < ms[0]; ++b)
    for (int64_t w = 0; w < ms[1]; ++w)
      if (wm[size_t(b * ms[1] + w)] > 0.5f)
        for (int64_t i = 0; i < ms[2]; ++i) {
          const size_t k = size_t((b * ms[1] + w) * ms[2] + i);
          max_mem = std::max(max_mem, double(std::abs(gm[k] - em[k])));
        }
  CHECK(max_mem <= 1e-4);
  const auto& ls = want.at("logits").shape;  // [B, C, T, V]
  const auto gl = got.floats("logits"), el = want.floats("logits");
  double max_lg = 0;
  long compared = 0;
  for (int64_t b = 0; b < ls[0]; ++b)
    for (int64_t c = 0; c < ls[1]; ++c)
      for (int64_t t = 0; t < ls[2]; ++t)
        if (frm[size_t(b * ls[2] + t)] > 0.5f)
          for (int64_t v = 0; v < ls[3]; ++v, ++compared) {
            const size_t k = size_t(((b * ls[1] + c) * ls[2] + t) * ls[3] + v);
            max_lg = std::max(max_lg, double(std::abs(gl[k] - el[k])));
          }
  CHECK(compared > 0);
  CHECK(max_lg <= 1e-4);
  CHECK(std::abs(got.floats("loss")[0] - want.floats("loss")[0]) <= 1e-4 * std::abs(want.floats("loss")[0]));
  // Greedy tokens on real frames, exactly.
  const auto g = got.ints("greedy"), e = want.ints("greedy");
  const auto fm = inputs.floats("frame_mask");
  const auto& sh = want.at("greedy").shape;  // [B, 9, T]
  long diff = 0;
  for (int64_t b = 0; b < sh[0]; ++b)
    for (int64_t c = 0; c < sh[1]; ++c)
      for (int64_t t = 0; t < sh[2]; ++t)
        if (fm[size_t(b * sh[2] + t)] > 0.5f)
          diff += g[size_t((b * sh[1] + c) * sh[2] + t)] != e[size_t((b * sh[1] + c) * sh[2] + t)];
  CHECK(diff == 0);
}

TEST_CASE("infer-tensors: usage errors exit 2, bad files exit 1 naming the file") {
  const auto dir = test::scratch("infer_tensors_bad");
  auto r = test::run(cli() + " infer-tensors --inputs x -o y");
  CHECK(r.code == 2);
  CHECK(r.err.find("--model") != std::string::npos);
  r = test::run(cli() + " infer-tensors --model " + (dir / "nope.safetensors").string() + " --inputs x -o y");
  CHECK(r.code == 1);
  CHECK(r.err.find("nope.safetensors: no such file") != std::string::npos);
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  // Inputs of the wrong config: the default model reads the fixture inputs (text_dim 24) and refuses.
  r = test::run(cli() + " init-model -o " + (dir / "default.safetensors").string());
  REQUIRE(r.code == 0);
  r = test::run(cli() + " infer-tensors --model " + (dir / "default.safetensors").string() + " --inputs " +
                test::shared("fixtures/parity/small/inputs.safetensors").string() + " -o " +
                (dir / "o.safetensors").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("f0: got [3,9,20], expected [3,9,100] (batch, words, f0_frames_per_word)") !=
        std::string::npos);
}

TEST_CASE("init-model writes a checkpoint with the requested config and dtype") {
  const auto dir = test::scratch("init_model");
  const auto cfg = dir / "cfg.json";
  {
    std::ofstream f(cfg);
    f << R"({"d_model": 32, "n_heads": 2, "dec_layers": 1, "bins": 16})";
  }
  auto r = test::run(cli() + " init-model -o " + (dir / "m.safetensors").string() + " --config " +
                     cfg.string() + " --text-dim 300 --text-embedding precomputed --dtype BF16");
  REQUIRE(r.code == 0);
  const auto m = upperface::Model::load(dir / "m.safetensors");
  CHECK(m.config().d_model == 32);
  CHECK(m.config().text_dim == 300);
  CHECK(m.config().text_embedding == "precomputed");
  CHECK(upperface::SafeTensors::read(dir / "m.safetensors").at("text_proj.weight").dtype ==
        upperface::DType::BF16);
  r = test::run(cli() + " init-model -o " + (dir / "x.safetensors").string() + " --dtype F64");
  CHECK(r.code == 2);
  {
    std::ofstream f(cfg);
    f << R"({"n_heads": 5})";
  }
  r = test::run(cli() + " init-model -o " + (dir / "x.safetensors").string() + " --config " + cfg.string());
  CHECK(r.code == 1);
  CHECK(r.err.find("not a multiple of n_heads") != std::string::npos);
}

TEST_CASE("predict on a session of the MFA recording writes OpenFace columns and records the prediction") {
  REQUIRE_SHARED("data/speech/mfa/cold_corpus.wav");
  const auto dir = test::scratch("predict_session");
  const auto model = dir / "m.safetensors";
  auto r = test::run(cli() + " init-model -o " + model.string() +
                     " --text-dim 100 --text-embedding wink-glove-100d-50k --seed 3");
  REQUIRE(r.code == 0);
  const auto session = dir / "cold.session.json";
  {
    std::ofstream f(session);
    f << nlohmann::json{{"format", "upperface-session"},
                        {"version", 1},
                        {"audio", test::shared("data/speech/mfa/cold_corpus.wav").string()},
                        {"words",
                         {{"path", test::shared("data/speech/mfa/cold_corpus.TextGrid").string()},
                          {"tier", "words"}}}}
             .dump();
  }
  r = test::run(cli() + " predict " + session.string() + " --model " + model.string());
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto csv = dir / "cold.session.greedy.csv";
  REQUIRE(std::filesystem::exists(csv));
  const std::string text = test::slurp(csv.string());
  CHECK(text.rfind("frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz", 0) ==
        0);
  const auto js = nlohmann::json::parse(test::slurp(session.string()));
  REQUIRE(js.contains("predictions"));
  CHECK(js["predictions"][0]["name"] == "greedy");
  CHECK(js["predictions"][0]["decoding"]["mode"] == "greedy");
  // The model's distribution over bins beside the CSV (the viewer's heat strip).
  CHECK(test::slurp((dir / "cold.session.greedy.probs.safetensors").string())
            .find("upperface-bin-probabilities") != std::string::npos);
  // An input dropped: recorded in the session, and the curves differ.
  r = test::run(cli() + " predict " + session.string() + " --model " + model.string() +
                " --drop text --name nt");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(test::slurp((dir / "cold.session.nt.csv").string()) != text);
  CHECK(nlohmann::json::parse(test::slurp(session.string()))["predictions"][1]["decoding"]["dropped"][0] ==
        "text");
  CHECK(
      test::run(cli() + " predict " + session.string() + " --model " + model.string() + " --drop f0").code ==
      2);
  // Sampling, reproducible from its seed, recorded under another name.
  const std::string samp = " predict " + session.string() + " --model " + model.string() +
                           " --sample --top-p 0.9 --seed 5 --name s";
  REQUIRE(test::run(cli() + samp).code == 0);
  const std::string first = test::slurp((dir / "cold.session.s.csv").string());
  REQUIRE(test::run(cli() + samp + " --threads 1").code == 0);
  CHECK(test::slurp((dir / "cold.session.s.csv").string()) == first);
  CHECK(nlohmann::json::parse(test::slurp(session.string()))["predictions"].size() == 3);
  // A model expecting 768-d vectors refuses the built-in 100-d table.
  REQUIRE(test::run(cli() + " init-model -o " + (dir / "m768.safetensors").string()).code == 0);
  r = test::run(cli() + " predict " + session.string() + " --model " + (dir / "m768.safetensors").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("expects text_dim 768") != std::string::npos);
  r = test::run(cli() + " predict --audio x.wav --model " + model.string());
  CHECK(r.code == 2);
}

TEST_CASE("bench --only model --quick reports the model's speed and memory keys") {
  auto r = test::run(cli() + " bench --only model --quick --json");
  REQUIRE(r.code == 0);
  const auto j = nlohmann::json::parse(r.out);
  for (const char* k :
       {"forward_ipu_ms", "decode_ipu_ms", "decode_naive_ipu_ms", "decode_speedup_vs_naive",
        "utterance_realtime_factor", "model_long_utterance_peak_rss_beyond_weights_mb", "decode_ipu_f32_ms",
        "decode_batch8_per_ipu_cpu_ms", "decode_batch8_cost_vs_single", "decode_no_run_ahead_ipu_cpu_ms",
        "decode_no_run_ahead_batch8_cost_vs_single"}) {
    CAPTURE(k);
    REQUIRE(j.contains(k));
    CHECK(j[k].get<double>() > 0);
  }
  // The default batches of the 60 s utterance: one per thread, together every IPU's frames.
  long ipu_frames = 0, batch_frames = 0;
  for (const auto& f : j["utterance_ipu_frames"]) ipu_frames += f.get<long>();
  for (const auto& f : j["utterance_default_batch_frames"]) batch_frames += f.get<long>();
  CHECK(j["utterance_ipu_frames"].size() == j["utterance_ipus"].get<size_t>());
  CHECK(j["utterance_default_batch_frames"].size() % j["utterance_threads"].get<size_t>() == 0);
  CHECK(ipu_frames > 0);
  CHECK(batch_frames == ipu_frames);
  CHECK(j["model_weights_dtype"] == "F16");  // the bench decodes a checkpoint stored as F16
  CHECK(j["model_kv_cache_dtype"] ==
        (upperface::nn::kv_f16_supported(64, 4) ? "F16" : "F32"));  // and its caches
  CHECK(j["model_params"] == 3975936);  // the default config, as MODEL.md counts it
  // The packed products' rate for each row count, a positive rate.
  for (const char* rows : {"1", "2", "4", "8", "48"}) {
    CAPTURE(rows);
    REQUIRE(j["packed_f16_gmacs_by_rows"].contains(rows));
    CHECK(j["packed_f16_gmacs_by_rows"][rows].get<double>() > 0);
  }
}

TEST_CASE("infer-tensors --grads writes every parameter's gradient matching PyTorch - needs targets") {
  REQUIRE_SHARED("fixtures/parity/small/expected.safetensors");
  const auto dir = test::scratch("infer_tensors_grads");
  const auto fx = test::shared("fixtures/parity/small");
  const auto out = dir / "out.safetensors";
  auto r = test::run(cli() + " infer-tensors --model " + (fx / "model.safetensors").string() + " --inputs " +
                     (fx / "inputs.safetensors").string() + " -o " + out.string() + " --grads");
  INFO(r.err);
  REQUIRE(r.code == 0);
  const auto got = upperface::SafeTensors::read(out);
  const auto want = upperface::SafeTensors::read(fx / "expected.safetensors");
  int compared = 0;
  for (const auto& t : want.tensors()) {
    if (t.name.rfind("grad.", 0) != 0) continue;
    CAPTURE(t.name);
    REQUIRE(got.find(t.name) != nullptr);
    const auto g = got.floats(t.name), e = want.floats(t.name);
    REQUIRE(g.size() == e.size());
    double emax = 0, dmax = 0;
    for (size_t i = 0; i < e.size(); ++i)
      emax = std::max(emax, double(std::abs(e[i]))), dmax = std::max(dmax, double(std::abs(e[i] - g[i])));
    CHECK(dmax <= 1e-4 * std::max(1.0, emax));
    ++compared;
  }
  CHECK(compared == 409);
  // Without targets there is no loss to differentiate: one clear error naming the inputs.
  const auto ins = upperface::SafeTensors::read(fx / "inputs.safetensors");
  upperface::SafeTensorsWriter w;
  for (const char* n : {"f0", "f0_mask", "text", "word_pos", "word_mask"})
    w.add(n, ins.at(n).shape, ins.floats(n).data());
  w.add("tokens_in", ins.at("tokens_in").shape, ins.ints("tokens_in").data());  // frames known, no loss
  w.write(dir / "no_targets.safetensors");
  r = test::run(cli() + " infer-tensors --model " + (fx / "model.safetensors").string() + " --inputs " +
                (dir / "no_targets.safetensors").string() + " -o " + (dir / "o.safetensors").string() +
                " --grads");
  CHECK(r.code == 1);
  CHECK(r.err.find("no_targets.safetensors: --grads needs tokens_in, targets and frame_mask") !=
        std::string::npos);
}

TEST_CASE("predict with an f0_relative model: the recording's median by default, --f0-ref wins, recorded") {
  REQUIRE_SHARED("data/speech/mfa/cold_corpus.wav");
  const auto dir = test::scratch("predict_f0_relative");
  const auto model = dir / "rel.safetensors";
  auto r = test::run(cli() + " init-model -o " + model.string() +
                     " --text-dim 100 --text-embedding wink-glove-100d-50k --seed 3 --extension f0_relative");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(upperface::Model::load(model).config().f0_relative());
  const auto session = dir / "cold.session.json";
  std::ofstream(session) << nlohmann::json{
      {"format", "upperface-session"},
      {"version", 1},
      {"audio", test::shared("data/speech/mfa/cold_corpus.wav").string()},
      {"words",
       {{"path", test::shared("data/speech/mfa/cold_corpus.TextGrid").string()},
        {"tier", "words"}}}}.dump();
  r = test::run(cli() + " predict " + session.string() + " --model " + model.string() + " --name own");
  INFO(r.err);
  REQUIRE(r.code == 0);
  CHECK(r.err.find("F0 relative to") != std::string::npos);
  auto js = nlohmann::json::parse(test::slurp(session.string()));
  const double own = js["predictions"][0]["decoding"]["f0_ref_hz"].get<double>();
  CHECK(js["predictions"][0]["decoding"]["f0_ref"] == "recording");
  CHECK(own > 60);
  CHECK(own < 400);
  // The speaker's reference an octave below the recording's own: every relative input moves up by
  // 12 semitones (half the range), so the curves differ.
  r = test::run(cli() + " predict " + session.string() + " --model " + model.string() +
                " --name spk --f0-ref " + std::to_string(own / 2));
  INFO(r.err);
  REQUIRE(r.code == 0);
  js = nlohmann::json::parse(test::slurp(session.string()));
  CHECK(js["predictions"][1]["decoding"]["f0_ref_hz"].get<double>() ==
        doctest::Approx(own / 2).epsilon(1e-4));
  CHECK(js["predictions"][1]["decoding"]["f0_ref"] == "given");
  CHECK(test::slurp((dir / "cold.session.spk.csv").string()) !=
        test::slurp((dir / "cold.session.own.csv").string()));
  // An absolute model records no reference; a bad reference is a usage error.
  const auto plain = dir / "abs.safetensors";
  REQUIRE(test::run(cli() + " init-model -o " + plain.string() +
                    " --text-dim 100 --text-embedding wink-glove-100d-50k --seed 3")
              .code == 0);
  REQUIRE(
      test::run(cli() + " predict " + session.string() + " --model " + plain.string() + " --name abs").code ==
      0);
  js = nlohmann::json::parse(test::slurp(session.string()));
  CHECK_FALSE(js["predictions"][2]["decoding"].contains("f0_ref_hz"));
  CHECK(test::run(cli() + " predict " + session.string() + " --model " + model.string() + " --f0-ref -3")
            .code == 2);
  CHECK(test::run(cli() + " predict " + session.string() + " --model " + model.string() + " --f0-ref abc")
            .code == 2);
}
