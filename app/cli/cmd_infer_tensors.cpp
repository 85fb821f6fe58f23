// `upperface infer-tensors`: batched model inputs (safetensors) in, memory / logits / loss / greedy out,
// and with --grads the loss's gradient for every parameter.
#include <Eigen/Core>
#include <cstdio>

#include "command.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/tensor_io.hpp"
#include "upperface/train/transformer_model.hpp"

namespace upperface::cli {

namespace {
int run_infer_tensors(Args& args) {
  const std::string model_path = args.required({"--model", "-m"});
  const std::string inputs_path = args.required({"--inputs", "-i"});
  const std::string out_path = args.required({"-o", "--output"});
  DecodeOptions opt;
  opt.sample = args.flag({"--sample"});
  opt.temperature = float(args.number({"--temperature"}, 1.0));
  opt.top_p = float(args.number({"--top-p"}, 1.0));
  opt.seed = uint64_t(args.integer({"--seed"}, 0));
  const bool grads = args.flag({"--grads"});
  args.positionals(0, 0);
  if (opt.sample && !(opt.temperature > 0)) throw UsageError("--temperature must be > 0");
  if (opt.sample && !(opt.top_p > 0 && opt.top_p <= 1)) throw UsageError("--top-p must be in (0, 1]");
  Eigen::setNbThreads(1);
  const Model model = Model::load(model_path);
  const auto inputs = SafeTensors::read(inputs_path);
  const auto batch = read_tensor_batch(inputs, model.config());
  auto r = run_tensor_batch(model, batch, opt);
  if (grads) {
    if (!r.loss)
      throw FileError(inputs_path,
                      "--grads needs tokens_in, targets and frame_mask in the inputs (the loss)");
    ModelConfig cfg = model.config();
    cfg.dropout = 0.0;  // the gradient of the eval-mode loss, as the parity fixtures define it
    train::TransformerModel tm(cfg, 0);
    tm.params() = model.params();
    train::Rng rng(0);
    tm.forward_backward(train::batch_from_tensors(batch, cfg), true, rng);
    for (const auto& v : tm.views())
      r.grads.push_back({v.name, v.shape,
                         std::vector<float>(tm.grads().begin() + long(v.offset),
                                            tm.grads().begin() + long(v.offset + v.numel()))});
  }
  write_tensor_results(out_path, r);
  std::fprintf(stderr, "%s: %d IPU(s), %d words, %d frames: memory%s%s, %s tokens", out_path.c_str(), r.B,
               r.W, r.T, r.logits.empty() ? "" : ", logits", r.loss ? ", loss" : "",
               opt.sample ? "sampled" : "greedy");
  if (r.loss) std::fprintf(stderr, " (loss %.6f)", *r.loss);
  if (grads) std::fprintf(stderr, ", %zu gradients", r.grads.size());
  std::fprintf(stderr, "\n");
  return 0;
}

const Registration reg{
    {"infer-tensors", "run the model on tensors (safetensors in, memory/logits/loss/greedy out)",
     "usage: upperface infer-tensors --model M.safetensors --inputs IN.safetensors -o OUT.safetensors\n"
     "                               [--sample [--temperature T] [--top-p P] [--seed N]] [--grads]\n"
     "  Reads a checkpoint and a batch of IPU inputs named as in ../shared/fixtures/README.md:\n"
     "    f0 [B,W,L], f0_mask [B,W,L], text [B,W,E], word_pos [B,W], word_mask [B,W] (float),\n"
     "    tokens_in [B,9,T], targets [B,9,T] (integer, optional), frame_mask [B,T] (optional).\n"
     "  Writes memory [B,W,d] (the CMAM output), logits [B,9,T,V] (teacher-forced, when tokens_in is\n"
     "  given), loss [1] (mean cross-entropy over channels and real frames, when targets and frame_mask\n"
     "  are given) and greedy [B,9,T] (I64: free-running decoding from BOS for T steps).\n"
     "  --sample     draw tokens with temperature and top-p instead of argmax (still written as `greedy`)\n"
     "  --seed N     random stream for --sample (the same seed gives the same tokens)\n"
     "  --grads      also write grad.<name> for every checkpoint tensor: the gradient of `loss` (eval mode,\n"
     "               no dropout; needs targets and frame_mask), as in the parity fixtures\n",
     &run_infer_tensors}};
}  // namespace

}  // namespace upperface::cli
