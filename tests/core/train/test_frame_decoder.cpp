// The frame_decoder extension: config and tensor table, the word alignment, training against the
// inference core, padding, finite-difference gradients of every tensor, decoding and expected curves.
#include <doctest/doctest.h>

#include <Eigen/Dense>
#include <cmath>

#include "core/small_model.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/frame_decoder.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/train/transformer_model.hpp"

using namespace upperface;

namespace {

// words, text: frame_words and frame_text (the defaults 2, 0; or the previous word and the text);
// prosody: also the frame_prosody extension; prior: also word_prior.
ModelConfig frame_config(int words = 2, int text = 0, bool prosody = false, bool prior = false) {
  ModelConfig c = test::small_model_config(8, 12, 6, 4);
  c.dec_layers = 0;
  c.f0_frames_per_word = 12;
  c.dropout = 0.0;
  c.extensions = {kExtFrameDecoder};
  if (prosody) c.extensions.push_back(kExtFrameProsody);
  if (prior) c.extensions.push_back(kExtWordPrior);
  c.frame_channels = 5;
  c.frame_kernel = 3;
  c.frame_layers = 2;
  c.frame_words = words;
  c.frame_text = text;
  return ModelConfig::from_json(c.to_json());
}

// Three IPUs of different lengths (padding in words and frames) with random inputs and targets.
train::Batch frame_batch(const ModelConfig& c, uint64_t seed) {
  train::Rng r(seed);
  train::Batch b;
  const int B = 3, W = 4, T = 11, L = c.f0_frames_per_word;
  b.resize(B, W, L, c.text_dim, T);
  const int words[B] = {4, 2, 3}, frames[B] = {11, 6, 9};
  for (int i = 0; i < B; ++i) {
    for (int w = 0; w < words[i]; ++w) {
      const size_t bw = size_t(i * W + w);
      b.word_mask[bw] = 1.f;
      b.word_pos[bw] = float(w) * float(frames[i]) / float(words[i]) + 0.3f * float(r.uniform());
      for (int l = 0; l < L - w; ++l) {
        b.f0[bw * size_t(L) + size_t(l)] = float(r.uniform());
        b.f0_mask[bw * size_t(L) + size_t(l)] = 1.f;
      }
      for (int e = 0; e < c.text_dim; ++e) b.text[bw * size_t(c.text_dim) + size_t(e)] = r.normal();
    }
    for (int t = 0; t < frames[i]; ++t) {
      b.frame_mask[size_t(i * T + t)] = 1.f;
      for (int ch = 0; ch < kNumChannels; ++ch) {
        const size_t k = (size_t(i) * kNumChannels + size_t(ch)) * T + size_t(t);
        b.targets[k] = int32_t(r.below(uint64_t(c.bins)));
        b.tokens_in[k] = t == 0 ? c.bos() : b.targets[k - 1];
      }
    }
  }
  return b;
}

IpuInputs ipu_of(const train::Batch& b, int i) {
  IpuInputs in;
  const int W = b.W, L = b.L, E = b.E;
  int nw = 0;
  for (int w = 0; w < W; ++w) nw += b.word_mask[size_t(i * W + w)] > 0.5f;
  in.f0.resize(nw, L);
  in.f0_mask.resize(nw, L);
  in.text.resize(nw, E);
  in.word_pos.resize(nw);
  in.word_mask.resize(nw);
  for (int w = 0; w < nw; ++w) {
    const size_t bw = size_t(i * W + w);
    for (int l = 0; l < L; ++l)
      in.f0(w, l) = b.f0[bw * size_t(L) + size_t(l)], in.f0_mask(w, l) = b.f0_mask[bw * size_t(L) + size_t(l)];
    for (int e = 0; e < E; ++e) in.text(w, e) = b.text[bw * size_t(E) + size_t(e)];
    in.word_pos(w) = b.word_pos[bw];
    in.word_mask(w) = 1.f;
  }
  in.frames = b.frames(i);
  return in;
}

}  // namespace

TEST_CASE("frame_decoder config: extensions round trip, its tensors replace the decoders, bad keys refused") {
  const ModelConfig c = frame_config();
  CHECK(c.frame_decoder());
  const nlohmann::json j = c.to_json();
  CHECK(j["extensions"] == nlohmann::json::array({"frame_decoder"}));
  CHECK(j["frame_channels"] == 5);
  bool decoders = false, aur = false;
  int frame = 0;
  for (const auto& p : param_table(c)) {
    decoders |= p.name.rfind("decoders.", 0) == 0;
    aur |= p.name.rfind("aur.", 0) == 0;
    frame += p.name.rfind("frame_decoder.", 0) == 0;
    if (p.name == "frame_decoder.conv.0.weight") CHECK(p.shape == Shape{5, 2 * 8 + kFrameFeatures, 3});
    if (p.name == "frame_decoder.heads.8.weight") CHECK(p.shape == Shape{6, 5});
  }
  CHECK_FALSE(decoders);
  CHECK_FALSE(aur);
  CHECK(frame == 2 * 2 + 2 * kNumChannels);
  // The paper's model has no extension key at all.
  CHECK_FALSE(ModelConfig{}.to_json().contains("extensions"));

  auto refused = [&](nlohmann::json k, const std::string& what) {
    CAPTURE(what);
    try {
      ModelConfig::from_json(k);
      FAIL("accepted");
    } catch (const Error& e) {
      CHECK(std::string(e.what()).find(what) != std::string::npos);
    }
  };
  nlohmann::json k = j;
  k["extensions"] = {"frame_decoder", "time_travel"};
  refused(k, "extension \"time_travel\" is not one this program knows");
  k = j;
  k["extensions"] = "frame_decoder";
  refused(k, "not a list");
  k = j;
  k["dec_layers"] = 2;
  refused(k, "dec_layers must be 0");
  k = j;
  k["frame_kernel"] = 4;
  refused(k, "must be odd");
  k = j;
  k.erase("frame_channels");
  refused(k, "missing key frame_channels");
  k = j;
  k["ablate"] = {"aur"};
  refused(k, "ablate aur has no meaning");
  k = j;
  k["frame_words"] = 4;
  refused(k, "frame_words = 4 is outside 2..3");
  k = j;
  k["frame_text"] = 2;
  refused(k, "frame_text = 2 is outside 0..1");

  // frame_words 3 and frame_text: written, read back, and they widen the first convolution.
  CHECK_FALSE(j.contains("frame_words"));  // the defaults are not written
  CHECK_FALSE(j.contains("frame_text"));
  const ModelConfig w = frame_config(3, 1);
  CHECK(w.to_json()["frame_words"] == 3);
  CHECK(w.to_json()["frame_text"] == 1);
  CHECK(ModelConfig::from_json(w.to_json()).frame_words == 3);
  for (const auto& p : param_table(w))
    if (p.name == "frame_decoder.conv.0.weight") CHECK(p.shape == Shape{5, 3 * 8 + w.text_dim + kFrameFeatures, 3});

  // frame_prosody: four more input columns; refused without frame_decoder.
  const ModelConfig pr = frame_config(3, 1, true);
  CHECK(pr.frame_prosody());
  CHECK(ModelConfig::from_json(pr.to_json()).frame_prosody());
  for (const auto& p : param_table(pr))
    if (p.name == "frame_decoder.conv.0.weight")
      CHECK(p.shape == Shape{5, 3 * 8 + w.text_dim + kFrameFeatures + kFrameProsody, 3});
  nlohmann::json np = pr.to_json();
  np["extensions"] = {kExtFrameProsody};
  for (const char* key : {"frame_channels", "frame_kernel", "frame_layers", "frame_words", "frame_text"})
    np.erase(key);
  np["dec_layers"] = 4;
  refused(np, "frame_prosody adds inputs to the frame decoder, so it needs frame_decoder too");
}

TEST_CASE("frame_decoder checkpoint: save and load, a reader refuses an unknown extension") {
  const ModelConfig c = frame_config();
  const Model m = Model::random(c, 3);
  const auto dir = std::filesystem::temp_directory_path() / "upperface-test-frame-decoder";
  std::filesystem::create_directories(dir);
  m.save(dir / "m.safetensors");
  const Model back = Model::load(dir / "m.safetensors");
  CHECK(back.config().frame_decoder());
  CHECK(back.params() == m.params());
  // The same tensors under a config that names an extension this reader does not know.
  SafeTensorsWriter w;
  nlohmann::json j = c.to_json();
  j["extensions"].push_back("future_head");
  w.set_metadata("config", j.dump());
  for (const auto& p : param_table(c)) w.add(p.name, p.shape, m.params().data() + p.offset, DType::F32);
  w.write(dir / "future.safetensors");
  try {
    (void)Model::load(dir / "future.safetensors");
    FAIL("a checkpoint with an unknown extension was read");
  } catch (const FileError& e) {
    const std::string msg = e.what();
    CHECK(msg.find("future.safetensors") != std::string::npos);
    CHECK(msg.find("\"future_head\"") != std::string::npos);
  }
  std::filesystem::remove_all(dir);
}

TEST_CASE("frame_align: each frame reads the word it falls in, the next word, and its timing") {
  ModelConfig c = frame_config();
  c.fps = 10.0;       // frames of 0.1 s
  c.f0_hop_s = 0.05;  // two F0 samples per frame
  const int W = 3, L = c.f0_frames_per_word, T = 8;
  // Words start at frames 0, 2.6 and 5; one IPU of 8 real frames.
  std::vector<float> pos{0.f, 2.6f, 5.f}, mask{1.f, 1.f, 1.f};
  std::vector<float> f0(size_t(W * L), 0.f), f0m(size_t(W * L), 0.f);
  for (int i = 0; i < 4; ++i) f0[size_t(i)] = 0.1f * float(i + 1), f0m[size_t(i)] = 1.f;  // word 0: 0.0-0.15 s
  const int frames = T;
  FrameDecoderCache cache;
  frame_align(c, 1, W, L, T, pos.data(), mask.data(), f0.data(), f0m.data(), &frames, false, cache);
  const std::vector<int> word{0, 0, 0, 1, 1, 2, 2, 2}, next{1, 1, 1, 2, 2, -1, -1, -1};
  for (int t = 0; t < T; ++t) {
    CAPTURE(t);
    CHECK(cache.word[size_t(t)] == word[size_t(t)]);
    CHECK(cache.next[size_t(t)] == next[size_t(t)]);
    CHECK(cache.mask[size_t(t)] == 1.f);
  }
  const float* f = cache.feat.data();
  // Frame 0 takes samples 0 (t 0) and 1 (0.5 frames, rounded away from zero to frame 1): only 0.1.
  CHECK(f[0] == doctest::Approx(0.1));
  CHECK(f[1] == 1.f);
  // Frame 1: samples 1 and 2 (frames 0.5 and 1.0) -> mean 0.25; frame 2: sample 3 (1.5 -> 2) -> 0.4.
  CHECK(f[kFrameFeatures + 0] == doctest::Approx(0.25));
  CHECK(f[2 * kFrameFeatures + 0] == doctest::Approx(0.4));
  // Frame 3 has no sample: the last value held, flagged absent.
  CHECK(f[3 * kFrameFeatures + 0] == doctest::Approx(0.4));
  CHECK(f[3 * kFrameFeatures + 1] == 0.f);
  // Frame 4 (0.4 s) in word 1 (0.26 s .. 0.5 s): since 0.14, to next 0.1, duration 0.24, from start
  // 0.4, to end 0.4.
  const float* f4 = f + 4 * kFrameFeatures;
  CHECK(f4[2] == doctest::Approx(0.14));
  CHECK(f4[3] == doctest::Approx(0.1));
  CHECK(f4[4] == doctest::Approx(0.24));
  CHECK(f4[5] == doctest::Approx(0.4));
  CHECK(f4[6] == doctest::Approx(0.4));
  // The last word runs to the IPU's end (0.8 s).
  CHECK(f[7 * kFrameFeatures + 3] == doctest::Approx(0.1));
  // Dropped speech zeroes the F0 features only.
  frame_align(c, 1, W, L, T, pos.data(), mask.data(), f0.data(), f0m.data(), &frames, true, cache);
  CHECK(cache.feat[0] == 0.f);
  CHECK(cache.feat[1] == 0.f);
  CHECK(cache.feat[4 * kFrameFeatures + 2] == doctest::Approx(0.14));
}

TEST_CASE("frame_prosody features: an F0 peak's prominence over the local register, in its frame") {
  // 2 s of F0 at 5 ms: flat at `level` semitones with a 3-semitone Gaussian accent (sd 25 ms) at 1.0 s.
  const double fps = 24.0;
  const int frames = 48, P = kFrameProsody;
  for (const double level : {0.0, 3.0}) {
    CAPTURE(level);
    std::vector<double> tf, st;
    for (int k = 0; k < 400; ++k) {
      const double ts = k * 0.005;
      tf.push_back(ts * fps);
      st.push_back(level + 3.0 * std::exp(-0.5 * std::pow((ts - 1.0) / 0.025, 2)));
    }
    std::vector<float> o(size_t(frames * P), -9.f);
    frame_prosody_features(tf, st, fps, frames, o.data());
    // The 25 ms smoothing leaves 3 * (1 + 2 e^-0.02 + 2 e^-0.08) / 5 = 2.884 st at the peak; the register
    // (20th percentile within +-1 s) stays at the level; the features are in half semitones.
    const double top = 3.0 * (1 + 2 * std::exp(-0.02) + 2 * std::exp(-0.08)) / 5;
    CHECK(o[24 * P + 0] == doctest::Approx(top / 2).epsilon(1e-4));
    CHECK(o[24 * P + 1] == doctest::Approx(top / 2).epsilon(1e-4));  // the peak lies in frame 24 only
    for (int t : {0, 10, 22, 23, 25, 26, 40}) {
      CAPTURE(t);
      CHECK(o[size_t(t * P + 1)] == 0.f);
      CHECK(o[size_t(t * P + 0)] < o[24 * P + 0]);
    }
    CHECK(std::abs(o[10 * P + 0]) < 1e-3);     // far from the accent: no prominence
    CHECK(std::abs(o[10 * P + 2]) < 1e-3);     // a flat register: no drift
    CHECK(o[10 * P + 3] == doctest::Approx(level / 6).epsilon(1e-4));  // the register against the reference
  }
  // A rising register (0 to 4 st over 2 s): the drift feature follows it around its median. The 20th
  // percentile lags a ramp: 0.4 st at the start (of 0..2 st), 0.8 in the middle (of 0..4), 2.4 at the
  // end (of 2..4), so drift runs from (0.4 - 0.8) / 2 = -0.2 to (2.4 - 0.8) / 2 = 0.8.
  std::vector<double> tf, st;
  for (int k = 0; k < 400; ++k) tf.push_back(k * 0.005 * fps), st.push_back(4.0 * k / 399.0);
  std::vector<float> o(size_t(frames * P));
  frame_prosody_features(tf, st, fps, frames, o.data());
  CHECK(o[2] == doctest::Approx(-0.2).epsilon(0.05));
  CHECK(o[47 * P + 2] == doctest::Approx(0.8).epsilon(0.05));
  CHECK(o[47 * P + 3] > o[2 * P + 3]);
  // No samples (dropped speech): all zero.
  frame_prosody_features({}, {}, fps, frames, o.data());
  for (float v : o) CHECK(v == 0.f);
}

TEST_CASE("frame_align with frame_prosody: the features follow the seven, and dropped speech zeroes them") {
  const ModelConfig c = frame_config(2, 0, true);
  const train::Batch b = frame_batch(c, 3);
  std::vector<int> frames(size_t(b.B));
  for (int i = 0; i < b.B; ++i) frames[size_t(i)] = b.frames(i);
  FrameDecoderCache cache;
  const int NF = kFrameFeatures + kFrameProsody;
  frame_align(c, b.B, b.W, b.L, b.T, b.word_pos.data(), b.word_mask.data(), b.f0.data(), b.f0_mask.data(),
              frames.data(), false, cache);
  REQUIRE(cache.feat.size() == size_t(b.B * b.T * NF));
  bool any = false;
  for (int r = 0; r < b.B * b.T; ++r)
    for (int k = kFrameFeatures; k < NF; ++k) any = any || cache.feat[size_t(r * NF + k)] != 0.f;
  CHECK(any);
  frame_align(c, b.B, b.W, b.L, b.T, b.word_pos.data(), b.word_mask.data(), b.f0.data(), b.f0_mask.data(),
              frames.data(), true, cache);
  for (int r = 0; r < b.B * b.T; ++r)
    for (int k = kFrameFeatures; k < NF; ++k) CHECK(cache.feat[size_t(r * NF + k)] == 0.f);
}

TEST_CASE("frame_decoder training: a padded batch computes what the inference core does for each IPU") {
  bool wide = false, prosody = false, prior = false, vocab = false, only = false;  // also the previous word, the text
  SUBCASE("word and next word") { wide = false; }
  SUBCASE("previous, current and next word, and the text embedding") { wide = true; }
  SUBCASE("and the prosody features") { wide = prosody = true; }
  SUBCASE("and the word prior") { wide = prosody = prior = true; }
  SUBCASE("and the word prior's vocabulary (unknown words)") { wide = prosody = prior = vocab = true; }
  SUBCASE("and the words through their prior alone (word_prior_only)") { wide = prosody = prior = only = true; }
  ModelConfig c = wide ? frame_config(3, 1, prosody, prior) : frame_config();
  if (only) {
    c.word_prior_only = 1;
    c = ModelConfig::from_json(c.to_json());
  }
  if (vocab) {
    c.word_prior_vocab = 3;
    c = ModelConfig::from_json(c.to_json());
  }
  train::TransformerModel tm(c, 7);
  const train::Batch b = frame_batch(c, 11);
  if (vocab) {  // three of the batch's nine words are known: IPU 0's words 0 and 2, IPU 2's word 1
    const ModelWeights w = bind_weights(c, tm.params().data());
    const int E = c.text_dim;
    const int rows[3] = {0, 2, 2 * b.W + 1};
    for (int v = 0; v < 3; ++v) {
      const float* e = b.text.data() + long(rows[v]) * E;
      double n = 0;
      for (int j = 0; j < E; ++j) n += double(e[j]) * e[j];
      for (int j = 0; j < E; ++j) const_cast<float*>(w.frame.vocab)[long(v) * E + j] = float(e[j] / std::sqrt(n));
    }
  }
  const auto o = tm.outputs(b);  // logits [B, C, T, V]
  Model m = Model::random(c, 0);
  m.params() = tm.params();
  const int V = c.bins, T = b.T;
  double worst = 0;
  for (int i = 0; i < b.B; ++i) {
    const IpuInputs in = ipu_of(b, i);
    const nn::RowMat lg = forward_frame_logits(m, in, forward_memory(m, in));
    // forward_logits ignores the tokens with this extension (they only give T).
    const nn::RowMat lg2 = forward_logits(m, in, forward_memory(m, in), Tokens::Zero(kNumChannels, in.frames));
    CHECK((lg - lg2).cwiseAbs().maxCoeff() == 0.f);
    for (int ch = 0; ch < kNumChannels; ++ch)
      for (int t = 0; t < in.frames; ++t)
        for (int v = 0; v < V; ++v)
          worst = std::max(worst, double(std::abs(lg(long(ch) * in.frames + t, v) -
                                                  o.logits[size_t(((long(i) * kNumChannels + ch) * T + t) * V + v)])));
  }
  CHECK(worst < 1e-5);
}

TEST_CASE("frame_decoder training: every tensor's gradient matches central differences") {
  bool wide = false, prosody = false, prior = false;  // also with the previous word and the text embeddings
  SUBCASE("word and next word") { wide = false; }
  SUBCASE("previous, current and next word, and the text embedding") { wide = true; }
  SUBCASE("and the prosody features") { wide = prosody = true; }
  SUBCASE("and the word prior") { wide = prosody = prior = true; }
  const ModelConfig c = wide ? frame_config(3, 1, prosody, prior) : frame_config();
  train::TransformerModel m(c, 5);
  const train::Batch b = frame_batch(c, 2);
  train::Rng rng(1);
  m.zero_grads();
  const double loss = m.forward_backward(b, true, rng);
  CHECK(loss > 0);
  const std::vector<float> g = m.grads();
  int checked = 0;
  for (const auto& p : param_table(c)) {
    size_t n = 1;
    for (auto d : p.shape) n *= size_t(d);
    // Each tensor's largest gradient entry, where the difference quotient is far above rounding.
    size_t at = p.offset;
    for (size_t i = 0; i < n; ++i)
      if (std::abs(g[p.offset + i]) > std::abs(g[at])) at = p.offset + i;
    if (p.name.rfind("word_prior.", 0) == 0) {  // fixed: fitted before training, never trained
      CHECK(g[at] == 0.f);
      continue;
    }
    if (std::abs(g[at]) < 1e-4) continue;  // e.g. an attention bias the softmax cancels
    float& x = m.params()[at];
    const float x0 = x, h = 1e-3f * std::max(1.0f, std::abs(x0));
    x = x0 + h;
    const double lp = m.forward_backward(b, false, rng);
    x = x0 - h;
    const double lm = m.forward_backward(b, false, rng);
    x = x0;
    CAPTURE(p.name);
    CHECK(g[at] == doctest::Approx((lp - lm) / (2.0 * h)).epsilon(2e-2));
    ++checked;
  }
  // Every frame-decoder tensor and the memory path below it were compared.
  // With the word prior, its two fixed tensors are not counted, and at this init the F0 encoder's
  // second convolution's gradient also falls below 1e-4.
  CHECK(checked >= int(param_table(c).size()) - 4 - (prior ? 3 : 0));
}

TEST_CASE("frame_decoder decoding: greedy is the argmax of every frame, expected curves the mean of the bins") {
  const ModelConfig c = frame_config();
  const Predictor pm(Model::random(c, 9));
  const Model& m = *pm.transformer();
  const train::Batch b = frame_batch(c, 4);
  const IpuInputs in = ipu_of(b, 0);
  const nn::RowMat lg = forward_frame_logits(m, in, forward_memory(m, in));
  std::vector<nn::RowMat> probs;
  const Tokens tok = decode_batch(m, {&in}, {}, {}, &probs)[0];
  const int V = c.bins, T = in.frames;
  REQUIRE(probs.size() == 1);
  bool moves = false;
  for (int ch = 0; ch < kNumChannels; ++ch)
    for (int t = 0; t < T; ++t) {
      const auto row = lg.row(long(ch) * T + t);
      Eigen::Index k;
      row.maxCoeff(&k);
      CHECK(tok(ch, t) == int(k));
      moves |= t > 0 && tok(ch, t) != tok(ch, t - 1);
      CHECK(probs[0].row(long(ch) * T + t).sum() == doctest::Approx(1.0));
    }
  CHECK(moves);  // random weights: not a constant
  CHECK(decode_naive(m, in, {}) == tok);
  // Expected curves: AU01 at frame 2 is au_max times the mean bin value.
  PlacedIpu p{in, 3};
  UtteranceOptions u;
  u.expected = true;
  u.threads = 1;
  const Curves cv = decode_utterance(pm, {p}, 3 + T + 2, u);
  double mean = 0;
  for (int k = 0; k < V; ++k) mean += probs[0](2, k) * (k + 0.5) / V;
  CHECK(cv.values(3 + 2, 0) == doctest::Approx(mean * c.au_max).epsilon(1e-5));
  u.expected = false;
  const Curves gv = decode_utterance(pm, {p}, 3 + T + 2, u);
  CHECK(gv.values(3 + 2, 0) == doctest::Approx((tok(0, 2) + 0.5) / V * c.au_max).epsilon(1e-5));
}

TEST_CASE("text_rank: the weights that read the embedding become their best rank-R approximation") {
  for (const int text : {0, 1}) {
    CAPTURE(text);
    ModelConfig c = frame_config(3, text);
    const int R = 2, E = c.text_dim;
    REQUIRE(E > R + 1);
    // The stacked rows, indexed from the checkpoint layout: text_proj.weight [d, E] and, with
    // frame_text, conv.0.weight [H, din, K] at input channels 3d .. 3d+E, one row per (filter, tap).
    auto stacked = [&](const train::TransformerModel& m) {
      const auto& tp = m.view("text_proj.weight");
      const auto& cv = m.view("frame_decoder.conv.0.weight");
      const long d = tp.shape[0], H = cv.shape[0], din = cv.shape[1], K = cv.shape[2];
      const long n = d + (text ? H * K : 0);
      Eigen::MatrixXd A(n, E);
      for (long o = 0; o < d; ++o)
        for (int e = 0; e < E; ++e) A(o, e) = m.params()[tp.offset + size_t(o * E + e)];
      if (text)
        for (long o = 0; o < H; ++o)
          for (long k = 0; k < K; ++k)
            for (int e = 0; e < E; ++e)
              A(d + o * K + k, e) = m.params()[cv.offset + size_t((o * din + 3 * c.d_model + e) * K + k)];
      return A;
    };
    train::TransformerModel plain(c, 3);
    const auto before_plain = plain.params();
    plain.constrain_params();  // without the key: nothing
    CHECK(plain.params() == before_plain);

    ModelConfig cr = c;
    cr.extra["text_rank"] = R;
    train::TransformerModel m(cr, 3);
    const auto before = m.params();
    const Eigen::MatrixXd A0 = stacked(m);
    m.constrain_params();
    const Eigen::MatrixXd A1 = stacked(m);
    Eigen::JacobiSVD<Eigen::MatrixXd> s0(A0), s1(A1);
    const auto& sv0 = s0.singularValues();
    const auto& sv1 = s1.singularValues();
    CHECK(sv1(R) <= 1e-5 * sv0(0));  // rank R
    for (int i = 0; i < R; ++i) CHECK(sv1(i) == doctest::Approx(sv0(i)).epsilon(1e-5));
    // Eckart-Young: the change is exactly the discarded singular values.
    CHECK((A1 - A0).norm() == doctest::Approx(std::sqrt(sv0.tail(sv0.size() - R).squaredNorm())).epsilon(1e-4));
    // Every other parameter is untouched, and a second projection changes nothing.
    long changed = 0;
    for (size_t i = 0; i < before.size(); ++i) changed += m.params()[i] != before[i];
    CHECK(changed <= A0.size());
    CHECK(changed > 0);
    const auto once = m.params();
    m.constrain_params();
    double worst = 0;
    for (size_t i = 0; i < once.size(); ++i) worst = std::max(worst, double(std::abs(m.params()[i] - once[i])));
    CHECK(worst <= 1e-6);
    // The model's own rows only: the M columns of the first convolution keep their values.
    const auto& cv = m.view("frame_decoder.conv.0.weight");
    const long din = cv.shape[1], K = cv.shape[2];
    for (long i = 0; i < 3 * c.d_model * K; ++i) CHECK(m.params()[cv.offset + size_t(i)] == before[cv.offset + size_t(i)]);
    (void)din;
  }
}
