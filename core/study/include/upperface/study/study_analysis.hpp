// Analysis of perception-study ratings: per-condition means with t intervals, one-way ANOVA,
// Fisher's LSD, Shapiro-Wilk per condition and Mann-Whitney tests, per factor; reports as
// JSON, Markdown and CSV.
//
// Ratings CSV (one row per rated video, "wide" format, header required, any column order):
//   participant,condition,stimulus,naturalness,coherence,human_likeness,synchronisation,alignment
//   P001,M,M__ipu03,5,6,5,4,5
// participant and condition are required; at least one factor column; values are whole numbers
// 1..7, empty or NA when not answered. Optional columns: stimulus, position, kind ("trial" or
// "attention"), expected_answer (the instructed answer of an attention check).
#pragma once
#include <array>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <vector>

#include "upperface/base/stats.hpp"
#include "upperface/study/study.hpp"

namespace upperface::study {

struct RatingRow {
  size_t line = 0;  // 1-based line in the file
  std::string participant, condition, stimulus;
  bool attention = false;
  int expected_answer = 0;                                         // 0 when not given
  std::array<double, kNumFactors> value{NAN, NAN, NAN, NAN, NAN};  // NaN = not rated / not a column
};

struct Ratings {
  std::filesystem::path file;
  std::vector<Factor> factors;  // the factor columns present, in table order
  std::vector<RatingRow> rows;
};

// Throws FileError "FILE: line N: what" on any malformed content.
Ratings parse_ratings(std::string_view text, const std::filesystem::path& file);
Ratings load_ratings(const std::filesystem::path& file);

struct AnalysisOptions {
  std::vector<std::string> condition_order;  // empty: order of first appearance
  bool per_participant = false;              // average each participant's ratings per condition first
  int attention_answer = 0;                  // > 0: the instructed answer when no expected_answer column
  double level = 0.95;
};

struct ConditionStats {
  std::string condition;
  stats::MeanCI ci;
  bool normality_tested = false;
  stats::ShapiroWilk shapiro;
  std::string note;  // why a test was skipped
};
struct PairTest {
  size_t a = 0, b = 0;  // condition indices
  stats::PairwiseT lsd;
  bool mw_ok = false;
  stats::RankSum mw;
};
struct FactorAnalysis {
  Factor factor = Factor::Naturalness;
  std::vector<ConditionStats> conditions;
  bool anova_ok = false;
  stats::Anova anova;
  std::string note;
  std::vector<PairTest> pairs;
};
struct Analysis {
  std::filesystem::path file;
  AnalysisOptions options;
  std::vector<std::string> conditions;
  std::vector<FactorAnalysis> factors;
  size_t ratings_used = 0, participants = 0;
  size_t attention_rows = 0;
  std::vector<std::string> excluded_participants;  // failed an attention check
};

Analysis analyze(const Ratings& ratings, const AnalysisOptions& options = {});
nlohmann::json to_json(const Analysis& a);
std::string to_markdown(const Analysis& a);
std::string summary_csv(const Analysis& a);  // factor,condition,n,mean,sd,ci_lo,ci_hi,shapiro_w,shapiro_p
std::string tests_csv(const Analysis& a);    // factor,test,a,b,statistic,df1,df2,p,...

}  // namespace upperface::study
