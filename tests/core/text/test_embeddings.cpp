// Word embeddings: the built-in table (lookup, fallbacks, integrity checks) and .npy per-word vectors.
#include <doctest/doctest.h>

#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

using namespace upperface;

namespace {
const std::filesystem::path kTable =
    std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / kBuiltinEmbeddingFile;
const std::filesystem::path kNpy = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "tests/fixtures/npy";

const EmbeddingTable& table() {
  static EmbeddingTable t = EmbeddingTable::load(kTable);
  return t;
}
float cosine(const Eigen::VectorXf& a, const Eigen::VectorXf& b) { return a.dot(b) / (a.norm() * b.norm()); }

std::string read_all(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}
void write_all(const std::filesystem::path& p, const std::string& s) {
  std::ofstream f(p, std::ios::binary);
  f << s;
}
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST_CASE("the built-in table is GloVe's 50,000 most frequent words in frequency order") {
  const auto& t = table();
  CHECK(t.name() == "wink-glove-100d-50k");
  CHECK(t.dim() == 100);
  CHECK(t.size() == 50000);
  // GloVe 6B's vocabulary starts "the , . of to and in" (counts from Wikipedia + Gigaword).
  const char* first[] = {"the", ",", ".", "of", "to", "and", "in"};
  for (int i = 0; i < 7; ++i) CHECK(t.word(i) == first[i]);
}

TEST_CASE("8-bit rows stay within half a quantisation step of the published GloVe values") {
  // glove.6B.100d.txt, first line ("the"), first five values.
  const float the[] = {-0.038194f, -0.24487f, 0.72812f, -0.39961f, 0.083172f};
  auto v = table().row(0);
  for (int d = 0; d < 5; ++d) CHECK(std::abs(v[d] - the[d]) < 0.02f);
}

TEST_CASE("lookup falls back through folding, stripping, splitting, sub-words, then unknown") {
  const auto& t = table();
  CHECK(t.lookup("the").match == EmbeddingMatch::exact);
  auto hello = t.lookup("Hello");
  CHECK(hello.match == EmbeddingMatch::folded);
  CHECK(hello.vector.isApprox(t.row(t.rank("hello"))));
  auto trail = t.lookup("\"Trail,");
  CHECK(trail.match == EmbeddingMatch::stripped);
  CHECK(trail.vector.isApprox(t.row(t.rank("trail"))));
  auto dont = t.lookup("don't");
  CHECK(dont.match == EmbeddingMatch::split);
  CHECK(dont.vector.isApprox((t.row(t.rank("do")) + t.row(t.rank("not"))) / 2));
  CHECK(t.lookup("wouldn\u2019t").pieces == std::vector<std::string>{"would", "not"});
  CHECK(t.lookup("can't").pieces == std::vector<std::string>{"can", "not"});
  CHECK(t.lookup("a").match == EmbeddingMatch::alias);
  CHECK(t.lookup("I").pieces == std::vector<std::string>{"me"});
  CHECK(t.lookup("I'm").pieces == std::vector<std::string>{"me", "am"});
  CHECK(t.lookup("U.S.").pieces == std::vector<std::string>{"us"});
  CHECK(t.lookup("1996").pieces == std::vector<std::string>{"one", "nine", "nine", "six"});
  auto sub = t.lookup("antidisestablishmentarianism");
  CHECK(sub.match == EmbeddingMatch::subword);
  std::string joined;
  for (auto& p : sub.pieces) joined += p;
  CHECK(joined == "antidisestablishmentarianism");
  CHECK(sub.pieces.size() >= 2);
  auto unk = t.lookup("Zqxjkv");
  CHECK(unk.match == EmbeddingMatch::unknown);
  CHECK(unk.vector.isApprox(t.unknown()));
}

TEST_CASE("',' has its own vector, and neighbours are semantic") {
  const auto& t = table();
  auto comma = t.lookup(",").vector;
  CHECK(comma.isApprox(t.row(1)));
  CHECK_FALSE(comma.isApprox(t.unknown()));
  CHECK_FALSE(comma.isApprox(t.lookup(".").vector));
  auto king = t.lookup("king").vector;
  CHECK(cosine(king, t.lookup("queen").vector) > cosine(king, t.lookup("carrot").vector) + 0.3f);
  auto m = t.embed({{"happy", 0}, {",", -1}, {"Glad", 1}});
  CHECK(m.rows() == 3);
  CHECK(m.cols() == 100);
  CHECK(cosine(m.row(0).transpose(), m.row(2).transpose()) > 0.5f);
}

TEST_CASE("a damaged table is refused with one clear error") {
  auto dir = test::scratch("embedding_table_bad");
  const std::string good = read_all(kTable);
  auto flipped = good;
  flipped[flipped.size() / 2] ^= 0x20;
  write_all(dir / "flipped.ufemb", flipped);
  CHECK(error_of([&] { EmbeddingTable::load(dir / "flipped.ufemb"); }).find("checksum mismatch") !=
        std::string::npos);
  write_all(dir / "short.ufemb", good.substr(0, good.size() - 100));
  CHECK(error_of([&] { EmbeddingTable::load(dir / "short.ufemb"); }).find("disagrees with its header") !=
        std::string::npos);
  write_all(dir / "tiny.ufemb", good.substr(0, 20));
  CHECK(error_of([&] { EmbeddingTable::load(dir / "tiny.ufemb"); }).find("truncated") != std::string::npos);
  write_all(dir / "magic.ufemb", "NOTATABLE" + good.substr(9));
  CHECK(error_of([&] { EmbeddingTable::load(dir / "magic.ufemb"); }).find("bad magic") != std::string::npos);
  CHECK(error_of([&] { EmbeddingTable::load(dir / "absent.ufemb"); }).find("absent.ufemb: cannot open") !=
        std::string::npos);
}

TEST_CASE("npy files as numpy writes them: versions 1.0/2.0/3.0, <f4 and <f8") {
  for (const char* name : {"f4_3x4.npy", "f8_3x4.npy", "f4_3x4_v2.npy", "f4_3x4_v3.npy"}) {
    CAPTURE(name);
    auto m = read_npy_matrix(kNpy / name);
    REQUIRE(m.rows == 3);
    REQUIRE(m.cols == 4);
    for (int i = 0; i < 12; ++i) CHECK(m.data[size_t(i)] == doctest::Approx(i * 0.25 - 1.0));
  }
  CHECK(read_npy_matrix(kNpy / "f4_3x4_v3.npy").major == 3);
}

TEST_CASE("npy writer produces numpy's exact bytes") {
  auto m = read_npy_matrix(kNpy / "f4_3x4.npy");
  auto out = test::scratch("npy_write") / "w.npy";
  write_npy_matrix(out, m.data.data(), 3, 4);
  CHECK(read_all(out) == read_all(kNpy / "f4_3x4.npy"));
}

TEST_CASE("malformed npy files get one clear error each") {
  auto err = [](const char* name) { return error_of([&] { read_npy_matrix(kNpy / name); }); };
  CHECK(err("i4_3x4.npy").find("dtype '<i4' is not supported") != std::string::npos);
  CHECK(err("be_f4_3x4.npy").find("dtype '>f4'") != std::string::npos);
  CHECK(err("fortran_3x4.npy").find("fortran_order True") != std::string::npos);
  CHECK(err("f4_1d.npy").find("not 2-D") != std::string::npos);
  CHECK(err("f4_2x3x2.npy").find("not 2-D") != std::string::npos);
  CHECK(err("truncated.npy").find("truncated") != std::string::npos);
  CHECK(err("truncated.npy").rfind((kNpy / "truncated.npy").string() + ": ", 0) == 0);
  CHECK(err("make_fixtures.py").find("not a NumPy .npy file") != std::string::npos);
}

TEST_CASE("precomputed vectors: one row per word, an optional ',' row, row count checked") {
  PrecomputedEmbeddings e(kNpy / "f4_3x4.npy", 3);
  CHECK(e.name() == "precomputed");
  CHECK(e.dim() == 4);
  CHECK_FALSE(e.has_pause_row());
  auto m = e.embed({{"b", 1}, {",", -1}, {"a", 0}});
  CHECK(m(0, 0) == doctest::Approx(0.0));  // row 1 = 4*0.25 - 1
  CHECK(m.row(1).isZero());                // no pause row: zeros
  CHECK(m(2, 3) == doctest::Approx(-0.25));
  PrecomputedEmbeddings p(kNpy / "f4_4x4_pause.npy", 3);
  CHECK(p.has_pause_row());
  CHECK(p.embed({{",", -1}})(0, 2) == doctest::Approx(9.0));
  CHECK(error_of([&] {
          PrecomputedEmbeddings(kNpy / "f4_3x4.npy", 5);
        }).find("has 3 rows but the recording has 5 words") != std::string::npos);
  CHECK(error_of([&] { e.embed({{"x", 3}}); }).find("index 3") != std::string::npos);
  CHECK(error_of([&] { e.embed({{"x", -1}}); }).find("'x' has no index") != std::string::npos);
}

TEST_CASE("the converter: frequency order, unknown = mean of the words left out, deterministic bytes") {
  auto dir = test::scratch("embedding_build");
  // A miniature of wink's layout: words in frequency order; vectors keyed by word, each
  // [dims..., l2 norm, word index], in an order different from the words list.
  write_all(dir / "mini.json",
            R"({"precision":8,"l2NormIndex":3,"wordIndex":4,"size":5,"dimensions":3,)"
            R"("words":["the",",","cat","dog","emu"],)"
            R"("vectors":{"dog":[1,2,3,3.74,3],"the":[0.5,-0.25,1.0,1.14,0],",":[-1,0,0,1,1],)"
            R"("emu":[3,2,1,3.74,4],"cat":[0.1,0.2,-0.3,0.37,2]},"unkVector":[0,0,0,-1]})");
  auto st = build_embedding_table(dir / "mini.json", dir / "a.ufemb", 3, "mini");
  CHECK(st.source_words == 5);
  CHECK(st.kept == 3);
  build_embedding_table(dir / "mini.json", dir / "b.ufemb", 3, "mini");
  CHECK(read_all(dir / "a.ufemb") == read_all(dir / "b.ufemb"));
  auto t = EmbeddingTable::load(dir / "a.ufemb");
  CHECK(t.name() == "mini");
  CHECK(t.dim() == 3);
  REQUIRE(t.size() == 3);
  CHECK(t.word(0) == "the");
  CHECK(t.word(2) == "cat");
  CHECK(t.rank("dog") == -1);
  const float the[] = {0.5f, -0.25f, 1.0f};
  for (int d = 0; d < 3; ++d) CHECK(std::abs(t.row(0)[d] - the[d]) <= 1.0f / 127 / 2 + 1e-6f);
  // <unk> = mean of dog and emu = (2, 2, 2).
  for (int d = 0; d < 3; ++d) CHECK(t.unknown()[d] == doctest::Approx(2.0).epsilon(0.01));
  CHECK(t.lookup("dog").match == EmbeddingMatch::unknown);

  write_all(dir / "bad.json",
            R"({"size":2,"dimensions":3,"words":["a","b"],"vectors":{"a":[1,2,0],"b":[1,2,3,4,1]}})");
  CHECK(error_of([&] {
          build_embedding_table(dir / "bad.json", dir / "c.ufemb", 1, "x");
        }).find("vector of 'a' has 3 numbers, expected 5") != std::string::npos);
  write_all(dir / "trunc.json", R"({"size":2,"dimensions":3,"words":["a","b"],"vectors":{"a":[1,2)");
  CHECK(error_of([&] {
          build_embedding_table(dir / "trunc.json", dir / "c.ufemb", 1, "x");
        }).find("JSON error") != std::string::npos);
  CHECK_FALSE(std::filesystem::exists(dir / "c.ufemb"));
}

TEST_CASE("load_builtin_embeddings finds the bundled table by name") {
  auto t = load_builtin_embeddings(std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets");
  CHECK(t.name() == kBuiltinEmbeddingName);
  CHECK_THROWS_WITH_AS(load_builtin_embeddings("/nonexistent"), doctest::Contains("cannot open"), FileError);
}
