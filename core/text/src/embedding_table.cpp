// The built-in 8-bit embedding table: loading with checks, lookup with fallbacks, and the converter.
#include "upperface/text/embedding_table.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>

#include "binary_file.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

namespace upperface {

namespace {

constexpr char kMagic[8] = {'U', 'F', 'E', 'M', 'B', 'T', 'A', 'B'};
constexpr uint32_t kVersion = 1;
constexpr size_t kHeaderBytes = 64;
constexpr size_t kNameBytes = 32;
constexpr size_t kMaxSubwordBytes = 64;  // longer tokens go straight to the unknown row

uint32_t get_u32(const unsigned char* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}
uint64_t get_u64(const unsigned char* p) { return uint64_t(get_u32(p)) | uint64_t(get_u32(p + 4)) << 32; }
void put_u32(std::string& s, uint32_t v) {
  for (int i = 0; i < 4; ++i) s.push_back(char((v >> (8 * i)) & 0xff));
}
void put_u64(std::string& s, uint64_t v) {
  for (int i = 0; i < 8; ++i) s.push_back(char((v >> (8 * i)) & 0xff));
}
void put_f32(std::string& s, float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  put_u32(s, u);
}

bool is_ascii_punct(unsigned char c) { return c < 0x80 && std::ispunct(c); }

// Lower-cases ASCII and turns the typographic apostrophe U+2019 into '.
std::string ascii_lower(std::string_view w) {
  std::string s;
  s.reserve(w.size());
  for (size_t i = 0; i < w.size(); ++i) {
    char c = w[i];
    if (w.substr(i, 3) == "\u2019") {
      s += '\'';
      i += 2;
    } else {
      s += (c >= 'A' && c <= 'Z') ? char(c - 'A' + 'a') : c;
    }
  }
  return s;
}

std::string strip_punct(std::string_view w) {
  size_t b = 0, e = w.size();
  while (b < e && is_ascii_punct((unsigned char)w[b])) ++b;
  while (e > b && is_ascii_punct((unsigned char)w[e - 1])) --e;
  return std::string(w.substr(b, e - b));
}

// wink's list drops every single-letter token, the words "a" and "I" included: stand-ins.
std::string_view alias_of(std::string_view w) {
  if (w == "a") return "an";
  if (w == "i") return "me";
  return {};
}

}  // namespace

uint64_t fnv1a64(const void* data, size_t n, uint64_t h) {
  auto p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
  return h;
}

std::string_view to_string(EmbeddingMatch m) {
  switch (m) {
    case EmbeddingMatch::exact:
      return "exact";
    case EmbeddingMatch::folded:
      return "folded";
    case EmbeddingMatch::alias:
      return "alias";
    case EmbeddingMatch::stripped:
      return "stripped";
    case EmbeddingMatch::split:
      return "split";
    case EmbeddingMatch::subword:
      return "subword";
    case EmbeddingMatch::unknown:
      return "unknown";
  }
  return "?";
}

// ---- loading ----

EmbeddingTable EmbeddingTable::load(const std::filesystem::path& path) {
  const std::string data = detail::read_binary_file(path, "cannot open the embedding table");
  auto p = reinterpret_cast<const unsigned char*>(data.data());
  if (data.size() < kHeaderBytes)
    throw FileError(path, "truncated: " + std::to_string(data.size()) + " bytes, a table header needs " +
                              std::to_string(kHeaderBytes));
  if (std::memcmp(p, kMagic, 8) != 0) throw FileError(path, "not an upperface embedding table (bad magic)");
  uint32_t version = get_u32(p + 8);
  if (version != kVersion)
    throw FileError(path, "unsupported table version " + std::to_string(version) + " (this build reads 1)");
  const uint64_t words = get_u32(p + 12), dim = get_u32(p + 16), word_bytes = get_u32(p + 20);
  const uint64_t checksum = get_u64(p + 24);
  if (dim < 1 || dim > 4096) throw FileError(path, "absurd dimension " + std::to_string(dim));
  if (words < 1 || words > 10'000'000) throw FileError(path, "absurd word count " + std::to_string(words));
  const uint64_t expect = kHeaderBytes + (words + 1) * (4 + dim) + word_bytes;
  if (data.size() != expect)
    throw FileError(path, "size " + std::to_string(data.size()) + " bytes disagrees with its header (" +
                              std::to_string(words) + " words x " + std::to_string(dim) + " dims: expected " +
                              std::to_string(expect) + "); truncated or corrupt");
  uint64_t got = fnv1a64(p + kHeaderBytes, data.size() - kHeaderBytes);
  if (got != checksum) throw FileError(path, "checksum mismatch: the table is corrupt");

  EmbeddingTable t;
  const char* name = reinterpret_cast<const char*>(p + 32);
  t.name_ = std::string(name, strnlen(name, kNameBytes));
  if (t.name_.empty()) throw FileError(path, "the table has no source name");
  t.dim_ = int(dim);
  t.scales_.resize(words + 1);
  t.q_.resize((words + 1) * dim);
  const unsigned char* r = p + kHeaderBytes;
  for (uint64_t i = 0; i <= words; ++i, r += 4 + dim) {
    uint32_t u = get_u32(r);
    float s;
    std::memcpy(&s, &u, 4);
    if (!std::isfinite(s) || s < 0) throw FileError(path, "row " + std::to_string(i) + " has a bad scale");
    t.scales_[i] = s;
    std::memcpy(t.q_.data() + i * dim, r + 4, dim);
  }
  const unsigned char* w = r;
  const unsigned char* end = w + word_bytes;
  t.words_.reserve(words);
  t.index_.reserve(words * 2);
  for (uint64_t i = 0; i < words; ++i) {
    if (w >= end) throw FileError(path, "word block ends after " + std::to_string(i) + " words");
    size_t len = *w++;
    if (len == 0 || w + len > end) throw FileError(path, "word " + std::to_string(i) + " is malformed");
    t.words_.emplace_back(reinterpret_cast<const char*>(w), len);
    t.index_.emplace(t.words_.back(), long(i));
    w += len;
  }
  if (w != end) throw FileError(path, "word block has trailing bytes");
  return t;
}

EmbeddingTable load_builtin_embeddings(const std::filesystem::path& assets_dir) {
  const auto path = assets_dir / kBuiltinEmbeddingFile;
  auto t = EmbeddingTable::load(path);
  if (t.name() != kBuiltinEmbeddingName)
    throw FileError(path, "holds the table '" + t.name() + "', expected '" + kBuiltinEmbeddingName + "'");
  return t;
}

// ---- lookup ----

long EmbeddingTable::rank(std::string_view word) const {
  auto it = index_.find(std::string(word));
  return it == index_.end() ? -1 : it->second;
}

Eigen::VectorXf EmbeddingTable::row(long r) const {
  if (r < 0 || r > size()) throw Error("embedding row " + std::to_string(r) + " out of range");
  Eigen::VectorXf v(dim_);
  const int8_t* q = q_.data() + size_t(r) * size_t(dim_);
  for (int d = 0; d < dim_; ++d) v[d] = float(q[d]) * scales_[size_t(r)];
  return v;
}

// Minimum number of known pieces (each >= 2 bytes) that spell `w` exactly; empty if none do.
std::vector<long> EmbeddingTable::subword_ranks(std::string_view w) const {
  const size_t n = w.size();
  if (n < 2 || n > kMaxSubwordBytes) return {};
  constexpr int kInf = std::numeric_limits<int>::max();
  std::vector<int> best(n + 1, kInf);
  std::vector<long> piece(n + 1, -1);
  std::vector<size_t> from(n + 1, 0);
  best[0] = 0;
  for (size_t i = 0; i < n; ++i) {
    if (best[i] == kInf) continue;
    for (size_t l = n - i; l >= 2; --l) {  // longer pieces first: ties keep the longest first piece
      long r = rank(w.substr(i, l));
      if (r >= 0 && best[i] + 1 < best[i + l]) {
        best[i + l] = best[i] + 1;
        piece[i + l] = r;
        from[i + l] = i;
      }
    }
  }
  if (best[n] == kInf) return {};
  std::vector<long> out;
  for (size_t at = n; at > 0; at = from[at]) out.push_back(piece[at]);
  std::reverse(out.begin(), out.end());
  return out;
}

// GloVe's tokenizer splits clitics ("do n't") and wink's list keeps no clitic tokens, so a clitic
// is spelled out ("n't" -> not, "'ll" -> will; possessive "'s" is dropped); hyphenated and slashed
// compounds are split into their parts.
std::vector<long> EmbeddingTable::split_ranks(std::string_view w) const {
  static const std::pair<std::string_view, std::string_view> kClitics[] = {
      {"n't", "not"}, {"'re", "are"},  {"'ll", "will"}, {"'ve", "have"},
      {"'m", "am"},   {"'d", "would"}, {"'s", ""}};
  static const std::pair<std::string_view, std::string_view> kStems[] = {
      {"ca", "can"}, {"wo", "will"}, {"sha", "shall"}};
  std::vector<std::string> parts;
  if (w.find('\'') != std::string_view::npos) {
    for (auto [clitic, full] : kClitics) {
      if (w.size() > clitic.size() && w.substr(w.size() - clitic.size()) == clitic) {
        std::string stem(w.substr(0, w.size() - clitic.size()));
        for (auto [short_stem, full_stem] : kStems)
          if (stem == short_stem) stem = full_stem;
        parts.push_back(stem);
        if (!full.empty()) parts.emplace_back(full);
        break;
      }
    }
    if (parts.empty()) {  // an apostrophe elsewhere ("o'clock", "rock'n'roll"): drop it
      std::string joined;
      for (char c : w)
        if (c != '\'') joined += c;
      parts.push_back(joined);
    }
  } else if (w.find_first_of("-/") != std::string_view::npos) {
    size_t b = 0;
    while (b <= w.size()) {
      size_t e = w.find_first_of("-/", b);
      if (e == std::string_view::npos) e = w.size();
      if (e > b) parts.emplace_back(w.substr(b, e - b));
      b = e + 1;
    }
  } else if (w.find('.') != std::string_view::npos) {  // abbreviations: "u.s" -> us
    std::string joined;
    for (char c : w)
      if (c != '.') joined += c;
    parts.push_back(joined);
  } else if (w.find_first_not_of("0123456789,.") == std::string_view::npos) {
    // wink keeps no numerals: a number is the mean of its spelled digits ("1996" -> one nine nine six).
    static const char* kDigits[] = {"zero", "one", "two",   "three", "four",
                                    "five", "six", "seven", "eight", "nine"};
    for (char c : w)
      if (c >= '0' && c <= '9') parts.emplace_back(kDigits[c - '0']);
  }
  if (parts.empty() || (parts.size() == 1 && parts[0] == w)) return {};
  std::vector<long> out;
  for (const auto& part : parts) {
    if (part.empty()) return {};
    long r = rank(part);
    if (r < 0 && !alias_of(part).empty()) r = rank(alias_of(part));
    if (r >= 0) {
      out.push_back(r);
      continue;
    }
    auto sub = subword_ranks(part);
    if (sub.empty()) return {};
    out.insert(out.end(), sub.begin(), sub.end());
  }
  return out;
}

EmbeddingTable::Lookup EmbeddingTable::lookup(std::string_view word) const {
  Lookup out;
  auto found = [&](long r, EmbeddingMatch m) {
    out.vector = row(r);
    out.match = m;
    out.pieces = {words_[size_t(r)]};
    return out;
  };
  auto mean_of = [&](const std::vector<long>& ranks, EmbeddingMatch m) {
    out.vector = Eigen::VectorXf::Zero(dim_);
    for (long r : ranks) {
      out.vector += row(r);
      out.pieces.push_back(words_[size_t(r)]);
    }
    out.vector /= float(ranks.size());
    out.match = m;
    return out;
  };
  if (long r = rank(word); r >= 0) return found(r, EmbeddingMatch::exact);
  const std::string lower = ascii_lower(word);
  if (long r = rank(lower); r >= 0) return found(r, EmbeddingMatch::folded);
  if (auto a = alias_of(lower); !a.empty())
    if (long r = rank(a); r >= 0) return found(r, EmbeddingMatch::alias);
  const std::string bare = strip_punct(lower);
  if (!bare.empty() && bare != lower)
    if (long r = rank(bare); r >= 0) return found(r, EmbeddingMatch::stripped);
  if (!bare.empty()) {
    if (auto parts = split_ranks(bare); !parts.empty()) return mean_of(parts, EmbeddingMatch::split);
    if (auto pieces = subword_ranks(bare); !pieces.empty()) return mean_of(pieces, EmbeddingMatch::subword);
  }
  out.vector = unknown();
  out.match = EmbeddingMatch::unknown;
  return out;
}

Eigen::MatrixXf EmbeddingTable::embed(const std::vector<WordRef>& words) const {
  Eigen::MatrixXf m(long(words.size()), dim_);
  for (size_t i = 0; i < words.size(); ++i) m.row(long(i)) = lookup(words[i].text).vector.transpose();
  return m;
}

// ---- the converter ----

namespace {

// Streams wink's JSON: {"size":N,"dimensions":D,"words":[...],"vectors":{"w":[D values, l2norm,
// wordIndex],...},...}. Keeps vectors of the first `keep` words and sums the others (for <unk>).
class WinkSax : public nlohmann::json_sax<nlohmann::json> {
 public:
  explicit WinkSax(long keep, const Progress& progress) : keep_(keep), progress_(progress) {}
  long keep_;
  const Progress& progress_;
  int depth = 0;
  std::string top_key, word_key;
  std::vector<std::string> words;
  std::vector<std::vector<double>> kept;  // (keep, D + 2)
  std::vector<std::string> kept_keys;
  std::vector<double> rest_sum;
  long rest_count = 0, vectors_seen = 0, declared_size = -1, declared_dim = -1;
  std::vector<double> cur;
  std::string error;

  bool fail(std::string e) {
    error = std::move(e);
    return false;
  }
  bool number(double v) {
    if (depth == 1) {
      if (top_key == "size") declared_size = long(v);
      if (top_key == "dimensions") declared_dim = long(v);
    } else if (depth == 3 && top_key == "vectors") {
      cur.push_back(v);
    }
    return true;
  }
  bool null() override { return depth <= 1 || fail("unexpected null"); }
  bool boolean(bool) override { return depth <= 1 || fail("unexpected boolean"); }
  bool number_integer(number_integer_t v) override { return number(double(v)); }
  bool number_unsigned(number_unsigned_t v) override { return number(double(v)); }
  bool number_float(number_float_t v, const string_t&) override { return number(v); }
  bool string(string_t& s) override {
    if (depth == 2 && top_key == "words") words.push_back(s);
    return true;
  }
  bool binary(binary_t&) override { return fail("unexpected binary"); }
  bool start_object(std::size_t) override {
    ++depth;
    return true;
  }
  bool end_object() override {
    --depth;
    return true;
  }
  bool key(string_t& k) override {
    if (depth == 1) top_key = k;
    if (depth == 2) word_key = k;
    return true;
  }
  bool start_array(std::size_t) override {
    ++depth;
    if (depth == 3) cur.clear();
    return true;
  }
  bool end_array() override {
    if (depth == 3 && top_key == "vectors") {
      if (declared_dim <= 0) return fail("\"dimensions\" must come before \"vectors\"");
      if (long(cur.size()) != declared_dim + 2)
        return fail("vector of '" + word_key + "' has " + std::to_string(cur.size()) + " numbers, expected " +
                    std::to_string(declared_dim + 2) + " (dims, l2 norm, word index)");
      long idx = long(cur.back());
      if (idx < 0) return fail("vector of '" + word_key + "' has a negative word index");
      if (idx < keep_) {
        if (kept.empty()) kept.resize(size_t(keep_)), kept_keys.resize(size_t(keep_));
        kept[size_t(idx)] = cur;
        kept_keys[size_t(idx)] = word_key;
      } else {
        if (rest_sum.empty()) rest_sum.assign(size_t(declared_dim), 0.0);
        for (long d = 0; d < declared_dim; ++d) rest_sum[size_t(d)] += cur[size_t(d)];
        ++rest_count;
      }
      if (++vectors_seen % 20000 == 0)
        progress_(vectors_seen, std::max(declared_size, vectors_seen), "vectors");
    }
    --depth;
    return true;
  }
  bool parse_error(std::size_t pos, const std::string&, const nlohmann::detail::exception& ex) override {
    return fail("JSON error at byte " + std::to_string(pos) + ": " + ex.what());
  }
};

}  // namespace

EmbeddingBuildStats build_embedding_table(const std::filesystem::path& wink_json,
                                          const std::filesystem::path& out, long keep,
                                          const std::string& name, const Progress& progress) {
  if (keep < 1) throw Error("the number of words to keep must be positive");
  if (name.empty() || name.size() >= kNameBytes) throw Error("table name must be 1..31 bytes");
  std::ifstream f(wink_json, std::ios::binary);
  if (!f) throw FileError(wink_json, "cannot open");
  WinkSax sax(keep, progress);
  bool ok = nlohmann::json::sax_parse(f, &sax);
  if (!ok) throw FileError(wink_json, sax.error.empty() ? "malformed JSON" : sax.error);
  if (sax.declared_dim <= 0) throw FileError(wink_json, "no \"dimensions\"");
  if (long(sax.words.size()) < keep)
    throw FileError(wink_json, "only " + std::to_string(sax.words.size()) + " words, cannot keep " +
                                   std::to_string(keep));
  if (sax.declared_size >= 0 && sax.declared_size != long(sax.words.size()))
    throw FileError(wink_json, "\"size\" " + std::to_string(sax.declared_size) + " disagrees with " +
                                   std::to_string(sax.words.size()) + " words");
  const long dim = sax.declared_dim;
  for (long i = 0; i < keep; ++i) {
    if (sax.kept.empty() || sax.kept[size_t(i)].empty())
      throw FileError(wink_json,
                      "word " + std::to_string(i) + " ('" + sax.words[size_t(i)] + "') has no vector");
    if (sax.kept_keys[size_t(i)] != sax.words[size_t(i)])
      throw FileError(wink_json, "word index " + std::to_string(i) + " names '" + sax.kept_keys[size_t(i)] +
                                     "' but the words list has '" + sax.words[size_t(i)] + "'");
    if (sax.words[size_t(i)].empty() || sax.words[size_t(i)].size() > 255)
      throw FileError(wink_json, "word " + std::to_string(i) + " is empty or longer than 255 bytes");
  }
  if (sax.rest_count == 0) throw FileError(wink_json, "no words left out to form the unknown vector");

  EmbeddingBuildStats st;
  st.source_words = long(sax.words.size());
  st.kept = keep;
  st.dim = dim;
  std::string body;
  body.reserve(size_t(keep + 1) * size_t(4 + dim) + size_t(keep) * 10);
  auto add_row = [&](const double* v) {
    double amax = 0;
    for (long d = 0; d < dim; ++d) amax = std::max(amax, std::abs(v[d]));
    const float scale = float(amax / 127.0);
    put_f32(body, scale);
    for (long d = 0; d < dim; ++d) {
      double q = scale > 0 ? std::nearbyint(v[d] / double(scale)) : 0.0;
      q = std::clamp(q, -127.0, 127.0);
      body.push_back(char(int8_t(q)));
      st.max_abs_error = std::max(st.max_abs_error, std::abs(q * double(scale) - v[d]));
    }
  };
  for (long i = 0; i < keep; ++i) add_row(sax.kept[size_t(i)].data());
  std::vector<double> unk(static_cast<size_t>(dim));
  for (long d = 0; d < dim; ++d) unk[size_t(d)] = sax.rest_sum[size_t(d)] / double(sax.rest_count);
  add_row(unk.data());
  size_t words_start = body.size();
  for (long i = 0; i < keep; ++i) {
    body.push_back(char(uint8_t(sax.words[size_t(i)].size())));
    body += sax.words[size_t(i)];
  }
  const size_t word_bytes = body.size() - words_start;

  std::string file(kMagic, 8);
  put_u32(file, kVersion);
  put_u32(file, uint32_t(keep));
  put_u32(file, uint32_t(dim));
  put_u32(file, uint32_t(word_bytes));
  st.checksum = fnv1a64(body.data(), body.size());
  put_u64(file, st.checksum);
  std::string nm(kNameBytes, '\0');
  std::memcpy(nm.data(), name.data(), name.size());
  file += nm;
  file += body;

  write_file_atomic(out, file);
  progress(st.source_words, st.source_words, "done");
  return st;
}

}  // namespace upperface
