// Batched inputs/outputs of the model as safetensors: read, run teacher-forced and free-running, write.
#include "upperface/model/tensor_io.hpp"

#include "upperface/base/error.hpp"
#include "upperface/nn/cross_entropy.hpp"

namespace upperface {

namespace {
const TensorInfo& need(const SafeTensors& st, const std::string& name, size_t rank) {
  const TensorInfo* t = st.find(name);
  if (!t) throw FileError(st.path(), "missing input tensor " + name);
  if (t->shape.size() != rank)
    throw FileError(st.path(), name + ": got " + shape_str(t->shape) + ", expected " + std::to_string(rank) +
                                   " dimensions");
  return *t;
}
void expect_shape(const SafeTensors& st, const TensorInfo& t, const Shape& want, const char* hint) {
  if (t.shape != want)
    throw FileError(st.path(),
                    t.name + ": got " + shape_str(t.shape) + ", expected " + shape_str(want) + " " + hint);
}
std::vector<Tokens> read_tokens(const SafeTensors& st, const std::string& name, int B, int T, int max_token) {
  const auto v = st.ints(name);
  std::vector<Tokens> out(size_t(B), Tokens(kNumChannels, T));
  for (int b = 0; b < B; ++b)
    for (int c = 0; c < kNumChannels; ++c)
      for (int t = 0; t < T; ++t) {
        const int64_t k = v[size_t((long(b) * kNumChannels + c) * T + t)];
        if (k < 0 || k > max_token)
          throw FileError(st.path(), name + ": token " + std::to_string(k) + " at [" + std::to_string(b) +
                                         "," + std::to_string(c) + "," + std::to_string(t) +
                                         "] is outside 0.." + std::to_string(max_token));
        out[size_t(b)](c, t) = int32_t(k);
      }
  return out;
}
}  // namespace

TensorBatch read_tensor_batch(const SafeTensors& st, const ModelConfig& cfg) {
  TensorBatch tb;
  const auto& f0 = need(st, "f0", 3);
  const int B = int(f0.shape[0]), W = int(f0.shape[1]), Lw = cfg.f0_frames_per_word, E = cfg.text_dim;
  if (B < 1 || W < 1) throw FileError(st.path(), "f0: empty batch " + shape_str(f0.shape));
  expect_shape(st, f0, {B, W, Lw}, "(batch, words, f0_frames_per_word)");
  expect_shape(st, need(st, "f0_mask", 3), {B, W, Lw}, "(batch, words, f0_frames_per_word)");
  expect_shape(st, need(st, "text", 3), {B, W, E}, "(batch, words, text_dim)");
  expect_shape(st, need(st, "word_pos", 2), {B, W}, "(batch, words)");
  expect_shape(st, need(st, "word_mask", 2), {B, W}, "(batch, words)");
  int T = -1;
  for (const char* n : {"tokens_in", "targets"})
    if (const TensorInfo* t = st.find(n)) {
      if (t->shape.size() != 3 || t->shape[0] != B || t->shape[1] != kNumChannels)
        throw FileError(st.path(), std::string(n) + ": got " + shape_str(t->shape) + ", expected [" +
                                       std::to_string(B) + ",9,T] (batch, channels, frames)");
      if (T >= 0 && t->shape[2] != T) throw FileError(st.path(), std::string(n) + ": frame count differs");
      T = int(t->shape[2]);
    }
  if (const TensorInfo* t = st.find("frame_mask")) {
    if (t->shape.size() != 2 || t->shape[0] != B || (T >= 0 && t->shape[1] != T))
      throw FileError(st.path(), "frame_mask: got " + shape_str(t->shape) + ", expected [" +
                                     std::to_string(B) + "," +
                                     (T >= 0 ? std::to_string(T) : std::string("T")) + "] (batch, frames)");
    T = int(t->shape[1]);
  }
  if (T < 1)
    throw FileError(st.path(), "no tokens_in, targets or frame_mask: cannot tell how many frames to decode");
  tb.B = B;
  tb.W = W;
  tb.T = T;
  const auto vf0 = st.floats("f0"), vmask = st.floats("f0_mask"), vtext = st.floats("text");
  const auto vpos = st.floats("word_pos"), vwm = st.floats("word_mask");
  for (int b = 0; b < B; ++b) {
    IpuInputs in;
    in.f0 = nn::CMatMap(vf0.data() + long(b) * W * Lw, W, Lw);
    in.f0_mask = nn::CMatMap(vmask.data() + long(b) * W * Lw, W, Lw);
    in.text = nn::CMatMap(vtext.data() + long(b) * W * E, W, E);
    in.word_pos = nn::CVecMap(vpos.data() + long(b) * W, W);
    in.word_mask = nn::CVecMap(vwm.data() + long(b) * W, W);
    in.frames = T;
    try {
      in.check(cfg);
    } catch (const Error& e) {
      throw FileError(st.path(), "batch item " + std::to_string(b) + ": " + e.what());
    }
    tb.ipus.push_back(std::move(in));
  }
  if (st.find("tokens_in")) tb.tokens_in = read_tokens(st, "tokens_in", B, T, cfg.bos());
  if (st.find("targets")) tb.targets = read_tokens(st, "targets", B, T, cfg.bins - 1);
  if (st.find("frame_mask")) {
    const auto fm = st.floats("frame_mask");
    for (int b = 0; b < B; ++b) tb.frame_mask.push_back(nn::CVecMap(fm.data() + long(b) * T, T));
  }
  return tb;
}

TensorResults run_tensor_batch(const Model& m, const TensorBatch& tb, const DecodeOptions& opt) {
  const auto& cfg = m.config();
  TensorResults r;
  r.B = tb.B;
  r.W = tb.W;
  r.T = tb.T;
  r.d = cfg.d_model;
  r.V = cfg.bins;
  const long C = kNumChannels;
  r.memory.resize(size_t(long(tb.B) * tb.W * r.d));
  if (!tb.tokens_in.empty()) r.logits.resize(size_t(long(tb.B) * C * tb.T * r.V));
  nn::LossSum loss;
  for (int b = 0; b < tb.B; ++b) {
    const nn::RowMat M = forward_memory(m, tb.ipus[size_t(b)]);
    std::copy(M.data(), M.data() + M.size(), r.memory.data() + long(b) * tb.W * r.d);
    if (tb.tokens_in.empty()) continue;
    const nn::RowMat lg = forward_logits(m, tb.ipus[size_t(b)], M, tb.tokens_in[size_t(b)]);
    std::copy(lg.data(), lg.data() + lg.size(), r.logits.data() + long(b) * C * tb.T * r.V);
    if (!tb.targets.empty() && !tb.frame_mask.empty()) {
      const auto s = nn::cross_entropy_forward(lg.data(), tb.targets[size_t(b)].data(),
                                               tb.frame_mask[size_t(b)].data(), int(C), tb.T, r.V);
      loss.sum += s.sum;
      loss.count += s.count;
    }
  }
  if (!tb.targets.empty() && !tb.frame_mask.empty())
    r.loss = loss.count > 0 ? loss.sum / double(loss.count) : 0.0;
  std::vector<const IpuInputs*> ptrs;
  for (const auto& in : tb.ipus) ptrs.push_back(&in);
  const auto greedy = decode_batch(m, ptrs, opt);
  r.greedy.resize(size_t(long(tb.B) * C * tb.T));
  for (int b = 0; b < tb.B; ++b)
    for (long c = 0; c < C; ++c)
      for (int t = 0; t < tb.T; ++t) r.greedy[size_t((long(b) * C + c) * tb.T + t)] = greedy[size_t(b)](c, t);
  return r;
}

void write_tensor_results(const std::filesystem::path& path, const TensorResults& r) {
  SafeTensorsWriter w;
  w.add("memory", {r.B, r.W, r.d}, r.memory.data());
  if (!r.logits.empty()) w.add("logits", {r.B, kNumChannels, r.T, r.V}, r.logits.data());
  if (r.loss) {
    const float l = float(*r.loss);
    w.add("loss", {1}, &l);
  }
  w.add("greedy", {r.B, kNumChannels, r.T}, r.greedy.data());
  for (const auto& g : r.grads) w.add("grad." + g.name, g.shape, g.values.data());
  w.write(path);
}

}  // namespace upperface
