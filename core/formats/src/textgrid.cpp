// Praat TextGrid reader (short/long text, UTF-8/UTF-16) and writer (long, UTF-8); words CSV.
#include "upperface/formats/textgrid.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <optional>

#include "csv_util.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/csv.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/eaf.hpp"

namespace upperface {

namespace fs = std::filesystem;
using detail::format_number;

namespace {

constexpr long kMaxItems = 10'000'000;  // per tier: more is an absurd count, not a TextGrid
constexpr double kTimeEps = 1e-9;       // float noise allowed when comparing boundaries

// ---- [SECTION] encodings ----

void append_utf8(std::string& out, char32_t c) {
  if (c < 0x80) {
    out += char(c);
  } else if (c < 0x800) {
    out += char(0xC0 | (c >> 6));
    out += char(0x80 | (c & 0x3F));
  } else if (c < 0x10000) {
    out += char(0xE0 | (c >> 12));
    out += char(0x80 | ((c >> 6) & 0x3F));
    out += char(0x80 | (c & 0x3F));
  } else {
    out += char(0xF0 | (c >> 18));
    out += char(0x80 | ((c >> 12) & 0x3F));
    out += char(0x80 | ((c >> 6) & 0x3F));
    out += char(0x80 | (c & 0x3F));
  }
}

std::string utf16_to_utf8(std::string_view b, bool big_endian, const fs::path& path) {
  if (b.size() % 2 != 0) throw FileError(path, "truncated UTF-16 text (odd number of bytes)");
  std::string out;
  out.reserve(b.size() / 2);
  auto unit = [&](size_t i) -> char32_t {
    auto hi = static_cast<unsigned char>(b[big_endian ? i : i + 1]);
    auto lo = static_cast<unsigned char>(b[big_endian ? i + 1 : i]);
    return char32_t(hi) << 8 | char32_t(lo);
  };
  long line = 1;
  for (size_t i = 0; i < b.size(); i += 2) {
    char32_t c = unit(i);
    if (c >= 0xD800 && c <= 0xDBFF) {
      if (i + 3 >= b.size() || unit(i + 2) < 0xDC00 || unit(i + 2) > 0xDFFF)
        throw FileError(path, "line " + std::to_string(line) + ": invalid UTF-16 (unpaired surrogate)");
      c = 0x10000 + ((c - 0xD800) << 10) + (unit(i + 2) - 0xDC00);
      i += 2;
    } else if (c >= 0xDC00 && c <= 0xDFFF) {
      throw FileError(path, "line " + std::to_string(line) + ": invalid UTF-16 (unpaired surrogate)");
    }
    if (c == '\n') ++line;
    append_utf8(out, c);
  }
  return out;
}

bool valid_utf8(std::string_view s) {
  for (size_t i = 0; i < s.size();) {
    auto c = static_cast<unsigned char>(s[i]);
    size_t n = c < 0x80 ? 0 : (c >> 5) == 0x6 ? 1 : (c >> 4) == 0xE ? 2 : (c >> 3) == 0x1E ? 3 : 99;
    if (n == 99 || i + n >= s.size() + (n == 0)) return false;
    for (size_t k = 1; k <= n; ++k)
      if ((static_cast<unsigned char>(s[i + k]) >> 6) != 0x2) return false;
    i += n + 1;
  }
  return true;
}

// Bytes as Praat may have written them -> UTF-8 text.
std::string decode_text(std::string_view b, const fs::path& path) {
  auto u = [&](size_t i) { return static_cast<unsigned char>(b[i]); };
  if (b.size() >= 2 && u(0) == 0xFE && u(1) == 0xFF) return utf16_to_utf8(b.substr(2), true, path);
  if (b.size() >= 2 && u(0) == 0xFF && u(1) == 0xFE) return utf16_to_utf8(b.substr(2), false, path);
  if (b.size() >= 3 && u(0) == 0xEF && u(1) == 0xBB && u(2) == 0xBF) b.remove_prefix(3);
  // UTF-16 without a BOM: the ASCII header ("File type") has a zero byte in every pair.
  if (b.size() >= 4 && u(0) == 0 && u(1) != 0 && u(2) == 0) return utf16_to_utf8(b, true, path);
  if (b.size() >= 4 && u(0) != 0 && u(1) == 0 && u(3) == 0) return utf16_to_utf8(b, false, path);
  if (valid_utf8(b)) return std::string(b);
  std::string out;  // Latin-1: every byte is its own code point
  for (char c : b) append_utf8(out, static_cast<unsigned char>(c));
  return out;
}

// ---- [SECTION] Praat's text tokens ----

struct Token {
  enum Kind { Number, String, Flag, End } kind = End;
  std::string text;  // the string's contents, the flag's name, or the number as written
  double number = 0;
  long line = 0;
};

class Lexer {
 public:
  Lexer(std::string_view s, const fs::path& path) : s_(s), path_(path) {}

  Token next() {
    for (;;) {
      // The end is reported on the last line that has content, not after the final newline.
      if (i_ >= s_.size()) return Token{Token::End, {}, 0, content_line_};
      char c = s_[i_];
      if (c != '\n' && c != ' ' && c != '\t' && c != '\r') content_line_ = line_;
      if (c == '\n') {
        ++line_;
        ++i_;
      } else if (c == '"') {
        return string_token();
      } else if (c == '<') {
        size_t e = s_.find('>', i_);
        if (e == std::string_view::npos || s_.substr(i_, e - i_).find('\n') != std::string_view::npos)
          throw FileError(path_, "line " + std::to_string(line_) + ": unterminated <flag>");
        Token t{Token::Flag, std::string(s_.substr(i_ + 1, e - i_ - 1)), 0, line_};
        i_ = e + 1;
        return t;
      } else if (c == '!') {  // comment to the end of the line
        while (i_ < s_.size() && s_[i_] != '\n') ++i_;
      } else if (c == '[') {  // array index in the long format: item [3]:
        while (i_ < s_.size() && s_[i_] != ']' && s_[i_] != '\n') ++i_;
        if (i_ < s_.size() && s_[i_] == ']') ++i_;
      } else if (is_digit(c) || ((c == '-' || c == '+' || c == '.') && i_ + 1 < s_.size() &&
                                 (is_digit(s_[i_ + 1]) || s_[i_ + 1] == '.'))) {
        return number_token();
      } else if (is_alpha(c)) {  // a key such as xmin, intervals, File: skip it whole
        while (i_ < s_.size() && (is_alpha(s_[i_]) || is_digit(s_[i_]) || s_[i_] == '_')) ++i_;
      } else {
        ++i_;  // spaces, '=', ':', '?', and anything else between values
      }
    }
  }

 private:
  static bool is_digit(char c) { return c >= '0' && c <= '9'; }
  static bool is_alpha(char c) { return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z'); }

  Token string_token() {
    Token t{Token::String, {}, 0, line_};
    ++i_;
    for (;;) {
      if (i_ >= s_.size())
        throw FileError(path_, "line " + std::to_string(t.line) + ": truncated: a string is never closed");
      char c = s_[i_];
      if (c == '"') {
        if (i_ + 1 < s_.size() && s_[i_ + 1] == '"') {
          t.text += '"';
          i_ += 2;
          continue;
        }
        ++i_;
        return t;
      }
      if (c == '\n') ++line_;
      t.text += c;
      ++i_;
    }
  }

  Token number_token() {
    Token t{Token::Number, {}, 0, line_};
    size_t e = i_;
    while (e < s_.size() && !std::isspace(static_cast<unsigned char>(s_[e])) && s_[e] != '"' && s_[e] != '!')
      ++e;
    t.text = std::string(s_.substr(i_, e - i_));
    i_ = e;
    std::string_view v = t.text;
    if (!v.empty() && v.front() == '+') v.remove_prefix(1);
    auto [p, ec] = std::from_chars(v.data(), v.data() + v.size(), t.number);
    if (ec != std::errc() || p != v.data() + v.size() || !std::isfinite(t.number))
      throw FileError(path_, "line " + std::to_string(t.line) + ": '" + t.text + "' is not a number");
    return t;
  }

  std::string_view s_;
  const fs::path& path_;
  size_t i_ = 0;
  long line_ = 1;
  long content_line_ = 1;
};

std::string describe(const Token& t) {
  switch (t.kind) {
    case Token::Number:
      return "the number " + t.text;
    case Token::String:
      return "the string \"" + t.text + "\"";
    case Token::Flag:
      return "<" + t.text + ">";
    case Token::End:
      return "the end of the file";
  }
  return "?";
}

class Parser {
 public:
  Parser(std::string_view text, const fs::path& path) : lex_(text, path), path_(path) {}

  TextGrid parse() {
    Token ft = lex_.next();
    if (ft.kind != Token::String || (ft.text != "ooTextFile" && ft.text != "ooTextFile short")) {
      if (ft.kind == Token::String && ft.text.rfind("ooBinaryFile", 0) == 0)
        throw FileError(path_, "binary TextGrid is not supported: save it from Praat as a text file");
      throw FileError(path_, "line " + std::to_string(ft.line) +
                                 ": not a Praat text file (expected File type = \"ooTextFile\", found " +
                                 describe(ft) + ")");
    }
    Token oc = expect(Token::String, "the object class");
    if (oc.text != "TextGrid")
      throw FileError(path_, "line " + std::to_string(oc.line) + ": object class is \"" + oc.text +
                                 "\", expected \"TextGrid\"");
    TextGrid g;
    Token x0 = expect(Token::Number, "the TextGrid's xmin");
    Token x1 = expect(Token::Number, "the TextGrid's xmax");
    g.xmin = x0.number;
    g.xmax = x1.number;
    if (g.xmax < g.xmin)
      throw FileError(
          path_, "line " + std::to_string(x1.line) + ": TextGrid xmax " + x1.text + " < xmin " + x0.text);
    Token tiers = expect(Token::Flag, "<exists> or <absent>");
    if (tiers.text == "exists") {
      long n = count("the number of tiers");
      for (long k = 0; k < n; ++k) g.tiers.push_back(tier(k + 1, n, g));
    } else if (tiers.text != "absent") {
      throw FileError(path_, "line " + std::to_string(tiers.line) +
                                 ": expected <exists> or <absent>, found <" + tiers.text + ">");
    }
    Token extra = lex_.next();
    if (extra.kind != Token::End)
      throw FileError(path_, "line " + std::to_string(extra.line) + ": unexpected " + describe(extra) +
                                 " after the last tier (does a tier or item count say too few?)");
    return g;
  }

 private:
  Token expect(Token::Kind kind, const std::string& what) {
    Token t = lex_.next();
    if (t.kind == kind) return t;
    if (t.kind == Token::End)
      throw FileError(path_, "line " + std::to_string(t.line) + ": truncated: the file ends where " + what +
                                 " should be" + context_);
    throw FileError(path_, "line " + std::to_string(t.line) + ": expected " + what + ", found " +
                               describe(t) + context_ +
                               (t.kind == Token::Number || t.kind == Token::String
                                    ? " (does an item count disagree with the items?)"
                                    : ""));
  }

  long count(const std::string& what) {
    Token t = expect(Token::Number, what);
    if (t.number < 0 || t.number != std::floor(t.number) || t.number > double(kMaxItems))
      throw FileError(path_, "line " + std::to_string(t.line) + ": " + what + " is " + t.text +
                                 ", not a whole number from 0 to " + std::to_string(kMaxItems));
    return long(t.number);
  }

  Tier tier(long k, long n, const TextGrid& g) {
    context_ = " (in tier " + std::to_string(k) + " of " + std::to_string(n) + ")";
    Tier t;
    Token cls = expect(Token::String, "a tier class (\"IntervalTier\" or \"TextTier\")");
    if (cls.text == "TextTier" || cls.text == "PointTier")
      t.is_point = true;
    else if (cls.text != "IntervalTier")
      throw FileError(path_, "line " + std::to_string(cls.line) + ": unknown tier class \"" + cls.text +
                                 "\" (expected \"IntervalTier\" or \"TextTier\")" + context_);
    t.name = expect(Token::String, "the tier's name").text;
    context_ = " (in tier " + std::to_string(k) + " \"" + t.name + "\")";
    Token x0 = expect(Token::Number, "the tier's xmin");
    Token x1 = expect(Token::Number, "the tier's xmax");
    if (x1.number < x0.number)
      throw FileError(path_, "line " + std::to_string(x1.line) + ": tier xmax " + x1.text + " < xmin " +
                                 x0.text + context_);
    (void)g;
    long m = count(t.is_point ? "the number of points" : "the number of intervals");
    t.items.reserve(size_t(std::min<long>(m, 100000)));
    for (long i = 0; i < m; ++i) {
      const std::string item = (t.is_point ? " point " : " interval ") + std::to_string(i + 1);
      Interval iv;
      if (t.is_point) {
        Token p = expect(Token::Number, "the time of" + item);
        iv.start_s = iv.end_s = p.number;
        iv.label = expect(Token::String, "the mark of" + item).text;
        if (!t.items.empty() && p.number < t.items.back().start_s - kTimeEps)
          throw FileError(path_, "line " + std::to_string(p.line) + ":" + item + " at " + p.text +
                                     " s comes before the previous point" + context_);
        check_inside(p, p, x0, x1, item);
      } else {
        Token a = expect(Token::Number, "the xmin of" + item);
        Token b = expect(Token::Number, "the xmax of" + item);
        iv.start_s = a.number;
        iv.end_s = b.number;
        iv.label = expect(Token::String, "the text of" + item).text;
        if (b.number < a.number)
          throw FileError(path_, "line " + std::to_string(b.line) + ":" + item + " ends (" + b.text +
                                     ") before it starts (" + a.text + ")" + context_);
        if (!t.items.empty() && a.number < t.items.back().end_s - kTimeEps)
          throw FileError(path_, "line " + std::to_string(a.line) + ":" + item + " starts at " + a.text +
                                     ", before the previous interval ends (" +
                                     format_number(t.items.back().end_s) + "): intervals overlap" + context_);
        check_inside(a, b, x0, x1, item);
      }
      t.items.push_back(std::move(iv));
    }
    context_.clear();
    return t;
  }

  void check_inside(const Token& a, const Token& b, const Token& x0, const Token& x1,
                    const std::string& item) {
    if (a.number < x0.number - 1e-6 || b.number > x1.number + 1e-6)
      throw FileError(path_, "line " + std::to_string(a.line) + ":" + item + " (" + a.text +
                                 (a.line == b.line && &a == &b ? "" : " .. " + b.text) +
                                 ") lies outside the tier (" + x0.text + " .. " + x1.text + ")" + context_);
  }

  Lexer lex_;
  const fs::path& path_;
  std::string context_;
};

// ---- [SECTION] writing ----

std::string praat_quoted(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

std::string lower(std::string s) {
  for (char& c : s)
    if (c >= 'A' && c <= 'Z') c = char(c - 'A' + 'a');
  return s;
}

std::string tier_list(const TextGrid& g) {
  if (g.tiers.empty()) return "the file has no tiers";
  std::string s = "tiers present: ";
  for (size_t i = 0; i < g.tiers.size(); ++i)
    s += (i ? ", " : "") + praat_quoted(g.tiers[i].name) +
         (g.tiers[i].is_point ? " (point tier)" : " (interval tier)");
  return s;
}

}  // namespace

TextGrid parse_textgrid(std::string_view bytes, const fs::path& path) {
  if (bytes.empty()) throw FileError(path, "empty file (not a TextGrid)");
  const std::string text = decode_text(bytes, path);
  return Parser(text, path).parse();
}

TextGrid read_textgrid(const fs::path& path) {
  return parse_textgrid(read_file_bytes(path, std::size_t(256) << 20), path);
}

std::string textgrid_text(const TextGrid& g) {
  double xmin = g.xmin, xmax = g.xmax;
  for (const auto& t : g.tiers)
    for (const auto& iv : t.items) {
      xmin = std::min(xmin, iv.start_s);
      xmax = std::max(xmax, iv.end_s);
    }
  std::string o;
  o += "File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n\n";
  o += "xmin = " + format_number(xmin) + " \nxmax = " + format_number(xmax) + " \n";
  if (g.tiers.empty()) return o + "tiers? <absent> \n";
  o += "tiers? <exists> \nsize = " + std::to_string(g.tiers.size()) + " \nitem []: \n";
  for (size_t k = 0; k < g.tiers.size(); ++k) {
    const Tier& t = g.tiers[k];
    o += "    item [" + std::to_string(k + 1) + "]:\n";
    o += std::string("        class = ") + (t.is_point ? "\"TextTier\"" : "\"IntervalTier\"") + " \n";
    o += "        name = " + praat_quoted(t.name) + " \n";
    o += "        xmin = " + format_number(xmin) + " \n        xmax = " + format_number(xmax) + " \n";
    if (t.is_point) {
      o += "        points: size = " + std::to_string(t.items.size()) + " \n";
      for (size_t i = 0; i < t.items.size(); ++i) {
        o += "        points [" + std::to_string(i + 1) + "]:\n";
        o += "            number = " + format_number(t.items[i].start_s) + " \n";
        o += "            mark = " + praat_quoted(t.items[i].label) + " \n";
      }
      continue;
    }
    // Praat's interval tiers cover [xmin, xmax] without gaps: fill them with empty intervals.
    std::vector<Interval> full;
    double at = xmin;
    for (const auto& iv : t.items) {
      if (iv.start_s > at + kTimeEps) full.push_back({at, iv.start_s, ""});
      full.push_back(iv);
      at = iv.end_s;
    }
    if (xmax > at + kTimeEps) full.push_back({at, xmax, ""});
    o += "        intervals: size = " + std::to_string(full.size()) + " \n";
    for (size_t i = 0; i < full.size(); ++i) {
      o += "        intervals [" + std::to_string(i + 1) + "]:\n";
      o += "            xmin = " + format_number(full[i].start_s) + " \n";
      o += "            xmax = " + format_number(full[i].end_s) + " \n";
      o += "            text = " + praat_quoted(full[i].label) + " \n";
    }
  }
  return o;
}

void write_textgrid(const TextGrid& g, const fs::path& path) {
  for (const auto& t : g.tiers)
    for (size_t i = 0; i < t.items.size(); ++i) {
      const auto& iv = t.items[i];
      if (!std::isfinite(iv.start_s) || !std::isfinite(iv.end_s) || iv.end_s < iv.start_s ||
          (i > 0 && iv.start_s < t.items[i - 1].end_s - kTimeEps))
        throw FileError(path, "cannot save: tier \"" + t.name + "\" item " + std::to_string(i + 1) + " (" +
                                  format_number(iv.start_s) + " .. " + format_number(iv.end_s) +
                                  ") is not finite, reversed, or overlaps the previous one");
    }
  write_file_atomic(path, textgrid_text(g));
}

const Tier& find_tier(const TextGrid& g, const std::string& name, const fs::path& path) {
  for (const auto& t : g.tiers)
    if (t.name == name) return t;
  auto unique = [&](auto pred) -> const Tier* {
    const Tier* hit = nullptr;
    for (const auto& t : g.tiers)
      if (pred(t)) {
        if (hit) return nullptr;
        hit = &t;
      }
    return hit;
  };
  const std::string want = lower(name);
  if (const Tier* t = unique([&](const Tier& x) { return lower(x.name) == want; })) return *t;
  const std::string suffix = " - " + want;
  if (const Tier* t = unique([&](const Tier& x) {
        std::string l = lower(x.name);
        return l.size() > suffix.size() && l.compare(l.size() - suffix.size(), suffix.size(), suffix) == 0;
      }))
    return *t;
  throw FileError(path, "no tier named " + praat_quoted(name) + "; " + tier_list(g));
}

Tier read_words_csv(const fs::path& path) { return parse_words_csv(read_file_bytes(path), path); }

Tier parse_words_csv(std::string_view bytes, const fs::path& path) {
  const std::string text(bytes);
  const detail::CsvTable t = detail::parse_csv(path, text);
  const int cs = t.column("start_s"), ce = t.column("end_s"), cw = t.column("word");
  if (cs < 0 || ce < 0 || cw < 0)
    throw FileError(path, "line 1: a words CSV needs the columns start_s,end_s,word");
  Tier tier;
  tier.name = "words";
  for (size_t r = 0; r < t.rows.size(); ++r) {
    const long line = t.lines[r];
    Interval iv;
    iv.start_s = detail::parse_number(path, line, "start_s", t.rows[r][size_t(cs)]);
    iv.end_s = detail::parse_number(path, line, "end_s", t.rows[r][size_t(ce)]);
    iv.label = t.rows[r][size_t(cw)];
    if (!std::isfinite(iv.start_s) || !std::isfinite(iv.end_s))
      throw FileError(path, "line " + std::to_string(line) + ": times must be finite");
    if (iv.end_s < iv.start_s)
      throw FileError(path, "line " + std::to_string(line) + ": end_s " + format_number(iv.end_s) +
                                " is before start_s " + format_number(iv.start_s));
    if (!tier.items.empty() && iv.start_s < tier.items.back().end_s - kTimeEps)
      throw FileError(path, "line " + std::to_string(line) + ": word starts at " + format_number(iv.start_s) +
                                ", before the previous word ends (" + format_number(tier.items.back().end_s) +
                                "): words must be in time order without overlap");
    tier.items.push_back(std::move(iv));
  }
  return tier;
}

std::string words_csv_text(const Tier& t) {
  std::string o = "start_s,end_s,word\n";
  for (const auto& iv : t.items) {
    o += format_number(iv.start_s);
    o += ',';
    o += format_number(iv.end_s);
    o += ',';
    o += csv_field(iv.label);
    o += '\n';
  }
  return o;
}

void write_words_csv(const Tier& t, const fs::path& path) { write_file_atomic(path, words_csv_text(t)); }

Tier read_words(const fs::path& path, const std::string& tier) {
  if (lower(path.extension().string()) == ".csv") return read_words_csv(path);
  TextGrid g = is_eaf_path(path) ? read_eaf(path) : read_textgrid(path);
  return find_tier(g, tier, path);
}

}  // namespace upperface
