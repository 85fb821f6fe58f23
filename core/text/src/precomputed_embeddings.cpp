// NumPy .npy reading/writing and the "precomputed" per-word embedding source.
#include "upperface/text/precomputed_embeddings.hpp"

#include <cmath>
#include <cstring>
#include <vector>

#include "binary_file.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/checked.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/types.hpp"

namespace upperface {

namespace {

constexpr uint64_t kMaxElements = uint64_t(1) << 31;  // 8 GiB of f4: anything larger is absurd here
constexpr size_t kMaxHeaderBytes = size_t(1) << 20;   // numpy writes a few hundred bytes

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\n' || c == '\r'; }

// The raw value of one key of the header's Python dict literal, e.g. 'descr': '<f4' gives '<f4'
// with its quotes; a scanner, not a regular expression, so a hostile header costs linear time.
std::string dict_value(const std::string& header, const std::string& key, const std::filesystem::path& path) {
  for (const char q : {'\'', '"'}) {
    const std::string quoted = std::string(1, q) + key + q;
    for (size_t at = header.find(quoted); at != std::string::npos; at = header.find(quoted, at + 1)) {
      size_t i = at + quoted.size();
      while (i < header.size() && is_space(header[i])) ++i;
      if (i >= header.size() || header[i] != ':') continue;
      ++i;
      while (i < header.size() && is_space(header[i])) ++i;
      if (i >= header.size()) break;
      const char c = header[i];
      size_t end = std::string::npos;
      if (c == '\'' || c == '"')
        end = header.find(c, i + 1);
      else if (c == '(')
        end = header.find(')', i + 1);
      else if (header.compare(i, 4, "True") == 0)
        end = i + 3;
      else if (header.compare(i, 5, "False") == 0)
        end = i + 4;
      if (end == std::string::npos)
        throw FileError(path, "npy header: the value of '" + key + "' is not a string, tuple or boolean");
      return header.substr(i, end - i + 1);
    }
  }
  throw FileError(path, "npy header has no '" + key + "'");
}

// "(3, 4)" or "(3,)" into dimensions; each must fit in 62 bits.
std::vector<uint64_t> parse_shape(const std::string& shape, const std::filesystem::path& path) {
  std::vector<uint64_t> dims;
  size_t i = 1;                         // past '('
  const size_t end = shape.size() - 1;  // at ')'
  auto bad = [&](const std::string& why) { throw FileError(path, "npy shape " + shape + ": " + why); };
  while (true) {
    while (i < end && is_space(shape[i])) ++i;
    if (i >= end) break;
    if (shape[i] < '0' || shape[i] > '9') bad("expected a dimension at character " + std::to_string(i));
    uint64_t d = 0;
    for (; i < end && shape[i] >= '0' && shape[i] <= '9'; ++i) {
      d = d * 10 + uint64_t(shape[i] - '0');
      if (d > (uint64_t(1) << 62)) bad("a dimension is absurdly large");
    }
    dims.push_back(d);
    while (i < end && is_space(shape[i])) ++i;
    if (i < end && shape[i] == ',')
      ++i;
    else if (i < end)
      bad("expected ',' or ')' at character " + std::to_string(i));
  }
  return dims;
}

}  // namespace

NpyMatrix read_npy_matrix(const std::filesystem::path& path) {
  return parse_npy_matrix(detail::read_binary_file(path, "cannot open"), path);
}

NpyMatrix parse_npy_matrix(std::string_view bytes, const std::filesystem::path& path) {
  const std::string data(bytes);
  if (data.size() < 10 || data.compare(0, 6, "\x93NUMPY") != 0)
    throw FileError(path, "not a NumPy .npy file (no \\x93NUMPY magic)");
  NpyMatrix m;
  m.major = (unsigned char)data[6];
  m.minor = (unsigned char)data[7];
  auto p = reinterpret_cast<const unsigned char*>(data.data());
  size_t header_len = 0, header_start = 0;
  if (m.major == 1) {
    header_len = size_t(p[8]) | size_t(p[9]) << 8;
    header_start = 10;
  } else if (m.major == 2 || m.major == 3) {
    if (data.size() < 12) throw FileError(path, "truncated npy header");
    header_len = size_t(p[8]) | size_t(p[9]) << 8 | size_t(p[10]) << 16 | size_t(p[11]) << 24;
    header_start = 12;
  } else {
    throw FileError(path, "unsupported npy format version " + std::to_string(m.major) + "." +
                              std::to_string(m.minor) + " (1.0, 2.0 and 3.0 are read)");
  }
  if (header_len > kMaxHeaderBytes)
    throw FileError(path, "npy header of " + std::to_string(header_len) + " bytes is absurdly large");
  if (header_start + header_len > data.size()) throw FileError(path, "truncated npy header");
  const std::string header = data.substr(header_start, header_len);
  m.dtype = dict_value(header, "descr", path);
  m.dtype = m.dtype.substr(1, m.dtype.size() - 2);
  size_t item = 0;
  if (m.dtype == "<f4")
    item = 4;
  else if (m.dtype == "<f8")
    item = 8;
  else
    throw FileError(path, "dtype '" + m.dtype +
                              "' is not supported: expected little-endian float32 '<f4' or "
                              "float64 '<f8' (save with arr.astype('float32'))");
  if (dict_value(header, "fortran_order", path) != "False")
    throw FileError(path,
                    "fortran_order True is not supported: save a C-ordered array (np.ascontiguousarray)");
  const std::string shape = dict_value(header, "shape", path);
  if (shape.front() != '(') throw FileError(path, "npy shape " + shape + " is not a tuple");
  const std::vector<uint64_t> dims = parse_shape(shape, path);
  if (dims.size() != 2)
    throw FileError(path, "shape " + shape + " is not 2-D: expected (words, dims), one row per word");
  if (dims[1] < 1) throw FileError(path, "shape " + shape + " has no columns");
  const auto elements = checked_mul(dims[0], dims[1]);
  if (!elements || *elements > kMaxElements) throw FileError(path, "shape " + shape + " is absurdly large");
  m.rows = long(dims[0]);
  m.cols = long(dims[1]);
  const size_t n = size_t(*elements);
  const size_t body = header_start + header_len;
  if (data.size() - body != n * item)
    throw FileError(path, "data is " + std::to_string(data.size() - body) + " bytes, shape " + shape +
                              " of " + m.dtype + " needs " + std::to_string(n * item) +
                              " (truncated or corrupt)");
  m.data.resize(n);
  if (n == 0) {
    // nothing to copy (an empty vector's data() may be null)
  } else if (item == 4) {
    std::memcpy(m.data.data(), data.data() + body, n * 4);
  } else {
    for (size_t i = 0; i < n; ++i) {
      double d;
      std::memcpy(&d, data.data() + body + i * 8, 8);
      m.data[i] = float(d);
    }
  }
  for (size_t i = 0; i < n; ++i)
    if (!std::isfinite(m.data[i]))
      throw FileError(path, "value at row " + std::to_string(i / size_t(m.cols)) + " is not finite");
  return m;
}

void write_npy_matrix(const std::filesystem::path& path, const float* data, long rows, long cols) {
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + std::to_string(rows) + ", " +
                       std::to_string(cols) + "), }";
  // Pad with spaces so that magic + len + header + '\n' is a multiple of 64, as numpy does.
  while ((10 + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::string out = "\x93NUMPY";
  out += char(1);
  out += char(0);
  out += char(header.size() & 0xff);
  out += char((header.size() >> 8) & 0xff);
  out += header;
  out.append(reinterpret_cast<const char*>(data), size_t(rows) * size_t(cols) * 4);
  write_file_atomic(path, out);
}

PrecomputedEmbeddings::PrecomputedEmbeddings(const std::filesystem::path& npy, long words)
    : PrecomputedEmbeddings(read_npy_matrix(npy), npy, words) {}

PrecomputedEmbeddings::PrecomputedEmbeddings(NpyMatrix m, const std::filesystem::path& npy, long words)
    : path_(npy), m_(std::move(m)), words_(words) {
  if (m_.rows == words)
    pause_row_ = false;
  else if (m_.rows == words + 1)
    pause_row_ = true;
  else
    throw FileError(npy, "has " + std::to_string(m_.rows) + " rows but the recording has " +
                             std::to_string(words) + " words: expected " + std::to_string(words) +
                             " rows (one per word) or " + std::to_string(words + 1) +
                             " (plus a last row for the \",\" pause word)");
}

Eigen::MatrixXf PrecomputedEmbeddings::embed(const std::vector<WordRef>& words) const {
  Eigen::MatrixXf out = Eigen::MatrixXf::Zero(long(words.size()), m_.cols);
  for (size_t i = 0; i < words.size(); ++i) {
    const auto& w = words[i];
    long r = w.index;
    if (r < 0) {
      if (w.text != kPauseWord)
        throw Error(path_.string() + ": word '" + w.text + "' has no index into the per-word vectors");
      if (!pause_row_) continue;  // zeros
      r = words_;
    } else if (r >= words_) {
      throw Error(path_.string() + ": word '" + w.text + "' has index " + std::to_string(r) +
                  " but the file has " + std::to_string(words_) + " word rows");
    }
    out.row(long(i)) =
        Eigen::Map<const Eigen::RowVectorXf>(m_.data.data() + size_t(r) * size_t(m_.cols), m_.cols);
  }
  return out;
}

}  // namespace upperface
