// Ratings CSV reader and the per-factor analysis of a perception study.
#include "upperface/study/study_analysis.hpp"

#include <algorithm>
#include <charconv>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "upperface/base/csv.hpp"
#include "upperface/base/error.hpp"

namespace upperface::study {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// RFC 4180 fields of one record starting at `pos`; advances `pos` and `line` past the record.
std::vector<std::string> csv_record(std::string_view t, size_t& pos, size_t& line, const fs::path& file) {
  std::vector<std::string> fields;
  std::string cur;
  bool quoted = false, was_quoted = false;
  const size_t start_line = line;
  while (pos < t.size()) {
    const char c = t[pos];
    if (quoted) {
      if (c == '"') {
        if (pos + 1 < t.size() && t[pos + 1] == '"') {
          cur += '"';
          pos += 2;
          continue;
        }
        quoted = false;
        ++pos;
        continue;
      }
      if (c == '\n') ++line;
      cur += c;
      ++pos;
      continue;
    }
    if (c == '"') {
      if (!cur.empty())
        throw FileError(file, "line " + std::to_string(line) + ": a quote inside an unquoted field");
      quoted = was_quoted = true;
      ++pos;
    } else if (c == ',') {
      fields.push_back(std::move(cur));
      cur.clear();
      was_quoted = false;
      ++pos;
    } else if (c == '\r' || c == '\n') {
      if (c == '\r' && pos + 1 < t.size() && t[pos + 1] == '\n') ++pos;
      ++pos;
      ++line;
      fields.push_back(std::move(cur));
      return fields;
    } else {
      if (was_quoted && c != ' ')
        throw FileError(file, "line " + std::to_string(line) + ": text after a closing quote");
      cur += c;
      ++pos;
    }
  }
  if (quoted)
    throw FileError(file, "line " + std::to_string(start_line) + ": a quoted field is never closed");
  fields.push_back(std::move(cur));
  ++line;
  return fields;
}

std::string trim(std::string s) {
  const auto b = s.find_first_not_of(" \t");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t");
  return s.substr(b, e - b + 1);
}

std::string lower(std::string s) {
  for (auto& c : s) c = char(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string fmt(double v, int prec) { return fixed_number(v, prec); }

std::string fmt_p(double p) {
  if (std::isnan(p)) return "";
  if (p < 0.0001) {
    std::ostringstream os;
    os.precision(2);
    os << std::scientific << p;
    return os.str();
  }
  return fmt(p, 4);
}

json num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

}  // namespace

Ratings parse_ratings(std::string_view text, const fs::path& file) {
  if (text.size() >= 3 && static_cast<unsigned char>(text[0]) == 0xEF &&
      static_cast<unsigned char>(text[1]) == 0xBB && static_cast<unsigned char>(text[2]) == 0xBF)
    text.remove_prefix(3);  // UTF-8 byte-order mark from spreadsheet exports
  if (text.find_first_not_of(" \t\r\n") == std::string_view::npos)
    throw FileError(file, "the ratings file is empty");
  size_t pos = 0, line = 1;
  const auto header = csv_record(text, pos, line, file);
  enum Col { Participant, ConditionCol, StimulusCol, Kind, Position, Expected, FactorCol };
  struct Column {
    Col col;
    Factor factor = Factor::Naturalness;
  };
  std::vector<Column> cols;
  std::set<std::string> seen;
  Ratings r;
  r.file = file;
  std::array<bool, kNumFactors> present{};
  for (size_t i = 0; i < header.size(); ++i) {
    const std::string name = lower(trim(header[i]));
    if (!seen.insert(name).second) throw FileError(file, "line 1: duplicate column '" + name + "'");
    if (name == "participant")
      cols.push_back({Participant});
    else if (name == "condition")
      cols.push_back({ConditionCol});
    else if (name == "stimulus")
      cols.push_back({StimulusCol});
    else if (name == "kind")
      cols.push_back({Kind});
    else if (name == "position")
      cols.push_back({Position});
    else if (name == "expected_answer")
      cols.push_back({Expected});
    else if (auto f = factor_from_name(name)) {
      cols.push_back({FactorCol, *f});
      present[size_t(*f)] = true;
    } else {
      std::string factors;
      for (const auto& fi : kFactorTable) factors += std::string(", ") + std::string(fi.key);
      throw FileError(file,
                      "line 1: unknown column '" + trim(header[i]) +
                          "' (expected participant, condition, stimulus, kind, position, expected_answer" +
                          factors + ")");
    }
  }
  if (!seen.count("participant")) throw FileError(file, "line 1: no 'participant' column");
  if (!seen.count("condition")) throw FileError(file, "line 1: no 'condition' column");
  for (const auto& f : kFactorTable)
    if (present[size_t(f.factor)]) r.factors.push_back(f.factor);
  if (r.factors.empty()) throw FileError(file, "line 1: no factor column (naturalness, coherence, ...)");

  while (pos < text.size()) {
    const size_t this_line = line;
    auto fields = csv_record(text, pos, line, file);
    if (fields.size() == 1 && trim(fields[0]).empty()) continue;  // blank line
    const std::string at = "line " + std::to_string(this_line) + ": ";
    if (fields.size() != cols.size())
      throw FileError(file, at + std::to_string(fields.size()) + " fields, the header has " +
                                std::to_string(cols.size()));
    RatingRow row;
    row.line = this_line;
    for (size_t i = 0; i < cols.size(); ++i) {
      const std::string v = trim(fields[i]);
      const std::string col = trim(header[i]);
      switch (cols[i].col) {
        case Participant:
          if (v.empty()) throw FileError(file, at + "empty participant");
          row.participant = v;
          break;
        case ConditionCol:
          if (v.empty()) throw FileError(file, at + "empty condition");
          row.condition = v;
          break;
        case StimulusCol:
          row.stimulus = v;
          break;
        case Position:
          break;
        case Kind: {
          const std::string k = lower(v);
          if (k == "attention")
            row.attention = true;
          else if (k != "trial" && !k.empty())
            throw FileError(file, at + "kind must be 'trial' or 'attention', got '" + v + "'");
          break;
        }
        case Expected:
        case FactorCol: {
          if (v.empty() || v == "NA" || v == "na") break;
          int x = 0;
          auto [p, ec] = std::from_chars(v.data(), v.data() + v.size(), x);
          if (ec != std::errc() || p != v.data() + v.size())
            throw FileError(file, at + col + " must be a whole number 1.." + std::to_string(kLikertPoints) +
                                      " (or empty / NA), got '" + v + "'");
          if (x < 1 || x > kLikertPoints)
            throw FileError(
                file, at + col + " is " + v + ", outside the 1.." + std::to_string(kLikertPoints) + " scale");
          if (cols[i].col == Expected)
            row.expected_answer = x;
          else
            row.value[size_t(cols[i].factor)] = x;
          break;
        }
      }
    }
    r.rows.push_back(std::move(row));
  }
  if (r.rows.empty()) throw FileError(file, "no ratings after the header");
  return r;
}

Ratings load_ratings(const fs::path& file) {
  std::ifstream f(file, std::ios::binary);
  if (!f) throw FileError(file, "cannot open the ratings file");
  std::stringstream ss;
  ss << f.rdbuf();
  return parse_ratings(ss.str(), file);
}

Analysis analyze(const Ratings& ratings, const AnalysisOptions& options) {
  Analysis a;
  a.file = ratings.file;
  a.options = options;
  // Attention checks: a participant fails when any check has an answer other than the instructed one.
  std::set<std::string> failed;
  for (const auto& row : ratings.rows) {
    if (!row.attention) continue;
    ++a.attention_rows;
    const int want = row.expected_answer > 0 ? row.expected_answer : options.attention_answer;
    if (want <= 0) continue;
    for (Factor f : ratings.factors) {
      const double v = row.value[size_t(f)];
      if (!std::isnan(v) && int(v) != want) failed.insert(row.participant);
    }
  }
  a.excluded_participants.assign(failed.begin(), failed.end());

  // Condition order.
  std::vector<std::string> seen_order;
  for (const auto& row : ratings.rows)
    if (!row.attention && std::find(seen_order.begin(), seen_order.end(), row.condition) == seen_order.end())
      seen_order.push_back(row.condition);
  if (options.condition_order.empty()) {
    a.conditions = seen_order;
  } else {
    a.conditions = options.condition_order;
    for (const auto& c : seen_order)
      if (std::find(a.conditions.begin(), a.conditions.end(), c) == a.conditions.end())
        throw FileError(ratings.file,
                        "condition '" + c + "' is in the ratings but not in the given condition order");
    for (const auto& c : a.conditions)
      if (std::find(seen_order.begin(), seen_order.end(), c) == seen_order.end())
        throw FileError(ratings.file, "condition '" + c + "' of the given order has no ratings");
  }
  if (a.conditions.empty()) throw FileError(ratings.file, "no trial ratings (only attention checks?)");
  auto cond_index = [&](const std::string& c) {
    return size_t(std::find(a.conditions.begin(), a.conditions.end(), c) - a.conditions.begin());
  };

  std::set<std::string> participants;
  for (const auto& row : ratings.rows)
    if (!row.attention && !failed.count(row.participant)) {
      participants.insert(row.participant);
      ++a.ratings_used;
    }
  a.participants = participants.size();
  if (a.ratings_used == 0) throw FileError(ratings.file, "every participant failed an attention check");

  const size_t k = a.conditions.size();
  for (Factor f : ratings.factors) {
    FactorAnalysis fa;
    fa.factor = f;
    std::vector<std::vector<double>> groups(k);
    if (options.per_participant) {
      std::map<std::pair<std::string, size_t>, std::pair<double, int>> acc;
      for (const auto& row : ratings.rows) {
        const double v = row.value[size_t(f)];
        if (row.attention || failed.count(row.participant) || std::isnan(v)) continue;
        auto& e = acc[{row.participant, cond_index(row.condition)}];
        e.first += v;
        ++e.second;
      }
      for (const auto& [key, e] : acc) groups[key.second].push_back(e.first / e.second);
    } else {
      for (const auto& row : ratings.rows) {
        const double v = row.value[size_t(f)];
        if (row.attention || failed.count(row.participant) || std::isnan(v)) continue;
        groups[cond_index(row.condition)].push_back(v);
      }
    }
    for (size_t c = 0; c < k; ++c) {
      ConditionStats cs;
      cs.condition = a.conditions[c];
      if (groups[c].empty()) {
        cs.note = "no ratings";
      } else {
        cs.ci = stats::mean_ci(groups[c], options.level);
        if (groups[c].size() < 3) {
          cs.note = "Shapiro-Wilk needs 3 or more values";
        } else if (*std::min_element(groups[c].begin(), groups[c].end()) ==
                   *std::max_element(groups[c].begin(), groups[c].end())) {
          cs.note = "all ratings identical: not normal (Shapiro-Wilk undefined)";
        } else if (groups[c].size() > 5000) {
          cs.note = "Shapiro-Wilk is defined up to 5000 values";
        } else {
          cs.shapiro = stats::shapiro_wilk(groups[c]);
          cs.normality_tested = true;
        }
      }
      fa.conditions.push_back(std::move(cs));
    }
    const bool all_rated =
        std::all_of(groups.begin(), groups.end(), [](const auto& g) { return !g.empty(); });
    size_t total = 0;
    for (const auto& g : groups) total += g.size();
    if (k < 2) {
      fa.note = "one condition: nothing to compare";
    } else if (!all_rated) {
      fa.note = "a condition has no ratings on this factor: no ANOVA";
    } else if (total <= k) {
      fa.note = "one value per condition: no within-condition variance";
    } else {
      fa.anova = stats::one_way_anova(groups);
      fa.anova_ok = true;
      const auto lsd = stats::fisher_lsd(groups, options.level);
      for (const auto& l : lsd) {
        PairTest pt;
        pt.a = l.a;
        pt.b = l.b;
        pt.lsd = l;
        try {
          pt.mw = stats::mann_whitney(groups[l.a], groups[l.b]);
          pt.mw_ok = true;
        } catch (const Error&) {
          pt.mw_ok = false;  // every value tied across both conditions
        }
        fa.pairs.push_back(pt);
      }
    }
    a.factors.push_back(std::move(fa));
  }
  return a;
}

json to_json(const Analysis& a) {
  json factors = json::array();
  for (const auto& fa : a.factors) {
    json conds = json::array();
    for (const auto& c : fa.conditions) {
      json o = {{"condition", c.condition}, {"n", c.ci.n},           {"mean", num(c.ci.mean)},
                {"sd", num(c.ci.sd)},       {"ci_lo", num(c.ci.lo)}, {"ci_hi", num(c.ci.hi)}};
      if (c.normality_tested)
        o["shapiro_wilk"] = {{"w", c.shapiro.w}, {"p", c.shapiro.p}};
      else
        o["shapiro_wilk"] = nullptr;
      if (!c.note.empty()) o["note"] = c.note;
      conds.push_back(o);
    }
    json f = {{"factor", info(fa.factor).key}, {"label", info(fa.factor).label}, {"conditions", conds}};
    if (fa.anova_ok)
      f["anova"] = {
          {"f", num(fa.anova.f)}, {"df_between", fa.anova.df_between},   {"df_within", fa.anova.df_within},
          {"p", fa.anova.p},      {"eta_squared", fa.anova.eta_squared}, {"ms_within", fa.anova.ms_within}};
    else
      f["anova"] = nullptr;
    if (!fa.note.empty()) f["note"] = fa.note;
    json pairs = json::array();
    for (const auto& p : fa.pairs) {
      json o = {{"a", a.conditions[p.a]},
                {"b", a.conditions[p.b]},
                {"lsd",
                 {{"diff", p.lsd.diff},
                  {"t", num(p.lsd.t)},
                  {"df", p.lsd.df},
                  {"p", p.lsd.p},
                  {"ci_lo", p.lsd.lo},
                  {"ci_hi", p.lsd.hi}}}};
      if (p.mw_ok)
        o["mann_whitney"] = {
            {"u", p.mw.u}, {"z", p.mw.z}, {"p", p.mw.p}, {"exact", p.mw.exact}, {"ties", p.mw.ties}};
      else
        o["mann_whitney"] = nullptr;
      pairs.push_back(o);
    }
    f["pairs"] = pairs;
    factors.push_back(f);
  }
  return {{"format", "upperface-study-analysis"},
          {"version", 1},
          {"ratings", a.file.string()},
          {"level", a.options.level},
          {"unit", a.options.per_participant ? "participant mean per condition" : "rating"},
          {"conditions", a.conditions},
          {"ratings_used", a.ratings_used},
          {"participants", a.participants},
          {"attention_rows", a.attention_rows},
          {"excluded_participants", a.excluded_participants},
          {"factors", factors}};
}

std::string to_markdown(const Analysis& a) {
  std::ostringstream md;
  const int pct = int(std::lround(a.options.level * 100));
  md << "# Perception study analysis\n\n";
  md << "Ratings: `" << a.file.string() << "`; " << a.ratings_used << " ratings from " << a.participants
     << " participants; unit of analysis: "
     << (a.options.per_participant ? "each participant's mean per condition" : "each rating") << ".\n";
  if (a.attention_rows > 0)
    md << "Attention-check rows: " << a.attention_rows
       << " (excluded from the analysis); participants excluded for "
       << "a wrong answer: " << (a.excluded_participants.empty() ? std::string("none") : "");
  for (size_t i = 0; i < a.excluded_participants.size(); ++i)
    md << (i ? ", " : "") << a.excluded_participants[i];
  if (a.attention_rows > 0) md << ".\n";
  md << "\nConditions: ";
  for (size_t i = 0; i < a.conditions.size(); ++i) md << (i ? ", " : "") << "`" << a.conditions[i] << "`";
  md << ".\n\n";
  for (const auto& fa : a.factors) {
    md << "## " << info(fa.factor).label << "\n\n";
    md << "| condition | n | mean | sd | " << pct
       << " % CI | Shapiro-Wilk W | p |\n|---|---|---|---|---|---|---|\n";
    for (const auto& c : fa.conditions) {
      md << "| " << c.condition << " | " << c.ci.n << " | " << fmt(c.ci.mean, 2) << " | " << fmt(c.ci.sd, 2)
         << " | [" << fmt(c.ci.lo, 2) << ", " << fmt(c.ci.hi, 2) << "] | ";
      if (c.normality_tested)
        md << fmt(c.shapiro.w, 4) << " | " << fmt_p(c.shapiro.p) << " |\n";
      else
        md << "— | " << c.note << " |\n";
    }
    md << "\n";
    if (fa.anova_ok) {
      md << "One-way between-subjects ANOVA: F(" << fa.anova.df_between << ", " << fa.anova.df_within
         << ") = " << fmt(fa.anova.f, 3) << ", p = " << fmt_p(fa.anova.p)
         << ", eta² = " << fmt(fa.anova.eta_squared, 3) << ".\n\n";
      md << "| pair | difference | LSD t | LSD p | Mann-Whitney U | MW p |\n|---|---|---|---|---|---|\n";
      for (const auto& p : fa.pairs) {
        md << "| " << a.conditions[p.a] << " − " << a.conditions[p.b] << " | " << fmt(p.lsd.diff, 2) << " | "
           << fmt(p.lsd.t, 3) << " | " << fmt_p(p.lsd.p) << " | ";
        if (p.mw_ok)
          md << fmt(p.mw.u, 1) << " | " << fmt_p(p.mw.p) << (p.mw.exact ? " (exact)" : "") << " |\n";
        else
          md << "— | all values tied |\n";
      }
      md << "\n";
    } else {
      md << "No ANOVA: " << fa.note << ".\n\n";
    }
  }
  md << "Methods: means with Student-t " << pct
     << " % intervals; one-way between-subjects ANOVA; Fisher's LSD "
     << "(pairwise t with the ANOVA's within-condition mean square, unadjusted); Shapiro-Wilk per condition "
     << "(Royston 1995, AS R94); Mann-Whitney U / Wilcoxon rank-sum, two-sided, exact without ties for "
     << "samples under 50, otherwise normal approximation with ties and continuity corrections (as R's "
     << "wilcox.test).\n";
  return md.str();
}

std::string summary_csv(const Analysis& a) {
  std::string s = "factor,condition,n,mean,sd,ci_lo,ci_hi,shapiro_w,shapiro_p\n";
  for (const auto& fa : a.factors)
    for (const auto& c : fa.conditions)
      s += std::string(info(fa.factor).key) + "," + csv_field(c.condition) + "," + std::to_string(c.ci.n) +
           "," + fmt(c.ci.mean, 6) + "," + fmt(c.ci.sd, 6) + "," + fmt(c.ci.lo, 6) + "," + fmt(c.ci.hi, 6) +
           "," + (c.normality_tested ? fmt(c.shapiro.w, 6) + "," + fmt(c.shapiro.p, 6) : std::string(",")) +
           "\n";
  return s;
}

std::string tests_csv(const Analysis& a) {
  std::string s = "factor,test,a,b,statistic,df1,df2,p,effect\n";
  for (const auto& fa : a.factors) {
    const std::string key(info(fa.factor).key);
    if (fa.anova_ok)
      s += key + ",anova,,," + fmt(fa.anova.f, 6) + "," + std::to_string(fa.anova.df_between) + "," +
           std::to_string(fa.anova.df_within) + "," + fmt(fa.anova.p, 8) + "," +
           fmt(fa.anova.eta_squared, 6) + "\n";
    for (const auto& p : fa.pairs) {
      const std::string pa = csv_field(a.conditions[p.a]), pb = csv_field(a.conditions[p.b]);
      s += key + ",lsd," + pa + "," + pb + "," + fmt(p.lsd.t, 6) + "," + std::to_string(p.lsd.df) + ",," +
           fmt(p.lsd.p, 8) + "," + fmt(p.lsd.diff, 6) + "\n";
      if (p.mw_ok)
        s += key + ",mann_whitney," + pa + "," + pb + "," + fmt(p.mw.u, 1) + ",,," + fmt(p.mw.p, 8) + "," +
             fmt(p.mw.z, 6) + "\n";
    }
  }
  return s;
}

}  // namespace upperface::study
