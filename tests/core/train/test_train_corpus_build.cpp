// corpus build on the real MFA recordings (audio + TextGrid) with a made-up OpenFace track
// (synthetic ground truth: a known function of time) and per-word .npy embeddings.
#include <doctest/doctest.h>

#include <cmath>
#include <fstream>
#include <thread>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/f0.hpp"
#include "upperface/text/ipu.hpp"
#include "upperface/train/corpus_build.hpp"

using namespace upperface;
using namespace upperface::train;

namespace {
// AU01 rises linearly 0 -> 5 over 30 s; AU04 = 2.5 constant; the rest 0. 30 fps, OpenFace 2.x columns.
void write_openface(const std::filesystem::path& p, double dur) {
  std::ofstream f(p);
  f << "frame, face_id, timestamp, confidence, success, pose_Rx, pose_Ry, pose_Rz, AU01_r, AU02_r, AU04_r, "
       "AU05_r, "
       "AU06_r, AU07_r\n";
  for (int k = 0; k * (1.0 / 30) <= dur; ++k) {
    const double t = k / 30.0;
    f << k + 1 << ", 0, " << t << ", 0.98, 1, " << 0.1 * std::sin(t) << ", 0, 0, " << t / 6.0
      << ", 0, 2.5, 0, 0, 0\n";
  }
}
// float32 .npy [rows, cols], row r = (r, r + 0.5, ...).
void write_npy(const std::filesystem::path& p, long rows, long cols) {
  std::string h = "{'descr': '<f4', 'fortran_order': False, 'shape': (" + std::to_string(rows) + ", " +
                  std::to_string(cols) + "), }";
  while ((10 + h.size() + 1) % 64) h += ' ';
  h += '\n';
  std::ofstream f(p, std::ios::binary);
  f.write("\x93NUMPY\x01\x00", 8);
  const uint16_t hl = uint16_t(h.size());
  f.write(reinterpret_cast<const char*>(&hl), 2);
  f << h;
  for (long r = 0; r < rows; ++r)
    for (long c = 0; c < cols; ++c) {
      const float v = float(r) + 0.5f * float(c);
      f.write(reinterpret_cast<const char*>(&v), 4);
    }
}
long words_in(const std::filesystem::path& tg) {
  long n = 0;
  for (const auto& iv : read_words(tg).items) n += is_silence_label(iv.label) ? 0 : 1;
  return n;
}
}  // namespace

TEST_CASE("corpus build: real recordings to features - a broken recording is skipped - incremental rebuild") {
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid");
  auto dir = test::scratch("corpus_build");
  const auto mfa = test::shared("data/speech/mfa");
  write_openface(dir / "a.csv", 30);
  write_openface(dir / "c.csv", 30);
  write_npy(dir / "a.npy", words_in(mfa / "acoustic_corpus.TextGrid"), 4);
  write_npy(dir / "c.npy", words_in(mfa / "cold_corpus.TextGrid") + 1, 4);  // with a "," row
  nlohmann::json list = {
      {"recordings",
       {{{"speaker", "spkA"},
         {"id", "acoustic"},
         {"audio", (mfa / "acoustic_corpus.wav").string()},
         {"words", (mfa / "acoustic_corpus.TextGrid").string()},
         {"openface", "a.csv"},
         {"embeddings", "a.npy"},
         {"synthetic", true}},
        {{"speaker", "spkB"},
         {"id", "cold"},
         {"audio", (mfa / "cold_corpus.wav").string()},
         {"words", (mfa / "cold_corpus.TextGrid").string()},
         {"openface", "c.csv"},
         {"embeddings", "c.npy"},
         {"synthetic", true}},
        // Its words are a PointTier: cannot be cut into IPUs.
        {{"speaker", "spkC"},
         {"id", "northwind"},
         {"audio", test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.wav").string()},
         {"words", test::shared("data/speech/parselmouth/the_north_wind_and_the_sun.TextGrid").string()},
         {"openface", "a.csv"}}}}};
  std::ofstream(dir / "list.json") << list.dump();
  auto src = read_recordings_list(dir / "list.json");
  REQUIRE(src.size() == 3);
  BuildOptions opt;
  opt.cfg.text_dim = 4;
  opt.cfg.text_embedding = "precomputed";
  opt.words_tier = "words";
  auto rep = build_corpus(src, dir / "corpus", opt);
  CHECK(rep.built == 2);
  REQUIRE(rep.failed.size() == 1);
  CHECK(rep.failed[0].first == "northwind");
  MESSAGE("broken recording reported as: " << rep.failed[0].second);

  auto c = Corpus::open(dir / "corpus");
  REQUIRE(c.recordings().size() == 2);
  CHECK(c.entries()[0].speaker == "spkA");
  CHECK(c.synthetic());  // the OpenFace tracks above are made up
  const auto& rec = c.recordings()[0];
  CHECK(rec.ipus.size() > 2);
  const auto& ip = rec.ipus[0];
  CHECK(ip.word_pos[0] == 0.f);
  // The first word's embedding is row 0 of a.npy; later words rows 1, 2, ... unless ",".
  CHECK(ip.text[0] == 0.f);
  CHECK(ip.text[1] == 0.5f);
  // F0 in [0,1] and varying.
  float lo = 1, hi = 0;
  for (size_t w = 0; w < ip.f0_len.size(); ++w)
    for (int i = 0; i < ip.f0_len[w]; ++i)
      lo = std::min(lo, ip.f0[w * 100 + size_t(i)]), hi = std::max(hi, ip.f0[w * 100 + size_t(i)]);
  CHECK(lo >= 0.f);
  CHECK(hi <= 1.f);
  CHECK(hi > lo);
  // Targets: AU01 at frame t is (start + t/24)/6 raw -> /5 -> 64 bins (within one bin of resampling);
  // AU04 = 2.5 -> 0.5 -> bin 32.
  for (const auto& p : rec.ipus)
    for (int t = 0; t < p.num_frames(); t += 7) {
      const double raw = (p.start_s + t / 24.0) / 6.0;
      const int want = std::min(63, int(std::floor(std::min(1.0, raw / 5.0) * 64)));
      CHECK(std::abs(p.targets[size_t(t)] - want) <= 1);
      CHECK(p.targets[size_t(2 * p.num_frames() + t)] == 32);
    }
  // The "," pause word of cold_corpus gets the extra last row.
  bool saw_comma = false;
  const long rows = words_in(mfa / "cold_corpus.TextGrid");
  for (const auto& p : c.recordings()[1].ipus)
    for (size_t w = 0; w < p.words.size(); ++w)
      if (p.words[w] == ",") {
        saw_comma = true;
        CHECK(p.text[w * 4] == float(rows));
      }
  CHECK(saw_comma);
  auto manifest = nlohmann::json::parse(std::ifstream(dir / "corpus" / "manifest.json"));
  CHECK(manifest["failed"][0]["id"] == "northwind");

  // Unchanged inputs: reused. A changed input: rebuilt.
  auto rep2 = build_corpus(src, dir / "corpus", opt);
  CHECK(rep2.reused == 2);
  CHECK(rep2.built == 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  write_openface(dir / "c.csv", 30);
  auto rep3 = build_corpus(src, dir / "corpus", opt);
  CHECK(rep3.reused == 1);
  CHECK(rep3.built == 1);

  // F0 references: each recording's is the median raw F0 over its voiced frames (tracked as the
  // build tracks it), each speaker's the same over its recordings (one each here).
  const auto with_refs = Corpus::open(dir / "corpus");
  REQUIRE(with_refs.has_f0_refs());
  F0Options fo;
  const double own = f0_reference_hz(track_f0(read_audio(mfa / "acoustic_corpus.wav"), fo));
  CHECK(with_refs.recordings()[0].f0_ref_hz == doctest::Approx(own));
  CHECK(with_refs.speaker_f0_ref_hz("spkA") == doctest::Approx(own));
  CHECK(with_refs.entries()[0].f0_ref_hz == doctest::Approx(own));
  CHECK(with_refs.entries()[0].voiced_frames > 100);
  // A corpus cached without them (recording files and manifest as older builds wrote them): the
  // incremental build reuses every recording and only adds the references, the same as before.
  for (const auto& e : with_refs.entries()) {
    auto cached = read_recording(dir / "corpus" / e.file, with_refs.config());
    cached.has_f0_ref = false;
    cached.voiced_f0_hz.clear();
    write_recording(dir / "corpus" / e.file, with_refs.config(), cached);
  }
  auto m = nlohmann::json::parse(std::ifstream(dir / "corpus" / "manifest.json"));
  m.erase("speakers");
  for (auto& r : m["recordings"]) r.erase("f0_ref_hz"), r.erase("voiced_frames");
  std::ofstream(dir / "corpus" / "manifest.json") << m.dump();
  CHECK_FALSE(Corpus::open(dir / "corpus").has_f0_refs());
  auto rep4 = build_corpus(src, dir / "corpus", opt);
  CHECK(rep4.reused == 2);
  CHECK(rep4.built == 0);
  CHECK(rep4.f0_refs_added == 2);
  const auto again = Corpus::open(dir / "corpus");
  REQUIRE(again.has_f0_refs());
  CHECK(again.speaker_f0_ref_hz("spkA") == doctest::Approx(own));
  CHECK(again.speaker_f0_ref_hz("spkB") == doctest::Approx(with_refs.speaker_f0_ref_hz("spkB")));
  CHECK(again.recordings()[0].ipus[0].f0 == with_refs.recordings()[0].ipus[0].f0);
  CHECK(build_corpus(src, dir / "corpus", opt).f0_refs_added == 0);
}

TEST_CASE("corpus build inputs: bad lists and embedding files are refused clearly") {
  auto dir = test::scratch("corpus_build_bad");
  std::ofstream(dir / "l1.json") << "{\"recordings\": [{\"speaker\": \"a\"}]}";
  CHECK_THROWS_WITH_AS(read_recordings_list(dir / "l1.json"), doctest::Contains("has no \"id\""), FileError);
  std::ofstream(dir / "l2.json") << "[{\"speaker\": \"a\", \"id\": \"x\", \"audio\": \"nope.wav\", "
                                    "\"words\": \"w\", \"openface\": \"o\"}]";
  CHECK_THROWS_WITH_AS(read_recordings_list(dir / "l2.json"), doctest::Contains("nope.wav does not exist"),
                       FileError);
  std::ofstream(dir / "l3.json") << "{\"recordings\": [";
  CHECK_THROWS_WITH_AS(read_recordings_list(dir / "l3.json"), doctest::Contains("not valid JSON"), FileError);
  std::ofstream(dir / "l4.json") << "[]";
  CHECK_THROWS_WITH_AS(read_recordings_list(dir / "l4.json"), doctest::Contains("lists no recordings"),
                       FileError);

  // "augments" must name an original recording of the same speaker in the list.
  for (const char* f : {"a.wav", "w.TextGrid", "o.csv"}) std::ofstream(dir / f) << "x";
  auto rec = [](const char* spk, const char* id, const char* augments) {
    std::string r = std::string("{\"speaker\": \"") + spk + "\", \"id\": \"" + id +
                    "\", \"audio\": \"a.wav\", \"words\": \"w.TextGrid\", \"openface\": \"o.csv\"";
    if (augments) r += std::string(", \"augments\": \"") + augments + "\"";
    return r + "}";
  };
  std::ofstream(dir / "l5.json") << "[" << rec("a", "x", nullptr) << ", " << rec("a", "x_g2", "x") << "]";
  const auto ok = read_recordings_list(dir / "l5.json");
  REQUIRE(ok.size() == 2);
  CHECK(ok[0].augments.empty());
  CHECK(ok[1].augments == "x");
  const std::pair<const char*, std::string> bad[] = {
      {"l6.json", "[" + rec("a", "x", nullptr) + ", " + rec("a", "y", "nobody") + "]"},   // unknown
      {"l7.json", "[" + rec("a", "x", nullptr) + ", " + rec("b", "y", "x") + "]"},        // other speaker
      {"l8.json", "[" + rec("a", "x", nullptr) + ", " + rec("a", "y", "x") + ", " + rec("a", "z", "y") + "]"}};
  for (const auto& [name, text] : bad) {
    CAPTURE(name);
    std::ofstream(dir / name) << text;
    CHECK_THROWS_WITH_AS(read_recordings_list(dir / name), doctest::Contains("which is not an original recording"),
                         FileError);
  }

  write_npy(dir / "e.npy", 3, 2);
  CHECK(npy_columns(dir / "e.npy") == 2);
}
