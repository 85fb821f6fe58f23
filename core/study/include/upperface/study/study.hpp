// Perception-study kit: the study plan (JSON), the mismatched-audio pairing rule, per-participant
// presentation orders (Williams Latin squares with attention checks), the questionnaire
// template, and the stimulus manifest with a resumable "render every stimulus" job runner.
//
//   auto plan = upperface::study::load_plan("plan.json");
//   auto stimuli = upperface::study::plan_stimuli(plan);          // every condition x IPU
//   auto orders = upperface::study::presentation_orders(plan, stimuli);
//   upperface::study::write_study_files(plan, stimuli, orders, "out/");
//   upperface::study::build_stimuli(plan, stimuli, "out/", render_one, 2, progress);
#pragma once
#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/progress.hpp"

namespace upperface::study {

// [SECTION] the five rated factors of the paper, one name table

enum class Factor : int { Naturalness = 0, Coherence, HumanLikeness, Synchronisation, Alignment };
inline constexpr int kNumFactors = 5;
inline constexpr int kLikertPoints = 7;

struct FactorInfo {
  Factor factor;
  std::string_view key;        // CSV column / JSON key: "naturalness" ... "alignment"
  std::string_view label;      // "Naturalness" ... (plot legends and reports)
  std::string_view statement;  // the questionnaire item, rated from disagree (1) to agree (7)
};

inline constexpr std::array<FactorInfo, kNumFactors> kFactorTable{{
    {Factor::Naturalness, "naturalness", "Naturalness",
     "The face and head movements of the character look natural."},
    {Factor::Coherence, "coherence", "Coherence",
     "The face and head movements are coherent with what the character says."},
    {Factor::HumanLikeness, "human_likeness", "Human-likeness",
     "The character moves its face and head as a human would."},
    {Factor::Synchronisation, "synchronisation", "Synchronisation",
     "The face and head movements are synchronised with the speech."},
    {Factor::Alignment, "alignment", "Alignment",
     "The face and head movements match the meaning and emphasis of the words."},
}};
inline constexpr std::array<std::string_view, kLikertPoints> kLikertLabels{
    "Strongly disagree", "Disagree", "Somewhat disagree", "Neither agree nor disagree",
    "Somewhat agree",    "Agree",    "Strongly agree"};

constexpr const FactorInfo& info(Factor f) { return kFactorTable[static_cast<size_t>(f)]; }
// Accepts the key or label in any case, with '-', '_' or ' ' between words, and the American
// spelling "synchronization".
std::optional<Factor> factor_from_name(std::string_view s);

// [SECTION] the plan

enum class ConditionKind { Model, GroundTruth, Baseline, Mismatched };
std::string_view kind_name(ConditionKind k);  // "model", "ground_truth", "baseline", "mismatched"

struct Condition {
  std::string id;  // "M", "GT", "BASE", "E", "M_T07": letters, digits, '_', '.', '-'
  ConditionKind kind = ConditionKind::Model;
  std::string label;            // legend text (defaults to id)
  std::filesystem::path model;  // checkpoint (model, baseline, mismatched); resolved against the plan
  nlohmann::json options = nlohmann::json::object();  // sampling / ablation settings for the renderer
};

// An IPU given in the plan's `ipus`, or found by segmenting the words of a session listed in
// `sessions` (MODEL.md segmentation, ipu.hpp; id "<session stem>_<k>", utterance = the session).
struct PlanIpu {
  std::string id;
  std::filesystem::path session;  // the session JSON holding audio, words and ground truth
  std::filesystem::path audio;    // optional: the recording's audio file (for external renderers)
  std::string utterance;          // source utterance (defaults to id); E never pairs within one
  double start_s = 0, end_s = 0;
  double duration_s() const { return end_s - start_s; }
};

// split: each participant sees every IPU once, in one condition (n IPUs, a multiple of k);
// full: each participant sees every stimulus (k x n trials).
enum class Design { Split, Full };

struct Plan {
  std::filesystem::path file;  // the plan's path (relative paths inside resolve against its folder)
  std::string name;
  uint64_t seed = 1;
  int participants = 0;
  Design design = Design::Split;
  std::string mouth = "blur";  // "blur", "still" or "visible": what the renderer does to the mouth
  double fps = 24.0;
  int width = 640, height = 480;
  double pairing_tolerance = 0.10;  // E: |d_audio - d_source| <= tolerance * d_source
  int attention_count = 2;          // attention-check trials per participant
  int attention_answer = 2;         // the instructed answer (1..7) on every factor
  std::string attention_condition;  // condition whose videos serve as checks (default GT / first)
  std::vector<Condition> conditions;
  std::vector<PlanIpu> ipus;

  size_t condition_index(std::string_view id) const;  // throws Error when absent
};

// Parses and validates; every problem is a FileError naming `file` and the JSON path.
Plan parse_plan(const nlohmann::json& j, const std::filesystem::path& file);
Plan load_plan(const std::filesystem::path& file);

// [SECTION] generating a plan from sessions

// What `study plan` asks for: n IPUs chosen from the sessions' IPUs (segmented as `sessions` in a
// plan is), with the given conditions and render settings.
struct PlanRequest {
  std::string name = "study";
  uint64_t seed = 42;
  int participants = 0;             // 0: the smallest multiple of the Williams square's rows that is >= 24
  int n = 12;                       // IPUs to choose
  double min_s = 1.0, max_s = 8.0;  // candidate IPU durations
  std::vector<std::filesystem::path> sessions;
  nlohmann::json conditions = nlohmann::json::array();  // the plan's "conditions" array
  nlohmann::json render = nlohmann::json::object();     // the plan's "render" object
};

// Sessions for the recordings of a training corpus (corpus.hpp: DIR/manifest.json records each
// recording's audio, words, OpenFace ground truth and speaker): one `<id>.session.json` per
// recording written into `out_dir`, for the SI split's test speakers (`speakers` = "si-test") or
// every recording ("all"). Returns their paths in manifest order. Throws FileError naming the
// manifest when it is unreadable, has no SI test speakers, or a recording lacks an input.
std::vector<std::filesystem::path> write_corpus_sessions(const std::filesystem::path& corpus_dir,
                                                         const std::filesystem::path& out_dir,
                                                         const std::string& speakers = "si-test");

// A validated plan (JSON, explicit "ipus") for `plan_file`. Stratified by duration: the candidate
// IPUs sorted by duration are cut into n strata of (nearly) equal count and one IPU is drawn from
// each with the seed, so short and long IPUs are represented as in the sessions. With an E
// condition there are ceil(n / 2) strata of two IPUs: one drawn, and the one of another
// utterance nearest to it in duration, so that each has a donor of similar length; the draw is
// repeated (up to 200 times, seeded) until the E pairing exists.
// Design "split" when n is a multiple of the conditions, else "full". Throws FileError naming
// the plan file (or a session) when there are fewer than n candidates or no draw can be paired.
nlohmann::json generate_plan(const PlanRequest& req, const std::filesystem::path& plan_file);

// [SECTION] stimuli and the E pairing rule

// For each IPU, the IPU whose audio it is played with in a mismatched (E) condition: a different
// IPU from a different utterance whose duration is within the tolerance; every IPU donates its
// audio at most once; nearest duration preferred; a maximum bipartite matching (Kuhn) visited
// in a seeded order, so the pairing is deterministic for a seed and found whenever one exists.
// Throws FileError (the plan) naming the IPUs left without a donor.
std::vector<size_t> pair_audio_donors(const Plan& plan);

struct Stimulus {
  std::string id;  // "<condition>__<ipu>"
  size_t condition = 0;
  size_t source_ipu = 0;  // whose motion (model prediction / ground truth) is shown
  size_t audio_ipu = 0;   // whose audio is played (== source_ipu except for E)
  double duration_s = 0;  // E: the shorter of the two IPUs
  std::string file;       // relative to the study folder: "stimuli/<id>.mp4"
};
// Every condition x every IPU, condition-major in plan order.
std::vector<Stimulus> plan_stimuli(const Plan& plan);

// [SECTION] presentation orders

// Williams design: k rows for even k, 2k rows (the square and its mirror) for odd k; each row is
// a permutation of 0..k-1, every condition appears once per column per k rows, and every ordered
// pair of distinct conditions follows each other equally often (first-order carry-over balance).
std::vector<std::vector<int>> williams_square(int k);

struct Trial {
  bool attention = false;
  size_t stimulus = 0;      // index into the stimuli
  int expected_answer = 0;  // attention checks: the instructed answer
};
struct Orders {
  std::vector<std::vector<Trial>> participants;
  int square_rows = 0;             // participants in a multiple of this give exact balance
  bool position_balanced = false;  // participants % square_rows == 0
};
// Trials come in blocks of k (one per condition, in the order of a Williams row that shifts by
// one per block and per participant); block contents and their order are seeded shuffles.
Orders presentation_orders(const Plan& plan, const std::vector<Stimulus>& stimuli);

// [SECTION] files of the study folder

struct ManifestEntry {
  std::string file, condition, source_ipu, audio_ipu;
  double duration_s = 0;
  std::string sha256;
};

std::string questionnaire_csv(const Plan& plan);
std::string orders_csv(const Plan& plan, const std::vector<Stimulus>& stimuli, const Orders& orders);
nlohmann::json stimuli_json(const Plan& plan, const std::vector<Stimulus>& stimuli);  // the job list
std::string manifest_csv(const std::vector<ManifestEntry>& entries);
nlohmann::json manifest_json(const std::vector<ManifestEntry>& entries);

// Writes questionnaire.csv, orders.csv, stimuli.json (the job list) and plan.json (resolved copy).
void write_study_files(const Plan& plan, const std::vector<Stimulus>& stimuli, const Orders& orders,
                       const std::filesystem::path& dir);

// [SECTION] rendering every stimulus, resumably

// Renders one stimulus into `out` (a temporary path: the runner renames it when the call
// returns). Throws on failure. Called from several threads at once.
using RenderOne = std::function<void(const Plan&, const Stimulus&, const std::filesystem::path& out)>;

struct BuildSummary {
  int total = 0, rendered = 0, skipped = 0;
};
// Renders the stimuli whose output is missing or whose checksum differs from the one recorded in
// DIR/manifest.partial.json (updated after every stimulus), with `threads` workers; then writes
// manifest.csv and manifest.json. Stops between stimuli when progress.stop is set (throws
// Interrupted; a rerun resumes). A failing stimulus stops the run after the running ones finish
// and is rethrown with the stimulus id.
BuildSummary build_stimuli(const Plan& plan, const std::vector<Stimulus>& stimuli,
                           const std::filesystem::path& dir, const RenderOne& render, int threads,
                           const Progress& progress = {});

}  // namespace upperface::study
