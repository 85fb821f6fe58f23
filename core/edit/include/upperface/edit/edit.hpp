// The editing model of the viewer: a document of tiers and curves with undoable commands.
//
//   upperface::edit::Editor ed(std::move(doc));
//   ed.move_boundary(edit::TierId::kWords, 3, edit::Side::kEnd, 1.25);  // neighbour follows
//   ed.draw_stroke(edit::CurveSet::kGroundTruth, Channel::AU01, {{1.0, 0.5}, {1.5, 2.0}});
//   ed.undo();  ed.redo();  bool dirty = ed.modified();
//
// Every GUI edit of `upperface-view` is one call here (STYLE rule 7), so each is testable
// headless and scriptable (`upperface edit`). Commands check their arguments and throw
// upperface::Error with what is wrong; a command that throws leaves the document unchanged.
#pragma once
#include <array>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface::edit {

enum class TierId : int { kWords = 0, kIpus, kAnnotations };
inline constexpr int kNumTiers = 3;
std::string_view tier_name(TierId t);  // "words", "ipus", "annotations"
std::optional<TierId> tier_from_name(std::string_view s);

// Ground truth and the model's prediction share one time axis (frame k at k / fps).
enum class CurveSet : int { kGroundTruth = 0, kPrediction };
inline constexpr int kNumCurveSets = 2;
std::string_view curve_set_name(CurveSet s);  // "truth", "prediction"
std::optional<CurveSet> curve_set_from_name(std::string_view s);

enum class Side { kStart, kEnd };

struct Document {
  double duration_s = 0;                     // the recording's length: tiers stay inside [0, duration]
  std::array<Tier, kNumTiers> tiers;         // indexed by TierId; items sorted, never overlapping
  std::array<Curves, kNumCurveSets> curves;  // indexed by CurveSet; empty (0 frames) when absent

  Tier& tier(TierId t) { return tiers[size_t(t)]; }
  const Tier& tier(TierId t) const { return tiers[size_t(t)]; }
  Curves& curve_set(CurveSet s) { return curves[size_t(s)]; }
  const Curves& curve_set(CurveSet s) const { return curves[size_t(s)]; }
};

// Throws Error if a tier's items are unsorted, overlap, are shorter than zero, or leave
// [0, duration]; or if a curve set has a non-positive fps.
void validate(const Document& doc);

// One point of a drawn stroke or a keyframe: value in the channel's raw unit.
struct CurvePoint {
  double t_s = 0;
  float value = 0;
};

enum class Interpolation { kLinear, kSmooth };  // kSmooth: monotone cubic (no overshoot)

struct EditorOptions {
  double min_duration_s = 0.01;   // no interval becomes shorter than this
  double link_eps_s = 1e-6;       // boundaries closer than this are one shared boundary
  bool ipus_follow_words = true;  // moving a word boundary that is also an IPU boundary moves both
  size_t max_undo = 500;
};

class Editor {
 public:
  explicit Editor(Document doc, EditorOptions options = {});

  const Document& doc() const { return doc_; }
  const EditorOptions& options() const { return options_; }

  // [SECTION] tiers. `item` is an index into the tier's items.
  // Moves one edge of an item; a neighbour sharing that boundary moves with it. The time is
  // clamped so that nothing overlaps and no interval gets shorter than min_duration_s.
  // Returns the time applied. Throws on a bad index.
  double move_boundary(TierId tier, long item, Side side, double t_s);
  void rename(TierId tier, long item, const std::string& label);
  // Splits item at t (both parts >= min_duration_s). The left part keeps `left`, the right gets
  // `right`. Returns the index of the right part.
  long split(TierId tier, long item, double t_s, const std::string& left, const std::string& right);
  // Merges item and item + 1 (spanning any gap between them); labels joined by a space.
  void merge(TierId tier, long item);
  // Adds an interval that must not overlap any other item. Returns its index.
  long add_interval(TierId tier, double start_s, double end_s, const std::string& label);
  void remove_interval(TierId tier, long item);
  // The item containing t (start <= t < end), if any.
  std::optional<long> item_at(TierId tier, double t_s) const;

  // [SECTION] curves. Spans are in seconds, converted to frames k with t0 <= k / fps <= t1.
  // AU values are clamped to [0, 5] after every edit.
  // Replaces the frames between the first and last point by the stroke's linear interpolation.
  void draw_stroke(CurveSet set, Channel ch, const std::vector<CurvePoint>& stroke);
  // Centred moving average of `radius_frames` on each side, applied `passes` times to [t0, t1].
  void smooth(CurveSet set, Channel ch, double t0_s, double t1_s, int radius_frames, int passes = 1);
  // value = pivot + factor * (value - pivot) on [t0, t1].
  void scale(CurveSet set, Channel ch, double t0_s, double t1_s, float factor, float pivot);
  // Replaces the frames between the first and last key (sorted by time, >= 2 keys) by their
  // interpolation.
  void set_keyframes(CurveSet set, Channel ch, std::vector<CurvePoint> keys, Interpolation interp);
  // Replaces a whole tier (e.g. recovering an autosave); items are validated. Undoable.
  void replace_tier(TierId tier, Tier items, const std::string& description);
  // Replaces a whole curve set (e.g. a new prediction). Undoable.
  void replace_curves(CurveSet set, Curves curves, const std::string& description);

  // [SECTION] history
  bool can_undo() const { return !undo_.empty(); }
  bool can_redo() const { return !redo_.empty(); }
  // Description of the step that undo()/redo() would revert/apply ("" if none).
  std::string undo_description() const;
  std::string redo_description() const;
  bool undo();
  bool redo();
  size_t undo_depth() const { return undo_.size(); }
  // True when the document differs from the last mark_saved() (or from construction).
  bool modified() const;
  void mark_saved();
  // A counter that changes with every edit, undo and redo (for caches and autosave).
  unsigned long revision() const { return revision_; }

 private:
  struct TierPatch {
    TierId tier;
    Tier before, after;
  };
  struct CurvePatch {  // one column span of one curve set; or the whole set when `whole`
    CurveSet set;
    bool whole = false;
    Curves before_all, after_all;
    Channel ch = Channel::AU01;
    long first = 0;
    std::vector<float> before, after;
  };
  struct Step {
    std::string description;
    std::vector<TierPatch> tiers;
    std::vector<CurvePatch> curves;
    unsigned long id = 0;
  };

  Tier& tier_ref(TierId t) { return doc_.tier(t); }
  void check_item(TierId tier, long item) const;
  void commit_tiers(std::string description, std::vector<TierId> ids, std::vector<Tier> after);
  void commit_curve(std::string description, CurveSet set, Channel ch, long first, std::vector<float> after);
  void apply(const Step& s, bool forward);
  void push(Step s);
  // Frame range [k0, k1] of a span, clamped to the curve; throws if the set is empty.
  std::pair<long, long> frame_span(CurveSet set, double t0_s, double t1_s) const;
  float clamp_value(Channel ch, float v) const;

  Document doc_;
  EditorOptions options_;
  std::vector<Step> undo_, redo_;
  unsigned long next_id_ = 1;
  unsigned long saved_id_ = 0;  // id of the state saved last (0: the initial document)
  unsigned long base_id_ = 0;   // id of the state below the oldest undo step
  unsigned long revision_ = 0;
};

// The whole document as JSON (the autosave side file), and back. from_json validates and throws
// Error naming the key that is wrong.
nlohmann::json document_to_json(const Document& doc);
Document document_from_json(const nlohmann::json& j);

// Linear or monotone-cubic interpolation of sorted keys at t (held constant outside them).
float interpolate(const std::vector<CurvePoint>& keys, double t_s, Interpolation interp);

}  // namespace upperface::edit
