// The corpus format: round trip of features, splits, batching, and clear errors on bad folders.
#include <doctest/doctest.h>

#include <fstream>
#include <set>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/train/corpus.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
CorpusConfig small_cfg() {
  CorpusConfig c;
  c.bins = 8;
  c.f0_frames_per_word = 6;
  c.text_dim = 3;
  c.max_frames = 40;
  c.text_embedding = "test-table";
  return c;
}
std::string slurp(const std::filesystem::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(f)), {});
}
void spit(const std::filesystem::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }
}  // namespace

TEST_CASE("corpus: features written and read back unchanged - manifest names speakers and recordings") {
  auto dir = test::scratch("corpus_roundtrip");
  auto cfg = small_cfg();
  auto recs = synthetic_recordings(cfg, 4, 2, 5, 7);
  write_corpus(dir, cfg, recs, {}, SplitOptions{3, {}, {}});
  auto c = Corpus::open(dir);
  REQUIRE(c.recordings().size() == 8);
  CHECK(c.num_ipus() == 40);
  CHECK(c.synthetic());
  CHECK(c.config().text_embedding == "test-table");
  for (size_t r = 0; r < recs.size(); ++r) {
    const auto& a = recs[r];
    const auto& b = c.recordings()[r];
    CHECK(a.id == b.id);
    CHECK(a.speaker == b.speaker);
    REQUIRE(a.ipus.size() == b.ipus.size());
    for (size_t i = 0; i < a.ipus.size(); ++i) {
      CHECK(a.ipus[i].f0 == b.ipus[i].f0);
      CHECK(a.ipus[i].f0_len == b.ipus[i].f0_len);
      CHECK(a.ipus[i].text == b.ipus[i].text);
      CHECK(a.ipus[i].word_pos == b.ipus[i].word_pos);
      CHECK(a.ipus[i].targets == b.ipus[i].targets);
      CHECK(a.ipus[i].values == b.ipus[i].values);
      CHECK(a.ipus[i].words == b.ipus[i].words);
      CHECK(a.ipus[i].start_s == b.ipus[i].start_s);
    }
  }
  auto m = nlohmann::json::parse(slurp(dir / "manifest.json"));
  CHECK(m["format"] == "upperface-corpus");
  CHECK(m["recordings"][0]["speaker"] == "syn_s0");
  CHECK(m["synthetic"] == true);
}

TEST_CASE("corpus splits: SD is 80/10/10 of all IPUs - SI holds whole speakers out") {
  auto cfg = small_cfg();
  auto recs = synthetic_recordings(cfg, 10, 1, 10, 1);  // 10 speakers, 100 IPUs
  auto splits = make_splits(recs, SplitOptions{5, {}, {}});
  REQUIRE(splits.size() == 2);
  const auto& sd = splits[0];
  CHECK(sd.train.size() == 80);
  CHECK(sd.val.size() == 10);
  CHECK(sd.test.size() == 10);
  std::set<std::pair<int, int>> seen;
  for (const auto* part : {&sd.train, &sd.val, &sd.test})
    for (const auto& r : *part) seen.insert({r.recording, r.ipu});
  CHECK(seen.size() == 100);
  // Another seed, another shuffle; the same seed, the same one.
  CHECK(make_splits(recs, SplitOptions{6, {}, {}})[0].val != sd.val);
  CHECK(make_splits(recs, SplitOptions{5, {}, {}})[0].val == sd.val);

  const auto& si = splits[1];
  CHECK(si.val_speakers.size() == 1);
  CHECK(si.test_speakers.size() == 1);
  CHECK(si.val_speakers != si.test_speakers);
  for (const auto& r : si.train) {
    const auto& spk = recs[size_t(r.recording)].speaker;
    CHECK(spk != si.val_speakers[0]);
    CHECK(spk != si.test_speakers[0]);
  }
  for (const auto& r : si.test) CHECK(recs[size_t(r.recording)].speaker == si.test_speakers[0]);
  CHECK(si.train.size() + si.val.size() + si.test.size() == 100);

  auto named = make_splits(recs, SplitOptions{5, {"syn_s3"}, {"syn_s4", "syn_s5"}});
  CHECK(named[1].test.size() == 20);
  CHECK_THROWS_WITH_AS(make_splits(recs, SplitOptions{5, {"nobody"}, {}}), doctest::Contains("'nobody'"),
                       Error);
}

TEST_CASE("corpus splits: augmenting copies train with their originals and change no original's split") {
  auto cfg = small_cfg();
  const auto recs = synthetic_recordings(cfg, 6, 2, 5, 3);  // 6 speakers x 2 recordings x 5 IPUs
  const SplitOptions so{4, {"syn_s1"}, {"syn_s2"}};
  const auto plain = make_splits(recs, so);
  // Two copies of every recording, interleaved after their originals (as `corpus demo` lists them).
  std::vector<RecordingFeatures> aug;
  std::vector<int> original_index;  // index in `recs` of each entry of `aug`, -1 for a copy
  for (size_t r = 0; r < recs.size(); ++r) {
    aug.push_back(recs[r]);
    original_index.push_back(int(r));
    for (int k = 2; k <= 3; ++k) {
      RecordingFeatures c = recs[r];
      c.id += "_g" + std::to_string(k);
      c.augments = recs[r].id;
      aug.push_back(std::move(c));
      original_index.push_back(-1);
    }
  }
  const auto splits = make_splits(aug, so);
  REQUIRE(splits.size() == 2);
  for (size_t s = 0; s < 2; ++s) {
    CAPTURE(splits[s].name);
    // The originals' sets, mapped back to `recs`, are exactly the plain corpus's.
    auto originals = [&](const std::vector<IpuRef>& v) {
      std::vector<IpuRef> out;
      for (const auto& x : v)
        if (original_index[size_t(x.recording)] >= 0) out.push_back({original_index[size_t(x.recording)], x.ipu});
      return out;
    };
    CHECK(originals(splits[s].train) == plain[s].train);
    CHECK(originals(splits[s].val) == plain[s].val);
    CHECK(originals(splits[s].test) == plain[s].test);
    // Copies only in training, each exactly where its original trains: twice the originals' count.
    for (const auto* part : {&splits[s].val, &splits[s].test})
      for (const auto& x : *part) CHECK(aug[size_t(x.recording)].augments.empty());
    std::set<std::pair<std::string, int>> trains;
    for (const auto& x : splits[s].train)
      if (aug[size_t(x.recording)].augments.empty()) trains.insert({aug[size_t(x.recording)].id, x.ipu});
    long copies = 0;
    for (const auto& x : splits[s].train)
      if (!aug[size_t(x.recording)].augments.empty()) {
        ++copies;
        CHECK(trains.count({aug[size_t(x.recording)].augments, x.ipu}) == 1);
      }
    CHECK(copies == 2 * long(plain[s].train.size()));
  }
  // A copy of a recording the corpus does not have is refused.
  auto orphan = aug;
  orphan[1].augments = "nobody";
  CHECK_THROWS_WITH_AS(make_splits(orphan, so), doctest::Contains("augments 'nobody'"), Error);
}

TEST_CASE("corpus batches: padded to the longest IPU / BOS then targets shifted right") {
  auto dir = test::scratch("corpus_batch");
  auto cfg = small_cfg();
  write_corpus(dir, cfg, synthetic_recordings(cfg, 3, 1, 4, 2), {}, SplitOptions{});
  auto c = Corpus::open(dir);
  std::vector<IpuRef> refs = {{0, 0}, {1, 2}, {2, 3}};
  Batch b = c.make_batch(refs);
  b.validate();
  int maxw = 0, maxt = 0;
  for (int i = 0; i < 3; ++i) {
    const auto& ip = c.ipu(refs[size_t(i)]);
    maxw = std::max(maxw, ip.num_words());
    maxt = std::max(maxt, ip.num_frames());
    CHECK(b.words(i) == ip.num_words());
    CHECK(b.frames(i) == ip.num_frames());
    for (int ch = 0; ch < 9; ++ch) {
      CHECK(b.tokens_in[(size_t(i) * 9 + ch) * b.T] == cfg.bins);  // BOS
      for (int t = 1; t < ip.num_frames(); ++t)
        CHECK(b.tokens_in[(size_t(i) * 9 + ch) * b.T + t] == b.targets[(size_t(i) * 9 + ch) * b.T + t - 1]);
    }
    // f0_mask covers exactly each word's f0_len frames
    for (int w = 0; w < ip.num_words(); ++w) {
      float n = 0;
      for (int l = 0; l < b.L; ++l) n += b.f0_mask[(size_t(i) * b.W + w) * b.L + l];
      CHECK(int(n) == ip.f0_len[size_t(w)]);
    }
  }
  CHECK(b.W == maxw);
  CHECK(b.T == maxt);
}

TEST_CASE("corpus: bad folders and files give one clear error naming the file") {
  auto dir = test::scratch("corpus_bad");
  auto cfg = small_cfg();
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("manifest.json is missing"), FileError);
  write_corpus(dir, cfg, synthetic_recordings(cfg, 3, 1, 3, 2), {}, SplitOptions{});
  const std::string manifest = slurp(dir / "manifest.json");

  spit(dir / "manifest.json", manifest.substr(0, manifest.size() / 2));
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("manifest.json: not valid JSON"), FileError);

  auto m = nlohmann::json::parse(manifest);
  m["version"] = 7;
  spit(dir / "manifest.json", m.dump());
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("version 7 is not supported"), FileError);

  m = nlohmann::json::parse(manifest);
  m["config"]["f0_frames_per_word"] = 5;  // the files were written with 6
  spit(dir / "manifest.json", m.dump());
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("tensor 'f0': got ["), FileError);

  m = nlohmann::json::parse(manifest);
  m["splits"]["sd"]["train"][0][1] = 99;
  spit(dir / "manifest.json", m.dump());
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("names IPU 99"), FileError);

  spit(dir / "manifest.json", manifest);
  const auto rec = dir / "recordings" / "syn_s1_r0.safetensors";
  const std::string bytes = slurp(rec);
  spit(rec, bytes.substr(0, bytes.size() - 10));
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("syn_s1_r0.safetensors"), FileError);
  std::filesystem::remove(rec);
  CHECK_THROWS_WITH_AS(Corpus::open(dir), doctest::Contains("syn_s1_r0.safetensors: no such file"),
                       FileError);
}

TEST_CASE("corpus: a corpus without text input (text_dim 0) round-trips and batches") {
  auto dir = test::scratch("corpus_notext");
  auto cfg = small_cfg();
  cfg.text_dim = 0;
  cfg.text_embedding.clear();
  write_corpus(dir, cfg, synthetic_recordings(cfg, 3, 1, 3, 9), {}, SplitOptions{});
  auto c = Corpus::open(dir);
  CHECK(c.num_ipus() == 9);
  Batch b = c.make_batch(c.split("sd").train);
  CHECK(b.E == 0);
  b.validate();
}
