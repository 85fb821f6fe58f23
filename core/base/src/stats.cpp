// Study statistics over Boost.Math distributions (see stats.hpp for the references).
#include "upperface/base/stats.hpp"

#include <algorithm>
#include <boost/math/distributions/fisher_f.hpp>
#include <boost/math/distributions/normal.hpp>
#include <boost/math/distributions/students_t.hpp>
#include <cmath>
#include <numeric>
#include <random>
#include <string>

#include "upperface/base/error.hpp"

namespace upperface::stats {

namespace bm = boost::math;

namespace {

void check_finite(std::span<const double> x, const char* what) {
  for (double v : x)
    if (!std::isfinite(v)) throw Error(std::string(what) + ": a value is not finite");
}

double mean_of(std::span<const double> x) {
  return std::accumulate(x.begin(), x.end(), 0.0) / double(x.size());
}

double sum_sq_dev(std::span<const double> x, double m) {
  double s = 0;
  for (double v : x) s += (v - m) * (v - m);
  return s;
}

// Upper and lower tail of the standard normal without cancellation.
double pnorm_upper(double z) { return bm::cdf(bm::complement(bm::normal(), z)); }
double pnorm_lower(double z) { return bm::cdf(bm::normal(), z); }

double p_from_z(double z, Alternative alt) {
  switch (alt) {
    case Alternative::Greater:
      return pnorm_upper(z);
    case Alternative::Less:
      return pnorm_lower(z);
    default:
      return std::min(1.0, 2.0 * std::min(pnorm_lower(z), pnorm_upper(z)));
  }
}

double p_from_t(double t, double df, Alternative alt) {
  bm::students_t dist(df);
  switch (alt) {
    case Alternative::Greater:
      return bm::cdf(bm::complement(dist, t));
    case Alternative::Less:
      return bm::cdf(dist, t);
    default:
      return 2.0 * bm::cdf(bm::complement(dist, std::fabs(t)));
  }
}

// sum over tie groups of (t^3 - t), for the variance corrections.
double tie_sum(std::span<const double> values) {
  std::vector<double> v(values.begin(), values.end());
  std::sort(v.begin(), v.end());
  double s = 0;
  for (size_t i = 0; i < v.size();) {
    size_t j = i;
    while (j < v.size() && v[j] == v[i]) ++j;
    double t = double(j - i);
    s += t * t * t - t;
    i = j;
  }
  return s;
}

// Exact p from a discrete null distribution given as counts over integer statistic values,
// following R: two-sided = min(1, 2 * the smaller tail beyond q on the side of q).
double exact_p(const std::vector<double>& counts, double q, Alternative alt) {
  const double total = std::accumulate(counts.begin(), counts.end(), 0.0);
  auto cdf = [&](long k) {  // P(S <= k)
    double s = 0;
    for (long i = 0; i <= k && i < long(counts.size()); ++i) s += counts[size_t(i)];
    return s / total;
  };
  const long qi = long(std::llround(q));
  const double upper = 1.0 - cdf(qi - 1);  // P(S >= q)
  const double lower = cdf(qi);            // P(S <= q)
  const double mid = double(counts.size() - 1) / 2.0;
  switch (alt) {
    case Alternative::Greater:
      return upper;
    case Alternative::Less:
      return lower;
    default:
      return std::min(1.0, 2.0 * (q > mid ? upper : lower));
  }
}

// Null distribution of the Mann-Whitney U for sample sizes m, n: counts[u], u = 0..m n.
// Number of m-subsets of ranks 1..m+n with rank sum u + m (m+1)/2 (DP over the ranks).
std::vector<double> rank_sum_counts(size_t m, size_t n) {
  const size_t N = m + n, umax = m * n;
  // ways[j][u]: j of the ranks seen so far chosen, with U contribution u.
  std::vector<std::vector<double>> ways(m + 1, std::vector<double>(umax + 1, 0.0));
  ways[0][0] = 1;
  for (size_t r = 1; r <= N; ++r) {
    // choosing rank r as the j-th chosen one adds (r - j) to U (the y values below it)
    for (size_t j = std::min(m, r); j >= 1; --j) {
      const size_t add = r - j;
      if (add > n) continue;
      for (size_t u = umax; u + 1 > add; --u) {
        ways[j][u] += ways[j - 1][u - add];
        if (u == 0) break;
      }
    }
  }
  return ways[m];
}

// Null distribution of the signed-rank V for n non-zero differences: counts[v], v = 0..n(n+1)/2.
std::vector<double> signed_rank_counts(size_t n) {
  const size_t vmax = n * (n + 1) / 2;
  std::vector<double> c(vmax + 1, 0.0);
  c[0] = 1;
  for (size_t r = 1; r <= n; ++r)
    for (size_t v = vmax; v >= r; --v) c[v] += c[v - r];
  return c;
}

// High 64 bits of a 64x64-bit product (portable, no __int128).
uint64_t mul_hi(uint64_t a, uint64_t b) {
  const uint64_t a_lo = a & 0xffffffffu, a_hi = a >> 32, b_lo = b & 0xffffffffu, b_hi = b >> 32;
  const uint64_t lo_lo = a_lo * b_lo, hi_lo = a_hi * b_lo, lo_hi = a_lo * b_hi, hi_hi = a_hi * b_hi;
  const uint64_t cross = (lo_lo >> 32) + (hi_lo & 0xffffffffu) + lo_hi;
  return hi_hi + (hi_lo >> 32) + (cross >> 32);
}

double poly(const double* c, int nord, double x) {
  double r = c[nord - 1];
  for (int i = nord - 2; i >= 0; --i) r = r * x + c[i];
  return r;
}

}  // namespace

std::vector<double> midranks(std::span<const double> x) {
  std::vector<size_t> idx(x.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::stable_sort(idx.begin(), idx.end(), [&](size_t a, size_t b) { return x[a] < x[b]; });
  std::vector<double> r(x.size());
  for (size_t i = 0; i < idx.size();) {
    size_t j = i;
    while (j < idx.size() && x[idx[j]] == x[idx[i]]) ++j;
    const double rank = (double(i + 1) + double(j)) / 2.0;  // mean of ranks i+1..j
    for (size_t k = i; k < j; ++k) r[idx[k]] = rank;
    i = j;
  }
  return r;
}

double quantile(std::vector<double> x, double q) {
  if (x.empty()) throw Error("quantile of an empty sample");
  std::sort(x.begin(), x.end());
  const double h = (double(x.size()) - 1.0) * std::clamp(q, 0.0, 1.0);
  const size_t lo = size_t(std::floor(h));
  const size_t hi = std::min(lo + 1, x.size() - 1);
  return x[lo] + (h - double(lo)) * (x[hi] - x[lo]);
}

MeanCI mean_ci(std::span<const double> x, double level) {
  if (x.empty()) throw Error("mean interval: no values");
  if (!(level > 0 && level < 1)) throw Error("mean interval: level must be in (0, 1)");
  check_finite(x, "mean interval");
  MeanCI r;
  r.n = x.size();
  r.level = level;
  r.mean = mean_of(x);
  r.lo = r.hi = r.mean;
  if (r.n < 2) return r;
  r.sd = std::sqrt(sum_sq_dev(x, r.mean) / double(r.n - 1));
  r.se = r.sd / std::sqrt(double(r.n));
  const double t = bm::quantile(bm::complement(bm::students_t(double(r.n - 1)), (1 - level) / 2));
  r.lo = r.mean - t * r.se;
  r.hi = r.mean + t * r.se;
  return r;
}

Anova one_way_anova(const std::vector<std::vector<double>>& groups) {
  if (groups.size() < 2) throw Error("ANOVA needs at least 2 groups, got " + std::to_string(groups.size()));
  size_t N = 0;
  double total = 0;
  for (size_t g = 0; g < groups.size(); ++g) {
    if (groups[g].empty()) throw Error("ANOVA: group " + std::to_string(g + 1) + " is empty");
    check_finite(groups[g], "ANOVA");
    N += groups[g].size();
    total += std::accumulate(groups[g].begin(), groups[g].end(), 0.0);
  }
  const size_t k = groups.size();
  if (N <= k) throw Error("ANOVA needs more values than groups (no within-group degrees of freedom)");
  const double grand = total / double(N);
  Anova a;
  for (const auto& g : groups) {
    const double m = mean_of(g);
    a.ss_between += double(g.size()) * (m - grand) * (m - grand);
    a.ss_within += sum_sq_dev(g, m);
  }
  a.df_between = int(k - 1);
  a.df_within = int(N - k);
  a.ms_between = a.ss_between / a.df_between;
  a.ms_within = a.ss_within / a.df_within;
  const double ss_total = a.ss_between + a.ss_within;
  a.eta_squared = ss_total > 0 ? a.ss_between / ss_total : 0.0;
  if (a.ms_within > 0) {
    a.f = a.ms_between / a.ms_within;
    a.p = bm::cdf(bm::complement(bm::fisher_f(a.df_between, a.df_within), a.f));
  } else {
    // Every group constant: F is undefined (infinite when the means differ).
    a.f = a.ss_between > 0 ? INFINITY : NAN;
    a.p = a.ss_between > 0 ? 0.0 : 1.0;
  }
  return a;
}

std::vector<PairwiseT> fisher_lsd(const std::vector<std::vector<double>>& groups, double level) {
  const Anova a = one_way_anova(groups);
  std::vector<PairwiseT> out;
  const double tcrit = bm::quantile(bm::complement(bm::students_t(a.df_within), (1 - level) / 2));
  for (size_t i = 0; i < groups.size(); ++i)
    for (size_t j = i + 1; j < groups.size(); ++j) {
      PairwiseT c;
      c.a = i;
      c.b = j;
      c.df = a.df_within;
      c.diff = mean_of(groups[i]) - mean_of(groups[j]);
      c.se = std::sqrt(a.ms_within * (1.0 / double(groups[i].size()) + 1.0 / double(groups[j].size())));
      if (c.se > 0) {
        c.t = c.diff / c.se;
        c.p = p_from_t(c.t, c.df, Alternative::TwoSided);
      } else {
        c.t = c.diff != 0 ? std::copysign(INFINITY, c.diff) : NAN;
        c.p = c.diff != 0 ? 0.0 : 1.0;
      }
      c.lo = c.diff - tcrit * c.se;
      c.hi = c.diff + tcrit * c.se;
      out.push_back(c);
    }
  return out;
}

ShapiroWilk shapiro_wilk(std::span<const double> xin) {
  // Royston (1995), AS R94: coefficients from normal order-statistic approximations with
  // polynomial corrections for the two extreme ones; p from a normalising transformation of W.
  const size_t n = xin.size();
  if (n < 3 || n > 5000) throw Error("Shapiro-Wilk needs 3 to 5000 values, got " + std::to_string(n));
  check_finite(xin, "Shapiro-Wilk");
  std::vector<double> x(xin.begin(), xin.end());
  std::sort(x.begin(), x.end());
  const double range = x.back() - x.front();
  if (!(range > 1e-19 * std::max(1.0, std::fabs(x.front()))))
    throw Error("Shapiro-Wilk: all values are identical");
  static const double c1[6] = {0.0, 0.221157, -0.147981, -2.071190, 4.434685, -2.706056};
  static const double c2[6] = {0.0, 0.042981, -0.293762, -1.752461, 5.682633, -3.582633};
  static const double c3[4] = {0.5440, -0.39978, 0.025054, -6.714e-4};
  static const double c4[4] = {1.3822, -0.77857, 0.062767, -0.0020322};
  static const double c5[4] = {-1.5861, -0.31082, -0.083751, 0.0038915};
  static const double c6[3] = {-0.4803, -0.082676, 0.0030302};
  static const double g[2] = {-2.273, 0.459};

  const size_t nn2 = n / 2;
  std::vector<double> a(nn2 + 1, 0.0);  // a[1..nn2]: coefficients of the largest values
  const double an = double(n);
  if (n == 3) {
    a[1] = std::sqrt(0.5);
  } else {
    std::vector<double> m(nn2 + 1);
    double summ2 = 0;
    for (size_t i = 1; i <= nn2; ++i) {
      m[i] = bm::quantile(bm::normal(), (double(i) - 0.375) / (an + 0.25));  // negative
      summ2 += m[i] * m[i];
    }
    summ2 *= 2.0;
    const double ssumm2 = std::sqrt(summ2);
    const double rsn = 1.0 / std::sqrt(an);
    const double a1 = poly(c1, 6, rsn) - m[1] / ssumm2;
    size_t i1;
    double fac;
    if (n > 5) {
      i1 = 3;
      const double a2 = -m[2] / ssumm2 + poly(c2, 6, rsn);
      fac =
          std::sqrt((summ2 - 2.0 * m[1] * m[1] - 2.0 * m[2] * m[2]) / (1.0 - 2.0 * a1 * a1 - 2.0 * a2 * a2));
      a[2] = a2;
    } else {
      i1 = 2;
      fac = std::sqrt((summ2 - 2.0 * m[1] * m[1]) / (1.0 - 2.0 * a1 * a1));
    }
    a[1] = a1;
    for (size_t i = i1; i <= nn2; ++i) a[i] = -m[i] / fac;
  }
  // Full antisymmetric coefficient vector over the sorted sample (unit norm, zero sum).
  std::vector<double> coef(n, 0.0);
  for (size_t i = 1; i <= nn2; ++i) {
    coef[n - i] = a[i];
    coef[i - 1] = -a[i];
  }
  // W = squared correlation of the coefficients with the sorted data (scaled by the range).
  double sa = 0, sx = 0;
  for (size_t i = 0; i < n; ++i) {
    sa += coef[i];
    sx += x[i] / range;
  }
  sa /= an;
  sx /= an;
  double ssa = 0, ssx = 0, sax = 0;
  for (size_t i = 0; i < n; ++i) {
    const double da = coef[i] - sa, dx = x[i] / range - sx;
    ssa += da * da;
    ssx += dx * dx;
    sax += da * dx;
  }
  const double ssassx = std::sqrt(ssa * ssx);
  const double w1 = (ssassx - sax) * (ssassx + sax) / (ssa * ssx);  // 1 - W, without cancellation
  ShapiroWilk r;
  r.n = n;
  r.w = 1.0 - w1;
  if (n == 3) {
    const double pi6 = 6.0 / M_PI, stqr = M_PI / 3.0;  // exact for n = 3
    r.p = std::max(0.0, pi6 * (std::asin(std::sqrt(r.w)) - stqr));
    return r;
  }
  double y = std::log(w1);
  double mu, s;
  if (n <= 11) {
    const double gamma = poly(g, 2, an);
    if (y >= gamma) {
      r.p = 1e-99;  // beyond the approximation's range: W is tiny
      return r;
    }
    y = -std::log(gamma - y);
    mu = poly(c3, 4, an);
    s = std::exp(poly(c4, 4, an));
  } else {
    const double xx = std::log(an);
    mu = poly(c5, 4, xx);
    s = std::exp(poly(c6, 3, xx));
  }
  r.p = pnorm_upper((y - mu) / s);
  return r;
}

RankSum mann_whitney(std::span<const double> x, std::span<const double> y, Alternative alt, bool exact,
                     bool continuity) {
  if (x.empty() || y.empty()) throw Error("Mann-Whitney test needs values in both samples");
  check_finite(x, "Mann-Whitney test");
  check_finite(y, "Mann-Whitney test");
  std::vector<double> all(x.begin(), x.end());
  all.insert(all.end(), y.begin(), y.end());
  const auto r = midranks(all);
  const double nx = double(x.size()), ny = double(y.size());
  RankSum out;
  out.n_x = x.size();
  out.n_y = y.size();
  double rx = 0;
  for (size_t i = 0; i < x.size(); ++i) rx += r[i];
  out.u = rx - nx * (nx + 1) / 2;
  const double ties = tie_sum(all);
  out.ties = ties > 0;
  if (exact && !out.ties && x.size() < 50 && y.size() < 50) {
    out.exact = true;
    out.p = exact_p(rank_sum_counts(x.size(), y.size()), out.u, alt);
    return out;
  }
  const double N = nx + ny;
  double z = out.u - nx * ny / 2;
  const double sigma = std::sqrt((nx * ny / 12) * ((N + 1) - ties / (N * (N - 1))));
  if (!(sigma > 0)) throw Error("Mann-Whitney test: every value is tied, the test is undefined");
  double corr = 0;
  if (continuity) {
    if (alt == Alternative::TwoSided)
      corr = z > 0 ? 0.5 : (z < 0 ? -0.5 : 0.0);
    else
      corr = alt == Alternative::Greater ? 0.5 : -0.5;
  }
  z = (z - corr) / sigma;
  out.z = z;
  out.p = p_from_z(z, alt);
  return out;
}

TTest paired_t(std::span<const double> x, std::span<const double> y, Alternative alt, double level) {
  if (x.size() != y.size()) throw Error("paired t test: the samples differ in length");
  if (x.size() < 2) throw Error("paired t test needs at least 2 pairs");
  check_finite(x, "paired t test");
  check_finite(y, "paired t test");
  std::vector<double> d(x.size());
  for (size_t i = 0; i < x.size(); ++i) d[i] = x[i] - y[i];
  const MeanCI m = mean_ci(d, level);
  if (!(m.se > 0)) throw Error("paired t test: the differences are constant");
  TTest t;
  t.df = double(d.size() - 1);
  t.mean_diff = m.mean;
  t.t = m.mean / m.se;
  t.p = p_from_t(t.t, t.df, alt);
  const bm::students_t dist(t.df);
  switch (alt) {  // one-sided alternatives get one-sided intervals, as R's t.test
    case Alternative::Greater:
      t.lo = m.mean - bm::quantile(bm::complement(dist, 1 - level)) * m.se;
      t.hi = INFINITY;
      break;
    case Alternative::Less:
      t.lo = -INFINITY;
      t.hi = m.mean + bm::quantile(bm::complement(dist, 1 - level)) * m.se;
      break;
    default:
      t.lo = m.lo;
      t.hi = m.hi;
  }
  return t;
}

SignedRank wilcoxon_signed_rank(std::span<const double> x, std::span<const double> y, Alternative alt,
                                bool exact, bool continuity) {
  if (x.size() != y.size()) throw Error("signed-rank test: the samples differ in length");
  check_finite(x, "signed-rank test");
  check_finite(y, "signed-rank test");
  std::vector<double> d;
  SignedRank out;
  for (size_t i = 0; i < x.size(); ++i) {
    const double v = x[i] - y[i];
    if (v == 0)
      ++out.zeros;
    else
      d.push_back(v);
  }
  if (d.empty()) throw Error("signed-rank test: every difference is zero");
  out.n = d.size();
  std::vector<double> ad(d.size());
  for (size_t i = 0; i < d.size(); ++i) ad[i] = std::fabs(d[i]);
  const auto r = midranks(ad);
  for (size_t i = 0; i < d.size(); ++i)
    if (d[i] > 0) out.v += r[i];
  const double ties = tie_sum(ad);
  out.ties = ties > 0;
  const double n = double(out.n);
  if (exact && !out.ties && out.zeros == 0 && out.n < 50) {
    out.exact = true;
    out.p = exact_p(signed_rank_counts(out.n), out.v, alt);
    return out;
  }
  double z = out.v - n * (n + 1) / 4;
  const double sigma = std::sqrt(n * (n + 1) * (2 * n + 1) / 24 - ties / 48);
  double corr = 0;
  if (continuity) {
    if (alt == Alternative::TwoSided)
      corr = z > 0 ? 0.5 : (z < 0 ? -0.5 : 0.0);
    else
      corr = alt == Alternative::Greater ? 0.5 : -0.5;
  }
  z = (z - corr) / sigma;
  out.z = z;
  out.p = p_from_z(z, alt);
  return out;
}

BootstrapCI bootstrap_ci(std::span<const double> x, int resamples, double level, uint64_t seed,
                         const Statistic& statistic) {
  if (x.empty()) throw Error("bootstrap: no values");
  if (resamples < 10 || resamples > 10'000'000) throw Error("bootstrap: resamples must be 10..10^7");
  if (!(level > 0 && level < 1)) throw Error("bootstrap: level must be in (0, 1)");
  check_finite(x, "bootstrap");
  const Statistic stat =
      statistic ? statistic : Statistic([](std::span<const double> v) { return mean_of(v); });
  std::mt19937_64 rng(seed);  // fully specified by the standard, so resamples are portable
  std::vector<double> buf(x.size());
  std::vector<double> reps(static_cast<size_t>(resamples));
  for (int b = 0; b < resamples; ++b) {
    for (auto& v : buf) {
      // Lemire's multiply-shift maps 64 random bits to [0, n) identically everywhere
      // (std::uniform_int_distribution is implementation-defined).
      v = x[size_t(mul_hi(rng(), x.size()))];
    }
    reps[size_t(b)] = stat(buf);
  }
  BootstrapCI ci;
  ci.estimate = stat(x);
  ci.resamples = resamples;
  ci.level = level;
  ci.lo = quantile(reps, (1 - level) / 2);
  ci.hi = quantile(reps, 1 - (1 - level) / 2);
  return ci;
}

}  // namespace upperface::stats
