// The editing model: boundary moves keep tiers consistent, every command undoes exactly.
#include <doctest/doctest.h>

#include "upperface/base/error.hpp"
#include "upperface/edit/edit.hpp"

using namespace upperface;
using namespace upperface::edit;

namespace {

// Words "" [0,1) "hello" [1,1.5) "world" [1.5,2) "" [2,3) "again" [3,4); IPUs [1,2) [3,4).
Document make_doc() {
  Document d;
  d.duration_s = 5.0;
  d.tier(TierId::kWords).items = {
      {0, 1, ""}, {1, 1.5, "hello"}, {1.5, 2, "world"}, {2, 3, ""}, {3, 4, "again"}};
  d.tier(TierId::kIpus).items = {{1, 2, "ipu1"}, {3, 4, "ipu2"}};
  Curves c;
  c.fps = 10;
  c.values.setZero(50, kNumChannels);
  for (long k = 0; k < 50; ++k) c.values(k, index(Channel::AU01)) = float(k) / 10.0f;  // ramp 0..4.9
  d.curve_set(CurveSet::kGroundTruth) = c;
  return d;
}

}  // namespace

TEST_CASE("moving a shared word boundary moves both neighbours") {
  Editor ed(make_doc());
  CHECK_FALSE(ed.modified());
  double t = ed.move_boundary(TierId::kWords, 1, Side::kEnd, 1.7);
  CHECK(t == doctest::Approx(1.7));
  const auto& w = ed.doc().tier(TierId::kWords).items;
  CHECK(w[1].end_s == doctest::Approx(1.7));
  CHECK(w[2].start_s == doctest::Approx(1.7));
  CHECK(w[2].end_s == doctest::Approx(2.0));
  CHECK(ed.modified());
  CHECK(ed.undo());
  CHECK(ed.doc().tier(TierId::kWords).items[1].end_s == 1.5);
  CHECK(ed.doc().tier(TierId::kWords).items[2].start_s == 1.5);
  CHECK_FALSE(ed.modified());
  CHECK(ed.redo());
  CHECK(ed.doc().tier(TierId::kWords).items[2].start_s == doctest::Approx(1.7));
}

TEST_CASE("a boundary is clamped: no overlap and a minimum duration") {
  EditorOptions o;
  o.min_duration_s = 0.05;
  Editor ed(make_doc(), o);
  // Past the neighbour's end: stops min_duration before it.
  double t = ed.move_boundary(TierId::kWords, 1, Side::kEnd, 10.0);
  CHECK(t == doctest::Approx(1.95));
  // Before its own start.
  t = ed.move_boundary(TierId::kWords, 1, Side::kEnd, -3.0);
  CHECK(t == doctest::Approx(1.05));
  // The first item's start cannot go below 0; the last item's end not past the duration.
  ed.move_boundary(TierId::kWords, 0, Side::kStart, -1.0);
  CHECK(ed.doc().tier(TierId::kWords).items[0].start_s == 0.0);
  t = ed.move_boundary(TierId::kWords, 4, Side::kEnd, 99.0);
  CHECK(t == doctest::Approx(5.0));
  CHECK_THROWS_AS(ed.move_boundary(TierId::kWords, 5, Side::kEnd, 1.0), Error);
  CHECK_THROWS_AS(ed.move_boundary(TierId::kWords, -1, Side::kEnd, 1.0), Error);
}

TEST_CASE("an IPU edge follows the word edge it shares, within both tiers' limits") {
  Editor ed(make_doc());
  // The start of "hello" is the start of ipu1.
  ed.move_boundary(TierId::kWords, 1, Side::kStart, 0.8);
  CHECK(ed.doc().tier(TierId::kWords).items[0].end_s == doctest::Approx(0.8));
  CHECK(ed.doc().tier(TierId::kIpus).items[0].start_s == doctest::Approx(0.8));
  // One undo step restores both tiers.
  ed.undo();
  CHECK(ed.doc().tier(TierId::kIpus).items[0].start_s == 1.0);
  CHECK(ed.doc().tier(TierId::kWords).items[0].end_s == 1.0);
  // An IPU boundary alone moves without touching words; IPUs with a gap do not push each other.
  double t = ed.move_boundary(TierId::kIpus, 0, Side::kEnd, 3.5);
  CHECK(t == doctest::Approx(3.0));  // stops at ipu2's start (no overlap, not shared)
  CHECK(ed.doc().tier(TierId::kWords).items[2].end_s == 2.0);
}

TEST_CASE("rename, split and merge words, each undoable") {
  Editor ed(make_doc());
  ed.rename(TierId::kWords, 1, "hullo");
  CHECK(ed.doc().tier(TierId::kWords).items[1].label == "hullo");
  long r = ed.split(TierId::kWords, 4, 3.4, "ag", "ain");
  CHECK(r == 5);
  const auto& w = ed.doc().tier(TierId::kWords).items;
  REQUIRE(w.size() == 6);
  CHECK(w[4].label == "ag");
  CHECK(w[4].end_s == doctest::Approx(3.4));
  CHECK(w[5].start_s == doctest::Approx(3.4));
  CHECK(w[5].label == "ain");
  CHECK_THROWS_AS(ed.split(TierId::kWords, 4, 3.0, "a", "b"), Error);  // zero-length left part
  ed.merge(TierId::kWords, 1);
  CHECK(ed.doc().tier(TierId::kWords).items[1].label == "hullo world");
  CHECK(ed.doc().tier(TierId::kWords).items[1].end_s == 2.0);
  CHECK(ed.doc().tier(TierId::kWords).items.size() == 5);
  CHECK_THROWS_AS(ed.merge(TierId::kWords, 4), Error);  // no item after the last
  CHECK(ed.undo_depth() == 3);
  ed.undo();
  ed.undo();
  ed.undo();
  CHECK(ed.doc().tier(TierId::kWords).items.size() == 5);
  CHECK(ed.doc().tier(TierId::kWords).items[1].label == "hello");
  CHECK_FALSE(ed.modified());
  CHECK_FALSE(ed.undo());
}

TEST_CASE("annotation intervals: add, label, remove, overlaps refused") {
  Editor ed(make_doc());
  CHECK(ed.add_interval(TierId::kAnnotations, 2.0, 2.5, "nod") == 0);
  CHECK(ed.add_interval(TierId::kAnnotations, 0.5, 1.0, "smile") == 0);  // kept sorted
  CHECK(ed.add_interval(TierId::kAnnotations, 1.0, 2.0, "frown") == 1);  // touching is fine
  CHECK_THROWS_AS(ed.add_interval(TierId::kAnnotations, 2.2, 3.0, "x"), Error);
  CHECK_THROWS_AS(ed.add_interval(TierId::kAnnotations, 4.0, 6.0, "x"), Error);  // past the end
  CHECK_THROWS_AS(ed.add_interval(TierId::kAnnotations, 4.0, 4.0, "x"), Error);  // empty
  ed.rename(TierId::kAnnotations, 2, "big nod");
  CHECK(ed.item_at(TierId::kAnnotations, 2.1) == 2L);
  CHECK_FALSE(ed.item_at(TierId::kAnnotations, 3.0).has_value());
  ed.remove_interval(TierId::kAnnotations, 0);
  CHECK(ed.doc().tier(TierId::kAnnotations).items.size() == 2);
  CHECK(ed.doc().tier(TierId::kAnnotations).items[1].label == "big nod");
  ed.undo();
  CHECK(ed.doc().tier(TierId::kAnnotations).items[0].label == "smile");
}

TEST_CASE("a stroke replaces the frames it spans by linear interpolation") {
  Editor ed(make_doc());
  // Points out of order (a stroke drawn right to left): sorted by time first.
  ed.draw_stroke(CurveSet::kGroundTruth, Channel::AU01, {{2.0, 1.0f}, {1.0, 3.0f}});
  const auto& v = ed.doc().curve_set(CurveSet::kGroundTruth).values;
  CHECK(v(9, 0) == doctest::Approx(0.9));   // frame before the stroke untouched
  CHECK(v(10, 0) == doctest::Approx(3.0));  // t = 1.0
  CHECK(v(15, 0) == doctest::Approx(2.0));  // halfway
  CHECK(v(20, 0) == doctest::Approx(1.0));  // t = 2.0
  CHECK(v(21, 0) == doctest::Approx(2.1));
  CHECK(v(15, 1) == 0.0f);  // other channels untouched
  // AU values are clamped to [0, 5].
  ed.draw_stroke(CurveSet::kGroundTruth, Channel::AU01, {{0.0, -2.0f}, {0.3, 9.0f}});
  CHECK(v(0, 0) == 0.0f);
  CHECK(v(3, 0) == 5.0f);
  ed.undo();
  ed.undo();
  CHECK(v(15, 0) == doctest::Approx(1.5));
  CHECK(v(3, 0) == doctest::Approx(0.3));
  CHECK_THROWS_AS(ed.draw_stroke(CurveSet::kPrediction, Channel::AU01, {{1.0, 1.0f}}),
                  Error);  // no prediction
  CHECK_THROWS_AS(ed.draw_stroke(CurveSet::kGroundTruth, Channel::AU01, {}), Error);
}

TEST_CASE("smooth and scale act on the span only") {
  Editor ed(make_doc());
  // A spike at frame 20 on RX; radius 1 averages three frames.
  ed.draw_stroke(CurveSet::kGroundTruth, Channel::RX, {{2.0, 3.0f}});
  const auto& v = ed.doc().curve_set(CurveSet::kGroundTruth).values;
  CHECK(v(20, index(Channel::RX)) == 3.0f);
  ed.smooth(CurveSet::kGroundTruth, Channel::RX, 1.9, 2.1, 1);
  CHECK(v(19, index(Channel::RX)) == doctest::Approx(1.0));
  CHECK(v(20, index(Channel::RX)) == doctest::Approx(1.0));
  CHECK(v(21, index(Channel::RX)) == doctest::Approx(1.0));
  CHECK(v(22, index(Channel::RX)) == 0.0f);
  // A linear ramp is a fixed point of a centred moving average away from the ends.
  ed.smooth(CurveSet::kGroundTruth, Channel::AU01, 1.0, 3.0, 3, 2);
  CHECK(v(20, 0) == doctest::Approx(2.0));
  // Scale about a pivot; rotations are not clamped, AUs are.
  ed.scale(CurveSet::kGroundTruth, Channel::RX, 1.9, 2.1, -2.0f, 0.5f);
  CHECK(v(20, index(Channel::RX)) == doctest::Approx(0.5 - 2.0 * 0.5));
  ed.scale(CurveSet::kGroundTruth, Channel::AU01, 4.0, 4.9, 2.0f, 0.0f);
  CHECK(v(45, 0) == 5.0f);
  CHECK(v(39, 0) == doctest::Approx(3.9));
  CHECK_THROWS_AS(ed.smooth(CurveSet::kGroundTruth, Channel::RX, 1.0, 2.0, 0), Error);
  CHECK_THROWS_AS(ed.scale(CurveSet::kGroundTruth, Channel::RX, 7.0, 8.0, 2.0f, 0.0f),
                  Error);  // past the end
}

TEST_CASE("keyframes: linear, and smooth without overshoot") {
  Editor ed(make_doc());
  ed.set_keyframes(CurveSet::kGroundTruth, Channel::AU02, {{1.0, 0.0f}, {2.0, 4.0f}, {3.0, 4.0f}},
                   Interpolation::kLinear);
  const auto& v = ed.doc().curve_set(CurveSet::kGroundTruth).values;
  const int c = index(Channel::AU02);
  CHECK(v(15, c) == doctest::Approx(2.0));
  CHECK(v(25, c) == doctest::Approx(4.0));
  ed.undo();
  ed.set_keyframes(CurveSet::kGroundTruth, Channel::AU02, {{3.0, 4.0f}, {1.0, 0.0f}, {2.0, 4.0f}},
                   Interpolation::kSmooth);
  CHECK(v(10, c) == doctest::Approx(0.0));
  CHECK(v(20, c) == doctest::Approx(4.0));
  for (long k = 10; k <= 30; ++k) {
    CHECK(v(k, c) <= 4.0f + 1e-5f);  // monotone: the flat part after 2 s stays flat
    CHECK(v(k, c) >= -1e-5f);
    if (k > 10) CHECK(v(k, c) >= v(k - 1, c) - 1e-5f);
  }
  CHECK(v(25, c) == doctest::Approx(4.0));
  CHECK(v(15, c) > 0.0f);
  CHECK(v(15, c) < 4.0f);
  CHECK_THROWS_AS(
      ed.set_keyframes(CurveSet::kGroundTruth, Channel::AU02, {{1.0, 0.0f}}, Interpolation::kLinear), Error);
}

TEST_CASE("modified flag follows save, undo past the save, and new branches") {
  Editor ed(make_doc());
  ed.rename(TierId::kWords, 1, "a");
  ed.mark_saved();
  CHECK_FALSE(ed.modified());
  ed.rename(TierId::kWords, 1, "b");
  CHECK(ed.modified());
  ed.undo();
  CHECK_FALSE(ed.modified());
  ed.undo();
  CHECK(ed.modified());               // before the saved state
  ed.rename(TierId::kWords, 1, "c");  // a new branch: redo is gone
  CHECK_FALSE(ed.can_redo());
  CHECK(ed.modified());
  CHECK(ed.undo_description() == "rename \"hello\" -> \"c\"");
  // Renaming to the same label is not an edit.
  const auto depth = ed.undo_depth();
  ed.rename(TierId::kWords, 1, "c");
  CHECK(ed.undo_depth() == depth);
}

TEST_CASE("bounded history: dropped steps still count as modifications") {
  EditorOptions o;
  o.max_undo = 2;
  Editor ed(make_doc(), o);
  ed.rename(TierId::kWords, 1, "a");
  ed.rename(TierId::kWords, 1, "b");
  ed.rename(TierId::kWords, 1, "c");
  CHECK(ed.undo_depth() == 2);
  ed.undo();
  ed.undo();
  CHECK_FALSE(ed.can_undo());
  CHECK(ed.doc().tier(TierId::kWords).items[1].label == "a");
  CHECK(ed.modified());
}

TEST_CASE("replace_curves swaps a whole set and undoes it") {
  Editor ed(make_doc());
  Curves p;
  p.fps = 10;
  p.values.setConstant(50, kNumChannels, 1.0f);
  p.source = "model:test";
  ed.replace_curves(CurveSet::kPrediction, p, "predict");
  CHECK(ed.doc().curve_set(CurveSet::kPrediction).frames() == 50);
  ed.undo();
  CHECK(ed.doc().curve_set(CurveSet::kPrediction).frames() == 0);
}

TEST_CASE("a document with overlapping or out-of-range items is refused") {
  Document d = make_doc();
  d.tier(TierId::kWords).items[2].start_s = 1.2;  // overlaps "hello"
  CHECK_THROWS_AS(Editor{d}, Error);
  d = make_doc();
  d.tier(TierId::kIpus).items[1].end_s = 6.0;
  CHECK_THROWS_WITH_AS(Editor{d}, doctest::Contains("ipus tier"), Error);
}

TEST_CASE("names of tiers and curve sets round-trip") {
  for (int i = 0; i < kNumTiers; ++i) CHECK(tier_from_name(tier_name(TierId(i))) == TierId(i));
  for (int i = 0; i < kNumCurveSets; ++i)
    CHECK(curve_set_from_name(curve_set_name(CurveSet(i))) == CurveSet(i));
  CHECK_FALSE(tier_from_name("phones").has_value());
}

TEST_CASE("the document survives its JSON form, malformed JSON is refused") {
  Editor ed(make_doc());
  ed.add_interval(TierId::kAnnotations, 1.0, 2.0, "nod \"big\"");
  const Document back = document_from_json(document_to_json(ed.doc()));
  CHECK(back.duration_s == 5.0);
  REQUIRE(back.tier(TierId::kAnnotations).items.size() == 1);
  CHECK(back.tier(TierId::kAnnotations).items[0].label == "nod \"big\"");
  CHECK(back.tier(TierId::kWords).items[4].label == "again");
  CHECK(back.curve_set(CurveSet::kGroundTruth).values(37, 0) == doctest::Approx(3.7));
  CHECK(back.curve_set(CurveSet::kPrediction).frames() == 0);
  nlohmann::json j = document_to_json(ed.doc());
  j["curves"]["truth"]["values"][3] = {1, 2};
  CHECK_THROWS_WITH_AS(document_from_json(j), doctest::Contains("row 3"), Error);
  j = document_to_json(ed.doc());
  j.erase("tiers");
  CHECK_THROWS_WITH_AS(document_from_json(j), doctest::Contains("malformed"), Error);
  j = document_to_json(ed.doc());
  j["format"] = "something";
  CHECK_THROWS_AS(document_from_json(j), Error);
}

TEST_CASE("replace_tier validates, skips no-ops, and undoes") {
  Editor ed(make_doc());
  Tier t = ed.doc().tier(TierId::kAnnotations);
  ed.replace_tier(TierId::kAnnotations, t, "same");
  CHECK_FALSE(ed.can_undo());
  t.items = {{0.5, 1.0, "a"}, {0.8, 2.0, "b"}};  // overlapping
  CHECK_THROWS_AS(ed.replace_tier(TierId::kAnnotations, t, "bad"), Error);
  t.items = {{0.5, 1.0, "a"}};
  ed.replace_tier(TierId::kAnnotations, t, "recover");
  CHECK(ed.modified());
  ed.undo();
  CHECK(ed.doc().tier(TierId::kAnnotations).items.empty());
  ed.replace_curves(CurveSet::kGroundTruth, ed.doc().curve_set(CurveSet::kGroundTruth), "same");
  CHECK_FALSE(ed.can_undo());
}
