// Statistics for perception studies and evaluation: t intervals, one-way ANOVA, Fisher's LSD,
// Shapiro-Wilk, Wilcoxon rank-sum / signed-rank, paired t and bootstrap intervals.
//
// Distributions come from Boost.Math (students_t, fisher_f, normal); the rank tests follow R's
// stats::wilcox.test and Shapiro-Wilk follows Royston (1995), algorithm AS R94, as R's
// stats::shapiro.test does. Every function throws upperface::Error on unusable input
// (too few values, non-finite values, zero variance where a ratio needs it).
//
//   std::vector<std::vector<double>> groups = {{...}, {...}, {...}};
//   auto a = upperface::stats::one_way_anova(groups);      // a.f, a.p, a.eta_squared
//   auto lsd = upperface::stats::fisher_lsd(groups);       // one entry per pair i < j
#pragma once
#include <cstddef>
#include <cstdint>
#include <functional>
#include <span>
#include <vector>

namespace upperface::stats {

enum class Alternative { TwoSided, Greater, Less };  // "greater": x is shifted above y

// Mean with a t interval: mean +- t_{level}(n-1) * sd / sqrt(n).
struct MeanCI {
  size_t n = 0;
  double mean = 0, sd = 0, se = 0;
  double lo = 0, hi = 0;  // the interval; equal to mean when n == 1
  double level = 0.95;
};
MeanCI mean_ci(std::span<const double> x, double level = 0.95);

// One-way between-subjects ANOVA over k >= 2 groups (each a sample of the response).
struct Anova {
  int df_between = 0, df_within = 0;
  double ss_between = 0, ss_within = 0, ms_between = 0, ms_within = 0;
  double f = 0, p = 1;
  double eta_squared = 0;  // ss_between / ss_total
};
Anova one_way_anova(const std::vector<std::vector<double>>& groups);

// Fisher's least significant difference: every pair (a < b) compared with a t test that uses
// the ANOVA's within-group mean square and its df (no multiplicity adjustment).
struct PairwiseT {
  size_t a = 0, b = 0;
  double diff = 0;  // mean_a - mean_b
  double se = 0, t = 0;
  int df = 0;
  double p = 1;
  double lo = 0, hi = 0;  // interval of diff at `level`
};
std::vector<PairwiseT> fisher_lsd(const std::vector<std::vector<double>>& groups, double level = 0.95);

// Shapiro-Wilk W with Royston's (1995) p-value; 3 <= n <= 5000.
struct ShapiroWilk {
  size_t n = 0;
  double w = 0, p = 1;
};
ShapiroWilk shapiro_wilk(std::span<const double> x);

// Wilcoxon rank-sum (Mann-Whitney) test of x against y. u = R's W: the rank sum of x minus
// n_x (n_x + 1) / 2. Exact p (the permutation distribution) when both samples have fewer than
// 50 values and there are no ties and `exact` is allowed; otherwise the normal approximation
// with the ties correction of the variance and (if `continuity`) a 0.5 continuity correction.
struct RankSum {
  size_t n_x = 0, n_y = 0;
  double u = 0;
  double z = 0;  // the standardised statistic (0 when the exact distribution was used)
  double p = 1;
  bool exact = false;
  bool ties = false;
};
RankSum mann_whitney(std::span<const double> x, std::span<const double> y,
                     Alternative alt = Alternative::TwoSided, bool exact = true, bool continuity = true);

// Paired t test of x - y (same length >= 2).
struct TTest {
  double t = 0, df = 0, p = 1;
  double mean_diff = 0, lo = 0, hi = 0;  // interval of the mean difference at `level`
};
TTest paired_t(std::span<const double> x, std::span<const double> y, Alternative alt = Alternative::TwoSided,
               double level = 0.95);

// Wilcoxon signed-rank test of x - y. Zero differences are dropped (as R does). v = sum of the
// ranks of |d| where d > 0. Exact when fewer than 50 non-zero differences and no ties.
struct SignedRank {
  size_t n = 0;      // non-zero differences used
  size_t zeros = 0;  // dropped zero differences
  double v = 0, z = 0, p = 1;
  bool exact = false;
  bool ties = false;
};
SignedRank wilcoxon_signed_rank(std::span<const double> x, std::span<const double> y,
                                Alternative alt = Alternative::TwoSided, bool exact = true,
                                bool continuity = true);

// Percentile bootstrap interval of `statistic` (the mean when empty) over `resamples` resamples
// drawn with a seeded generator: the same seed gives the same interval on every platform.
struct BootstrapCI {
  double estimate = 0, lo = 0, hi = 0;
  int resamples = 0;
  double level = 0.95;
};
using Statistic = std::function<double(std::span<const double>)>;
BootstrapCI bootstrap_ci(std::span<const double> x, int resamples = 2000, double level = 0.95,
                         uint64_t seed = 1, const Statistic& statistic = {});

// Helpers shared by the tests above, exposed because evaluation reuses them.
std::vector<double> midranks(std::span<const double> x);  // ranks 1..n, ties get their mean
double quantile(std::vector<double> x, double q);         // R's type 7 (linear interpolation)

}  // namespace upperface::stats
