// Decoding options and units: nucleus sampling's limits, seeds, and tokens -> OpenFace units.
#include <doctest/doctest.h>

#include <algorithm>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/model.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/model/tensor_io.hpp"
#include "upperface/model/utterance.hpp"

using namespace upperface;

namespace {
struct Fixture {
  Model model;
  std::vector<IpuInputs> ipus;
};
Fixture fixture() {
  const auto dir = test::shared("fixtures/parity/small");
  Model m = Model::load(dir / "model.safetensors");
  auto tb = read_tensor_batch(SafeTensors::read(dir / "inputs.safetensors"), m.config());
  return {std::move(m), std::move(tb.ipus)};
}
// The batches, read in order, list the IPUs longest first.
bool longest_first_in_order(const std::vector<PlacedIpu>& ipus, const std::vector<std::vector<int>>& tasks) {
  int last = 1 << 30;
  for (const auto& t : tasks)
    for (int i : t) {
      if (ipus[size_t(i)].inputs.frames > last) return false;
      last = ipus[size_t(i)].inputs.frames;
    }
  return true;
}
}  // namespace

TEST_CASE("nucleus sampling with a tiny top_p is greedy, seeds select reproducible draws") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  auto f = fixture();
  const auto& in = f.ipus[0];
  const Tokens greedy = decode(f.model, in, {});
  DecodeOptions nucleus{true, 1.0f, 1e-6f, 99};  // keeps only the most probable token
  CHECK(decode(f.model, in, nucleus) == greedy);
  DecodeOptions s{true, 1.5f, 1.0f, 1};
  const Tokens a = decode(f.model, in, s), b = decode(f.model, in, s);
  CHECK(a == b);
  s.seed = 2;
  CHECK(decode(f.model, in, s) != a);
  CHECK(decode(f.model, in, s, /*stream=*/5) != decode(f.model, in, s, 6));
  CHECK((a.array() >= 0).all());
  CHECK((a.array() < f.model.config().bins).all());
  DecodeOptions bad{true, 0.0f, 1.0f, 0};
  CHECK_THROWS_AS(decode(f.model, in, bad), Error);
  bad = {true, 1.0f, 1.5f, 0};
  CHECK_THROWS_AS(decode(f.model, in, bad), Error);
}

TEST_CASE("tokens decode to (k+0.5)/V and denormalise to OpenFace units") {
  ModelConfig cfg;  // 64 bins, au_max 5, rot_range 0.5
  Tokens t(kNumChannels, 2);
  for (int c = 0; c < kNumChannels; ++c) {
    t(c, 0) = 0;
    t(c, 1) = 63;
  }
  RotationCentre centre;
  centre.rad = {0.1, -0.2, 0.0};
  const Curves c = tokens_to_curves(cfg, t, centre);
  CHECK(c.fps == 24.0);
  CHECK(c.frames() == 2);
  CHECK(c.at(0, Channel::AU01) == doctest::Approx(0.5 / 64 * 5));
  CHECK(c.at(1, Channel::AU07) == doctest::Approx(63.5 / 64 * 5));
  CHECK(c.at(0, Channel::RX) == doctest::Approx(0.5 / 64 - 0.5 + 0.1));
  CHECK(c.at(1, Channel::RY) == doctest::Approx(63.5 / 64 - 0.5 - 0.2));
  CHECK(c.at(1, Channel::RZ) == doctest::Approx(63.5 / 64 - 0.5));
}

TEST_CASE("rest gaps: the face eases from the last value to rest and from rest into the next IPU") {
  Curves c;
  c.fps = 10;
  c.values.setZero(40, kNumChannels);
  std::vector<uint8_t> covered(40, 0);
  for (int f = 0; f < 10; ++f) {  // IPU A at frames 0..9 holds AU01 = 4, RX = 0.3
    covered[size_t(f)] = 1;
    c.values(f, 0) = 4.0f;
    c.values(f, 6) = 0.3f;
  }
  for (int f = 30; f < 40; ++f) {  // IPU B at 30..39 holds AU01 = 2
    covered[size_t(f)] = 1;
    c.values(f, 0) = 2.0f;
  }
  RotationCentre centre;
  centre.rad = {0.05, 0.0, 0.0};
  for (int f = 30; f < 40; ++f) c.values(f, 6) = 0.05f;
  fill_rest_gaps(c, covered, centre, 0.5);  // 5-frame ramps in a 20-frame gap
  for (int f = 10; f < 15; ++f) {           // easing down, strictly
    CHECK(c.values(f, 0) < c.values(f - 1, 0));
    CHECK(c.values(f, 0) > 0.0f);
  }
  for (int f = 15; f < 25; ++f) {  // at rest: AU 0, rotation = centre
    CHECK(c.values(f, 0) == doctest::Approx(0.0));
    CHECK(c.values(f, 6) == doctest::Approx(0.05));
  }
  for (int f = 25; f < 30; ++f) CHECK(c.values(f, 0) > c.values(f - 1, 0));  // easing into B
  CHECK(c.values(29, 0) < 2.0f);
  CHECK(c.values(10, 6) < 0.3f);
  CHECK(c.values(10, 6) > 0.05f);
}

TEST_CASE("default lockstep batches: every IPU once, at most 8 a batch, equal frame totals per thread") {
  auto placed = [](const std::vector<int>& frames) {
    std::vector<PlacedIpu> v;
    for (int f : frames) {
      PlacedIpu p;
      p.inputs.frames = f;
      v.push_back(p);
    }
    return v;
  };
  // 13 IPUs of 105..155 frames (a 60 s utterance): the 7 longest against the 6 shortest would give
  // one thread 1,050 frames and the other 780.
  std::vector<int> lens;
  for (int i = 0; i < 13; ++i) lens.push_back(105 + (i * 37) % 51);
  for (int n : {1, 2, 13, 121})
    for (int threads : {1, 2, 3}) {
      std::vector<int> f;
      for (int i = 0; i < n; ++i) f.push_back(lens[size_t(i) % lens.size()] + i % 5);
      const auto ipus = placed(f);
      UtteranceOptions o;
      o.threads = threads;
      const auto tasks = lockstep_batches(ipus, o);
      CAPTURE(n);
      CAPTURE(threads);
      std::vector<int> seen(size_t(n), 0);
      long lo = 1L << 40, hi = 0;
      for (const auto& t : tasks) {
        CHECK(!t.empty());
        CHECK(int(t.size()) <= kMaxLockstepBatch);
        long sum = 0;
        for (int i : t) ++seen[size_t(i)], sum += f[size_t(i)];
        lo = std::min(lo, sum);
        hi = std::max(hi, sum);
        for (size_t j = 1; j < t.size(); ++j) CHECK(f[size_t(t[j - 1])] >= f[size_t(t[j])]);  // longest first
      }
      for (int s : seen) CHECK(s == 1);
      const int want = std::min(n, std::max(threads, (n + 7) / 8));
      CHECK(int(tasks.size()) >= want);
      if (n >= threads) CHECK(int(tasks.size()) % threads == 0);
      if (int(tasks.size()) > 1 && n > int(tasks.size()))  // within one IPU of each other
        CHECK(hi - lo <= *std::max_element(f.begin(), f.end()));
    }
  // An explicit batch size cuts the IPUs, longest first, into batches of that many.
  UtteranceOptions o;
  o.batch = 4;
  const auto ipus = placed(lens);
  const auto tasks = lockstep_batches(ipus, o);
  REQUIRE(tasks.size() == 4);
  CHECK(tasks[3].size() == 1);
  CHECK(longest_first_in_order(ipus, tasks));
}

TEST_CASE("utterance decoding does not depend on threads or batching, and joins IPUs at their frames") {
  REQUIRE_SHARED("fixtures/parity/small/model.safetensors");
  auto f = fixture();
  const Predictor p(std::move(f.model));
  const Model& m = *p.transformer();
  std::vector<PlacedIpu> ipus;
  long start = 3;
  for (int r = 0; r < 2; ++r)
    for (auto in : f.ipus) {
      in.frames = 12 + 3 * int(ipus.size() % 3);
      ipus.push_back({in, start});
      start += in.frames + 7;
    }
  const long total = start + 5;
  for (bool sample : {false, true}) {
    UtteranceOptions o;
    o.decode = {sample, 1.0f, 0.9f, 17};
    o.threads = 1;
    o.batch = 1;
    const Curves ref = decode_utterance(p, ipus, total, o);
    CHECK(ref.frames() == total);
    for (auto [threads, batch] : {std::pair{2, 0}, std::pair{2, 1}, std::pair{3, 2}, std::pair{1, 0}}) {
      o.threads = threads;
      o.batch = batch;
      CHECK(decode_utterance(p, ipus, total, o).values == ref.values);
    }
    // IPU 2's curves are its own decoding, placed at its start frame.
    const Curves own = tokens_to_curves(m.config(), decode(m, ipus[2].inputs, o.decode, 2), o.centre);
    CHECK(ref.values.middleRows(ipus[2].start_frame, own.frames()) == own.values);
    for (int c = 0; c < kNumAUs; ++c) {  // before the first IPU: easing in from rest (AU 0)
      CHECK(ref.values(0, c) >= 0.0f);
      CHECK(ref.values(0, c) < ref.values(3, c));
    }
  }
  ipus[1].start_frame = ipus[0].start_frame + 2;
  CHECK_THROWS_WITH_AS(decode_utterance(p, ipus, total, {}), doctest::Contains("overlaps"), Error);
}
