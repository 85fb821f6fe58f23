// `upperface checkpoint convert|info`: store any checkpoint's float tensors as F32, F16 or BF16 (e.g. to
// commit a trained model at half the size), and summarise a checkpoint.
#include <cstdio>
#include <filesystem>
#include <map>

#include "command.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/formats/safetensors.hpp"
#include "upperface/model/predictor.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

constexpr const char* kUsage =
    "usage: upperface checkpoint convert IN.safetensors -o OUT.safetensors --dtype F32|F16|BF16\n"
    "       upperface checkpoint info M.safetensors\n"
    "  convert: every float tensor stored as the given dtype (rounded to nearest even), I64 tensors and\n"
    "  the metadata kept as they are; the result is loaded (as a transformer or LSTM checkpoint) before\n"
    "  it replaces OUT. info: format, architecture, tensors, parameters and dtypes.\n";

DType parse_dtype(const std::string& s) {
  if (s == "F32") return DType::F32;
  if (s == "F16") return DType::F16;
  if (s == "BF16") return DType::BF16;
  throw UsageError("--dtype must be F32, F16 or BF16, got '" + s + "'");
}

int run(Args& args) {
  const auto out = args.value({"-o", "--output"});
  const auto dtype_s = args.value({"--dtype"});
  const auto pos = args.positionals(2, 2);
  const std::string& sub = pos[0];
  const fs::path in = pos[1];
  if (sub == "info") {
    if (out || dtype_s) throw UsageError("-o and --dtype apply to 'checkpoint convert'");
    const SafeTensors st = SafeTensors::read(in);
    const Predictor p = Predictor::load(in);
    long params = 0;
    std::map<std::string, int> dtypes;
    for (const auto& t : st.tensors()) {
      params += long(numel(t.shape));
      ++dtypes[dtype_name(t.dtype)];
    }
    std::printf("%s: format %s (%s), %zu tensors, %ld values, %ju bytes;", in.c_str(), p.format().c_str(),
                p.arch().c_str(), st.tensors().size(), params, uintmax_t(fs::file_size(in)));
    for (const auto& [d, n] : dtypes) std::printf(" %s x%d", d.c_str(), n);
    std::printf("\n");
    return 0;
  }
  if (sub != "convert") throw UsageError("unknown checkpoint subcommand '" + sub + "' (convert, info)");
  if (!out) throw UsageError("checkpoint convert needs -o OUT.safetensors");
  if (!dtype_s) throw UsageError("checkpoint convert needs --dtype F32|F16|BF16");
  const DType dtype = parse_dtype(*dtype_s);
  const SafeTensors st = SafeTensors::read(in);
  SafeTensorsWriter w;
  for (const auto& [k, v] : st.metadata()) w.set_metadata(k, v);
  for (const auto& t : st.tensors()) {
    if (t.dtype == DType::I64) {
      w.add(t.name, t.shape, st.ints(t.name).data());
    } else {
      const std::vector<float> v = st.floats(t.name);
      w.add(t.name, t.shape, v.data(), dtype);
    }
  }
  // Written beside OUT and loaded before it replaces OUT: a conversion never leaves a broken model.
  write_atomic(*out, [&](const fs::path& tmp) {
    w.write(tmp);
    Predictor::load(tmp);
  });
  std::fprintf(stderr, "%s: %zu tensors as %s, %ju bytes (was %ju)\n", out->c_str(), st.tensors().size(),
               dtype_name(dtype), uintmax_t(fs::file_size(*out)), uintmax_t(fs::file_size(in)));
  return 0;
}

const Registration reg{
    {"checkpoint", "convert a checkpoint's dtype (F32/F16/BF16) or summarise it", kUsage, &run}};

}  // namespace
}  // namespace upperface::cli
