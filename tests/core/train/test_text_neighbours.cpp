// Neighbour substitution's neighbour lists (text_neighbours.hpp) on the bundled embedding table,
// against a brute-force cosine ranking in double precision.
#include <doctest/doctest.h>

#include <algorithm>
#include <cctype>
#include <numeric>

#include "upperface/base/error.hpp"
#include "upperface/train/text_neighbours.hpp"

using namespace upperface;

namespace {
const EmbeddingTable& table() {
  static EmbeddingTable t =
      EmbeddingTable::load(std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets" / kBuiltinEmbeddingFile);
  return t;
}
bool letters_only(const std::string& w) {
  return std::all_of(w.begin(), w.end(), [](unsigned char c) { return std::isalpha(c) || c == '\''; });
}
}  // namespace

TEST_CASE("text neighbours: the k most similar table words by cosine, the word itself excluded") {
  const auto& t = table();
  const std::vector<std::string> labels{"pain", "happy", ",", "terrible"};
  std::vector<float> rows;
  for (const auto& w : labels) {
    const Eigen::VectorXf v = t.lookup(w).vector;
    rows.insert(rows.end(), v.data(), v.data() + v.size());
  }
  const int k = 12;
  const long vocab = 5000;
  const auto nb = train::TextNeighbours::build(t, rows, labels, k, vocab);
  CHECK(nb.k() == k);
  CHECK(nb.size() == 3);  // "," holds no letter: it keeps its own vector
  CHECK(nb.neighbour(rows.data() + 2 * 100, 0) == nullptr);

  // The candidates as the builder takes them: the first `vocab` words made of letters.
  std::vector<long> cand;
  for (long i = 0; i < t.size() && long(cand.size()) < vocab; ++i)
    if (letters_only(t.word(i)) && std::any_of(t.word(i).begin(), t.word(i).end(), ::isalpha))
      cand.push_back(i);
  for (size_t w : {size_t(0), size_t(1), size_t(3)}) {
    CAPTURE(labels[w]);
    const float* row = rows.data() + w * 100;
    const Eigen::VectorXd q = Eigen::Map<const Eigen::VectorXf>(row, 100).cast<double>();
    std::vector<std::pair<double, long>> ranked;
    for (long c : cand) {
      const Eigen::VectorXd v = t.row(c).cast<double>();
      if (v == q) continue;
      ranked.emplace_back(-q.dot(v) / (q.norm() * v.norm()), c);
    }
    std::sort(ranked.begin(), ranked.end());
    const auto words = nb.neighbour_words(row);
    REQUIRE(words.size() == size_t(k));
    for (int j = 0; j < k; ++j) {
      CAPTURE(j);
      CHECK(words[size_t(j)] != labels[w]);
      CHECK(words[size_t(j)] == t.word(ranked[size_t(j)].second));
      // The vector handed out is the table's row of that word, bit for bit.
      const Eigen::VectorXf expect = t.row(ranked[size_t(j)].second);
      CHECK(std::equal(expect.data(), expect.data() + 100, nb.neighbour(row, j)));
    }
    CHECK(nb.neighbour(row, k) == nullptr);
    CHECK(nb.neighbour(row, -1) == nullptr);
  }
  // Semantic neighbours: "pain" is near the words of suffering.
  const auto pain = nb.neighbour_words(rows.data());
  CHECK(std::find(pain.begin(), pain.end(), "suffering") != pain.end());

  // A row that was not built has no neighbours.
  std::vector<float> other(rows.begin(), rows.begin() + 100);
  other[0] += 0.5f;
  CHECK(nb.neighbour(other.data(), 0) == nullptr);
  CHECK(nb.neighbour_words(other.data()).empty());
}

TEST_CASE("text neighbours: out-of-range sizes are refused") {
  const auto& t = table();
  const Eigen::VectorXf v = t.lookup("pain").vector;
  const std::vector<float> row(v.data(), v.data() + v.size());
  const std::vector<std::string> one{"pain"};
  CHECK_THROWS_AS(train::TextNeighbours::build(t, row, one, 0, 1000), UsageError);
  CHECK_THROWS_AS(train::TextNeighbours::build(t, row, one, 101, 1000), UsageError);
  CHECK_THROWS_AS(train::TextNeighbours::build(t, row, one, 10, 10), UsageError);
  const std::vector<float> short_row(row.begin(), row.begin() + 50);
  CHECK_THROWS_AS(train::TextNeighbours::build(t, short_row, one, 10, 1000), Error);
}
