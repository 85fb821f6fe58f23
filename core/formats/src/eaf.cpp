// ELAN .eaf reading and writing over pugixml (Debian's libpugixml-dev).
#include "upperface/formats/eaf.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <ctime>
#include <map>
#include <pugixml.hpp>
#include <set>
#include <sstream>
#include <unordered_map>

#include "csv_util.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"

namespace upperface {

namespace fs = std::filesystem;

namespace {

constexpr const char* kDefaultType = "default-lt";
constexpr std::size_t kMaxEafBytes = std::size_t(256) << 20;

// 1-based line of a byte offset (for messages that point into the file).
long line_of(std::string_view bytes, std::ptrdiff_t offset) {
  if (offset < 0) return 0;
  const auto end = bytes.begin() + std::min<std::ptrdiff_t>(offset, std::ptrdiff_t(bytes.size()));
  return 1 + long(std::count(bytes.begin(), end, '\n'));
}

std::string at_line(std::string_view bytes, const pugi::xml_node& n) {
  const long l = line_of(bytes, n.offset_debug());
  return l > 0 ? "line " + std::to_string(l) + ": " : "";
}

pugi::xml_document parse_xml(std::string_view bytes, const fs::path& path) {
  if (bytes.empty()) throw FileError(path, "empty file (not an ELAN .eaf document)");
  pugi::xml_document doc;
  const pugi::xml_parse_result r =
      doc.load_buffer(bytes.data(), bytes.size(), pugi::parse_default, pugi::encoding_auto);
  if (!r)
    throw FileError(path, "line " + std::to_string(line_of(bytes, r.offset)) + ": not well-formed XML (" +
                              r.description() + ")");
  if (std::string_view(doc.document_element().name()) != "ANNOTATION_DOCUMENT")
    throw FileError(path, "the root element is <" + std::string(doc.document_element().name()) +
                              ">, not <ANNOTATION_DOCUMENT> (not an ELAN .eaf file)");
  return doc;
}

// TIME_SLOT_ID -> milliseconds.
std::unordered_map<std::string, long long> time_slots(const pugi::xml_node& root, std::string_view bytes,
                                                      const fs::path& path) {
  std::unordered_map<std::string, long long> slots;
  for (pugi::xml_node ts : root.child("TIME_ORDER").children("TIME_SLOT")) {
    const std::string id = ts.attribute("TIME_SLOT_ID").value();
    if (id.empty()) throw FileError(path, at_line(bytes, ts) + "a TIME_SLOT has no TIME_SLOT_ID");
    pugi::xml_attribute v = ts.attribute("TIME_VALUE");
    if (!v)
      throw FileError(path, at_line(bytes, ts) + "time slot " + id +
                                " has no TIME_VALUE (unaligned time slots are not supported: align "
                                "the annotations in ELAN, or export the tiers as a TextGrid)");
    const std::string text = v.value();
    long long ms = 0;
    const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), ms);
    if (ec != std::errc() || end != text.data() + text.size() || ms < 0)
      throw FileError(path, at_line(bytes, ts) + "time slot " + id + " has TIME_VALUE \"" + text +
                                "\", not a whole number of milliseconds >= 0");
    if (!slots.emplace(id, ms).second)
      throw FileError(path, at_line(bytes, ts) + "time slot " + id + " is defined twice");
  }
  return slots;
}

// "a12", "ts7": ELAN's annotation and time-slot ids (appended, not `"a" + s`: GCC 12 warns
// -Wrestrict on the inlined literal + string).
std::string make_id(const char* prefix, long long n) {
  std::string s = prefix;
  s += std::to_string(n);
  return s;
}

std::string ms_text(long long ms) { return detail::format_number(double(ms) / 1000.0) + " s"; }

long long to_ms(double s) { return std::llround(s * 1000.0); }

std::string file_url(const fs::path& p) {
  const std::string s = fs::absolute(p).lexically_normal().string();
  std::string out = "file://";
  for (unsigned char c : s) {
    if (std::isalnum(c) || c == '/' || c == '-' || c == '_' || c == '.' || c == '~') {
      out += char(c);
    } else {
      static const char* hex = "0123456789ABCDEF";
      out += '%';
      out += hex[c >> 4];
      out += hex[c & 15];
    }
  }
  return out;
}

std::string now_eaf_date() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S+00:00", &tm);
  return buf;
}

// The annotations of one interval tier as whole milliseconds, labelled intervals only; throws on
// overlap or an interval of less than 1 ms.
std::vector<std::pair<std::pair<long long, long long>, std::string>> eaf_items(const Tier& t) {
  if (t.is_point)
    throw Error("tier \"" + t.name + "\" is a point tier; ELAN has no point tiers (write it as a TextGrid)");
  std::vector<std::pair<std::pair<long long, long long>, std::string>> out;
  for (const Interval& iv : t.items) {
    if (iv.label.empty()) continue;
    const long long a = to_ms(iv.start_s), b = to_ms(iv.end_s);
    if (b <= a)
      throw Error("tier \"" + t.name + "\": interval \"" + iv.label + "\" at " + ms_text(a) +
                  " is shorter than 1 ms, ELAN's resolution");
    if (!out.empty() && a < out.back().first.second)
      throw Error("tier \"" + t.name + "\": interval \"" + iv.label + "\" starts at " + ms_text(a) +
                  ", before the previous one ends (" + ms_text(out.back().first.second) + ")");
    out.push_back({{a, b}, iv.label});
  }
  return out;
}

void add_constraints(pugi::xml_node root) {
  static const std::pair<const char*, const char*> kConstraints[] = {
      {"Time_Subdivision",
       "Time subdivision of parent annotation's time interval, no time gaps allowed within this interval"},
      {"Symbolic_Subdivision",
       "Symbolic subdivision of a parent annotation. Annotations refering to the "
       "same parent are ordered"},
      {"Symbolic_Association", "1-1 association with a parent annotation"},
      {"Included_In",
       "Time alignable annotations within the parent annotation's time interval, gaps are "
       "allowed"}};
  for (const auto& [stereotype, description] : kConstraints) {
    pugi::xml_node c = root.append_child("CONSTRAINT");
    c.append_attribute("DESCRIPTION") = description;
    c.append_attribute("STEREOTYPE") = stereotype;
  }
}

void add_default_type(pugi::xml_node root, pugi::xml_node before) {
  pugi::xml_node lt =
      before ? root.insert_child_before("LINGUISTIC_TYPE", before) : root.append_child("LINGUISTIC_TYPE");
  lt.append_attribute("GRAPHIC_REFERENCES") = "false";
  lt.append_attribute("LINGUISTIC_TYPE_ID") = kDefaultType;
  lt.append_attribute("TIME_ALIGNABLE") = "true";
}

std::string xml_text(const pugi::xml_document& doc) {
  std::ostringstream os;
  doc.save(os, "    ", pugi::format_default, pugi::encoding_utf8);
  return os.str();
}

}  // namespace

bool is_eaf_path(const fs::path& path) {
  std::string e = path.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return e == ".eaf";
}

TextGrid parse_eaf(std::string_view bytes, const fs::path& path) {
  const pugi::xml_document doc = parse_xml(bytes, path);
  const pugi::xml_node root = doc.document_element();
  const std::string units = root.child("HEADER").attribute("TIME_UNITS").as_string("milliseconds");
  if (units != "milliseconds")
    throw FileError(path, "HEADER TIME_UNITS is \"" + units + "\"; only milliseconds are supported");
  const auto slots = time_slots(root, bytes, path);

  TextGrid g;
  std::set<std::string> names;
  for (pugi::xml_node tier : root.children("TIER")) {
    const std::string name = tier.attribute("TIER_ID").value();
    if (name.empty()) throw FileError(path, at_line(bytes, tier) + "a TIER has no TIER_ID");
    if (!names.insert(name).second)
      throw FileError(path, at_line(bytes, tier) + "two tiers are called \"" + name + "\"");
    Tier t{name, false, {}};
    bool symbolic = false;
    for (pugi::xml_node ann : tier.children("ANNOTATION")) {
      pugi::xml_node al = ann.child("ALIGNABLE_ANNOTATION");
      if (!al) {
        symbolic = symbolic || bool(ann.child("REF_ANNOTATION"));
        continue;
      }
      const std::string id = al.attribute("ANNOTATION_ID").value();
      const std::string what = "tier \"" + name + "\", annotation " + (id.empty() ? "(no id)" : id);
      long long ms[2] = {0, 0};
      const char* refs[2] = {"TIME_SLOT_REF1", "TIME_SLOT_REF2"};
      for (int k = 0; k < 2; ++k) {
        const std::string ref = al.attribute(refs[k]).value();
        const auto it = slots.find(ref);
        if (it == slots.end())
          throw FileError(path, at_line(bytes, al) + what + ": " + refs[k] + " \"" + ref +
                                    "\" is not a time slot of the TIME_ORDER");
        ms[k] = it->second;
      }
      if (ms[1] < ms[0])
        throw FileError(path, at_line(bytes, al) + what + " ends (" + ms_text(ms[1]) +
                                  ") before it starts (" + ms_text(ms[0]) + ")");
      t.items.push_back(
          {double(ms[0]) / 1000.0, double(ms[1]) / 1000.0, al.child("ANNOTATION_VALUE").text().as_string()});
    }
    if (symbolic && t.items.empty()) continue;  // a tier without times of its own
    std::stable_sort(t.items.begin(), t.items.end(),
                     [](const Interval& a, const Interval& b) { return a.start_s < b.start_s; });
    for (size_t i = 1; i < t.items.size(); ++i)
      if (t.items[i].start_s < t.items[i - 1].end_s)
        throw FileError(path, "tier \"" + name + "\": annotation \"" + t.items[i].label + "\" (" +
                                  ms_text(to_ms(t.items[i].start_s)) + " .. " +
                                  ms_text(to_ms(t.items[i].end_s)) + ") overlaps \"" + t.items[i - 1].label +
                                  "\" (" + ms_text(to_ms(t.items[i - 1].start_s)) + " .. " +
                                  ms_text(to_ms(t.items[i - 1].end_s)) + ")");
    for (const Interval& iv : t.items) g.xmax = std::max(g.xmax, iv.end_s);
    g.tiers.push_back(std::move(t));
  }
  for (const auto& [id, ms] : slots) g.xmax = std::max(g.xmax, double(ms) / 1000.0);
  return g;
}

TextGrid read_eaf(const fs::path& path) { return parse_eaf(read_file_bytes(path, kMaxEafBytes), path); }

std::string eaf_text(const TextGrid& g, const EafWriteOptions& opt, const fs::path& dir) {
  pugi::xml_document doc;
  pugi::xml_node decl = doc.append_child(pugi::node_declaration);
  decl.append_attribute("version") = "1.0";
  decl.append_attribute("encoding") = "UTF-8";
  pugi::xml_node root = doc.append_child("ANNOTATION_DOCUMENT");
  root.append_attribute("AUTHOR") = opt.author.c_str();
  root.append_attribute("DATE") = now_eaf_date().c_str();
  root.append_attribute("FORMAT") = "3.0";
  root.append_attribute("VERSION") = "3.0";
  root.append_attribute("xmlns:xsi") = "http://www.w3.org/2001/XMLSchema-instance";
  root.append_attribute("xsi:noNamespaceSchemaLocation") = "http://www.mpi.nl/tools/elan/EAFv3.0.xsd";
  pugi::xml_node header = root.append_child("HEADER");
  header.append_attribute("MEDIA_FILE") = "";
  header.append_attribute("TIME_UNITS") = "milliseconds";
  if (!opt.media.empty()) {
    pugi::xml_node md = header.append_child("MEDIA_DESCRIPTOR");
    md.append_attribute("MEDIA_URL") = file_url(opt.media).c_str();
    std::string ext = opt.media.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char c) { return char(std::tolower(c)); });
    const char* mime = ext == ".wav" ? "audio/x-wav" : ext == ".mp4" ? "video/mp4" : "unknown";
    md.append_attribute("MIME_TYPE") = mime;
    if (!dir.empty())
      md.append_attribute("RELATIVE_MEDIA_URL") =
          ("./" + fs::absolute(opt.media).lexically_normal().lexically_relative(dir).string()).c_str();
  }
  std::vector<std::vector<std::pair<std::pair<long long, long long>, std::string>>> items;
  long long n_ann = 0;
  for (const Tier& t : g.tiers) {
    items.push_back(eaf_items(t));
    n_ann += static_cast<long long>(items.back().size());
  }
  pugi::xml_node last = header.append_child("PROPERTY");
  last.append_attribute("NAME") = "lastUsedAnnotationId";
  last.text() = std::to_string(n_ann).c_str();

  pugi::xml_node order = root.append_child("TIME_ORDER");
  long long slot = 0, ann = 0;
  std::vector<pugi::xml_node> tiers;
  for (size_t k = 0; k < g.tiers.size(); ++k) {
    for (const auto& [span, label] : items[k]) {
      for (long long ms : {span.first, span.second}) {
        pugi::xml_node ts = order.append_child("TIME_SLOT");
        ts.append_attribute("TIME_SLOT_ID") = make_id("ts", ++slot).c_str();
        ts.append_attribute("TIME_VALUE") = std::to_string(ms).c_str();
      }
      (void)label;
    }
  }
  slot = 0;
  for (size_t k = 0; k < g.tiers.size(); ++k) {
    pugi::xml_node tier = root.append_child("TIER");
    tier.append_attribute("LINGUISTIC_TYPE_REF") = kDefaultType;
    tier.append_attribute("TIER_ID") = g.tiers[k].name.c_str();
    for (const auto& [span, label] : items[k]) {
      pugi::xml_node al = tier.append_child("ANNOTATION").append_child("ALIGNABLE_ANNOTATION");
      al.append_attribute("ANNOTATION_ID") = make_id("a", ++ann).c_str();
      al.append_attribute("TIME_SLOT_REF1") = make_id("ts", ++slot).c_str();
      al.append_attribute("TIME_SLOT_REF2") = make_id("ts", ++slot).c_str();
      al.append_child("ANNOTATION_VALUE").text() = label.c_str();
    }
  }
  add_default_type(root, pugi::xml_node());
  add_constraints(root);
  return xml_text(doc);
}

void write_eaf(const TextGrid& g, const fs::path& path, const EafWriteOptions& opt) {
  std::string text;
  try {
    text = eaf_text(g, opt, fs::absolute(path).parent_path());
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(path, e.what());
  }
  write_file_atomic(path, text);
}

void update_eaf_tier(const fs::path& path, const Tier& tier) {
  const std::string bytes = read_file_bytes(path, kMaxEafBytes);
  parse_eaf(bytes, path);  // the same checks as reading
  pugi::xml_document doc = parse_xml(bytes, path);
  pugi::xml_node root = doc.document_element();
  std::vector<std::pair<std::pair<long long, long long>, std::string>> items;
  try {
    items = eaf_items(tier);
  } catch (const Error& e) {
    throw FileError(path, e.what());
  }
  for (pugi::xml_node t : root.children("TIER"))
    if (tier.name == t.attribute("PARENT_REF").value())
      throw FileError(path, "tier \"" + tier.name + "\" has the dependent tier \"" +
                                std::string(t.attribute("TIER_ID").value()) +
                                "\"; replacing its annotations would orphan that tier's (save the "
                                "words to a TextGrid or a tier without dependents)");

  pugi::xml_node target;
  for (pugi::xml_node t : root.children("TIER"))
    if (tier.name == t.attribute("TIER_ID").value()) target = t;
  if (!target) {
    pugi::xml_node after;
    for (pugi::xml_node t : root.children("TIER")) after = t;
    target = after ? root.insert_child_after("TIER", after)
                   : root.insert_child_after("TIER", root.child("TIME_ORDER"));
    target.append_attribute("LINGUISTIC_TYPE_REF") = kDefaultType;
    target.append_attribute("TIER_ID") = tier.name.c_str();
    bool has_type = false;
    for (pugi::xml_node lt : root.children("LINGUISTIC_TYPE"))
      has_type = has_type || std::string_view(lt.attribute("LINGUISTIC_TYPE_ID").value()) == kDefaultType;
    if (!has_type)
      add_default_type(root,
                       root.child("LINGUISTIC_TYPE") ? root.child("LINGUISTIC_TYPE") : target.next_sibling());
  }
  while (pugi::xml_node a = target.child("ANNOTATION")) target.remove_child(a);

  // Fresh ids above every id in use: annotation ids "aN", time slots "tsN".
  auto max_suffix = [&](const char* xpath, const char* attr, const char* prefix) {
    long long m = 0;
    const size_t n = std::char_traits<char>::length(prefix);
    for (const pugi::xpath_node& x : root.select_nodes(xpath)) {
      const std::string v = x.node().attribute(attr).value();
      long long k = 0;
      if (v.compare(0, n, prefix) == 0 &&
          std::from_chars(v.data() + n, v.data() + v.size(), k).ptr == v.data() + v.size())
        m = std::max(m, k);
    }
    return m;
  };
  long long ann = max_suffix("//ALIGNABLE_ANNOTATION|//REF_ANNOTATION", "ANNOTATION_ID", "a");
  long long slot = max_suffix("TIME_ORDER/TIME_SLOT", "TIME_SLOT_ID", "ts");
  pugi::xml_node header = root.child("HEADER");
  for (pugi::xml_node p : header.children("PROPERTY"))
    if (std::string_view(p.attribute("NAME").value()) == "lastUsedAnnotationId")
      ann = std::max(ann, p.text().as_llong());  // ELAN numbers new annotations from it
  pugi::xml_node order = root.child("TIME_ORDER");
  if (!order) order = root.insert_child_after("TIME_ORDER", root.child("HEADER"));
  for (const auto& [span, label] : items) {
    std::string ids[2];
    for (int k = 0; k < 2; ++k) {
      ids[k] = make_id("ts", ++slot);
      pugi::xml_node ts = order.append_child("TIME_SLOT");
      ts.append_attribute("TIME_SLOT_ID") = ids[k].c_str();
      ts.append_attribute("TIME_VALUE") = std::to_string(k == 0 ? span.first : span.second).c_str();
    }
    pugi::xml_node al = target.append_child("ANNOTATION").append_child("ALIGNABLE_ANNOTATION");
    al.append_attribute("ANNOTATION_ID") = make_id("a", ++ann).c_str();
    al.append_attribute("TIME_SLOT_REF1") = ids[0].c_str();
    al.append_attribute("TIME_SLOT_REF2") = ids[1].c_str();
    al.append_child("ANNOTATION_VALUE").text() = label.c_str();
  }
  // Drop the time slots nothing refers to any more; keep the TIME_ORDER sorted by time.
  std::set<std::string> used;
  for (const pugi::xpath_node& x : root.select_nodes("//ALIGNABLE_ANNOTATION")) {
    used.insert(x.node().attribute("TIME_SLOT_REF1").value());
    used.insert(x.node().attribute("TIME_SLOT_REF2").value());
  }
  std::vector<std::pair<long long, std::string>> kept;
  for (pugi::xml_node ts = order.child("TIME_SLOT"); ts;) {
    pugi::xml_node next = ts.next_sibling("TIME_SLOT");
    const std::string id = ts.attribute("TIME_SLOT_ID").value();
    if (used.count(id)) kept.push_back({ts.attribute("TIME_VALUE").as_llong(), id});
    order.remove_child(ts);
    ts = next;
  }
  std::stable_sort(kept.begin(), kept.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  for (const auto& [ms, id] : kept) {
    pugi::xml_node ts = order.append_child("TIME_SLOT");
    ts.append_attribute("TIME_SLOT_ID") = id.c_str();
    ts.append_attribute("TIME_VALUE") = std::to_string(ms).c_str();
  }
  for (pugi::xml_node p : header.children("PROPERTY"))
    if (std::string_view(p.attribute("NAME").value()) == "lastUsedAnnotationId")
      p.text() = std::to_string(ann).c_str();
  write_file_atomic(path, xml_text(doc));
}

TextGrid read_tiers(const fs::path& path) { return is_eaf_path(path) ? read_eaf(path) : read_textgrid(path); }

void write_tiers(const TextGrid& g, const fs::path& path) {
  if (is_eaf_path(path))
    write_eaf(g, path);
  else
    write_textgrid(g, path);
}

}  // namespace upperface
