// The scripted-run interpreter: one command at a time, each over as many UI frames as it needs.
#include "script.hpp"

#include <GL/gl.h>
#include <GLFW/glfw3.h>
#include <stb_image_write.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <thread>
#include <tuple>

#include "upperface/base/error.hpp"

namespace upperface::viewer {

namespace {

constexpr int kDragFrames = 8;
constexpr double kScriptDt = 1.0 / 30.0;  // manual clock step per frame while playing

const std::map<std::string, int>& key_names() {
  static const std::map<std::string, int> m = {{"space", GLFW_KEY_SPACE},
                                               {"tab", GLFW_KEY_TAB},
                                               {"left", GLFW_KEY_LEFT},
                                               {"right", GLFW_KEY_RIGHT},
                                               {"up", GLFW_KEY_UP},
                                               {"down", GLFW_KEY_DOWN},
                                               {"home", GLFW_KEY_HOME},
                                               {"end", GLFW_KEY_END},
                                               {"enter", GLFW_KEY_ENTER},
                                               {"escape", GLFW_KEY_ESCAPE},
                                               {"delete", GLFW_KEY_DELETE},
                                               {"f2", GLFW_KEY_F2},
                                               {"[", GLFW_KEY_LEFT_BRACKET},
                                               {"]", GLFW_KEY_RIGHT_BRACKET},
                                               {"=", GLFW_KEY_EQUAL},
                                               {"-", GLFW_KEY_MINUS},
                                               {"backspace", GLFW_KEY_BACKSPACE}};
  return m;
}

struct KeySpec {
  int key = -1;
  bool ctrl = false, shift = false;
};

std::optional<KeySpec> parse_key(const std::string& spec) {
  KeySpec k;
  std::stringstream ss(spec);
  std::string part;
  std::vector<std::string> parts;
  while (std::getline(ss, part, '+')) parts.push_back(part);
  if (parts.empty()) return std::nullopt;
  for (size_t i = 0; i + 1 < parts.size(); ++i) {
    if (parts[i] == "ctrl")
      k.ctrl = true;
    else if (parts[i] == "shift")
      k.shift = true;
    else
      return std::nullopt;
  }
  const std::string& last = parts.back();
  if (auto it = key_names().find(last); it != key_names().end())
    k.key = it->second;
  else if (last.size() == 1 && std::isalpha((unsigned char)last[0]))
    k.key = GLFW_KEY_A + (std::tolower((unsigned char)last[0]) - 'a');
  else if (last.size() == 1 && std::isdigit((unsigned char)last[0]))
    k.key = GLFW_KEY_0 + (last[0] - '0');
  else
    return std::nullopt;
  return k;
}

double num(const std::string& s, int line) {
  try {
    size_t n = 0;
    const double v = std::stod(s, &n);
    if (n != s.size()) throw std::invalid_argument(s);
    return v;
  } catch (const std::exception&) {
    throw UsageError("script line " + std::to_string(line) + ": '" + s + "' is not a number");
  }
}

std::string join(const std::vector<std::string>& w, size_t from) {
  std::string s;
  for (size_t i = from; i < w.size(); ++i) s += (i > from ? " " : "") + w[i];
  return s;
}

}  // namespace

// What an op sees of the script during one UI frame: the command's words, the viewer, this
// frame's input, and the script's state that spans frames.
struct Script::Frame {
  Script& s;
  Viewer& v;
  ImGuiIO& io;
  const std::vector<std::string>& w;
  int line;

  double num(size_t i) const { return viewer::num(w[i], line); }
  int& sub() { return s.sub_; }
  std::filesystem::path& last_opened() { return s.last_opened_; }
  void quit() { s.pc_ = s.cmds_.size(); }
  void screenshot(const std::string& name, const std::string& panel) {
    s.pending_shot_ = name;
    s.pending_panel_ = panel;
  }
  void fail(const std::string& what) { s.fail(what); }
  void next() { s.next(); }
  bool need_session() {
    if (v.has_session()) return true;
    fail("no session is open");
    return false;
  }
  void press(const KeySpec& k) {
    io.KeysDown[k.key] = true;
    io.KeyCtrl = k.ctrl;
    io.KeyShift = k.shift;
  }
  ImVec2 tier_point(const std::string& tier, double t) const { return s.tier_point(v, tier, t); }
  // A mouse gesture, one step per frame: up at `from`, down, `moves` frames of motion, release at
  // `to`, settle (then the command is over).
  void gesture(ImVec2 from, ImVec2 to, int moves) {
    const int k = s.sub_;
    if (k == 0) {
      s.mouse_ = from;
      s.mouse_down_ = false;
    } else if (k == 1) {
      s.mouse_down_ = true;
    } else if (k < 2 + moves) {
      const float u = float(k - 1) / float(moves);
      s.mouse_ = {from.x + u * (to.x - from.x), from.y + u * (to.y - from.y)};
    } else if (k == 2 + moves) {
      s.mouse_ = to;
      s.mouse_down_ = false;
    } else {
      return next();
    }
    io.MousePos = s.mouse_;
    io.MouseDown[0] = s.mouse_down_;
    ++s.sub_;
  }
  // A drag over kDragFrames frames.
  void drag(ImVec2 from, ImVec2 to) { gesture(from, to, kDragFrames); }
  // A click: down and up at one place.
  void click(ImVec2 at) { gesture(at, at, 0); }
  // The drag of the command's first frame, from and to computed then (the view may move after).
  void drag_once(const std::function<std::pair<ImVec2, ImVec2>()>& ends) {
    if (s.sub_ == 0) std::tie(s.from_, s.to_) = ends();
    drag(s.from_, s.to_);
  }
  // Waits for background work (a prediction, an export): sleeps, since the worker (or the child)
  // needs the CPU more than the UI does; fails after 10 minutes.
  void wait_for(bool busy, const std::string& what) {
    if (!busy) return next();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    if (++s.sub_ > 50 * 600) fail(what + " did not finish in 10 minutes");
  }
  // Item `w[i]` of tier `w[tier_word]` in the document, or nullptr after failing.
  const Interval* item(size_t tier_word, size_t i) {
    const auto tier = edit::tier_from_name(w[tier_word]);
    if (!tier) {
      fail("unknown tier '" + w[tier_word] + "'");
      return nullptr;
    }
    const long k = long(num(i));
    const auto& items = v.editor()->doc().tier(*tier).items;
    if (k < 0 || k >= long(items.size())) {
      fail("no item " + w[i]);
      return nullptr;
    }
    return &items[size_t(k)];
  }
  // A span of time dragged across the middle of a panel.
  void drag_across(const ImVec4& r) {
    const float y = (r.y + r.w) / 2;
    drag({v.axis().x(num(1)), y}, {v.axis().x(num(2)), y});
  }
};

namespace {

using Frame = Script::Frame;

// [SECTION] session and model ops

void op_open(Frame& f) {
  f.v.open(f.w[1]);
  f.last_opened() = f.w[1];
  f.next();
}

void op_reopen(Frame& f) {
  if (f.last_opened().empty()) return f.fail("nothing was opened");
  f.v.close();
  f.v.open(f.last_opened());
  f.next();
}

void op_close(Frame& f) {
  if (f.v.request_close()) f.v.close();
  f.next();
}

void op_recover_autosave(Frame& f) {
  if (!f.v.recover_autosave()) return f.fail("there is no autosave to recover");
  f.next();
}

// predict MODEL [default | TEMPERATURE SEED] [no-text] [no-speech]: greedy, the checkpoint's own
// decoding (what `say` shows), or sampled; inputs dropped; waits (UI frames keep running).
void op_predict(Frame& f) {
  if (!f.need_session()) return;
  if (f.sub() > 0) return f.wait_for(f.v.predicting(), "the prediction");
  std::vector<size_t> nums;
  bool no_text = false, no_speech = false, model_default = false;
  for (size_t i = 2; i < f.w.size(); ++i) {
    if (f.w[i] == "default")
      model_default = true;
    else if (f.w[i] == "no-text")
      no_text = true;
    else if (f.w[i] == "no-speech")
      no_speech = true;
    else
      nums.push_back(i);
  }
  if (nums.size() == 1 || nums.size() > 2) return f.fail("sampling needs a temperature and a seed");
  const bool sampled = nums.size() == 2;
  if (sampled && model_default) return f.fail("'default' takes no temperature and seed");
  using D = Viewer::Decoding;
  f.v.start_prediction(f.w[1],
                       model_default ? D::kModelDefault
                       : sampled     ? D::kSampled
                                     : D::kGreedy,
                       sampled ? float(f.num(nums[0])) : 1.0f, sampled ? (unsigned long)f.num(nums[1]) : 0UL,
                       no_speech, no_text);
  ++f.sub();
}

void op_keep_comparison(Frame& f) {
  if (!f.need_session()) return;
  f.v.keep_for_comparison();
  f.next();
}

void op_compare(Frame& f) {
  if (!f.need_session()) return;
  f.v.compare_with(f.w[1]);
  f.next();
}

void op_clear_comparison(Frame& f) {
  f.v.clear_comparison();
  f.next();
}

void op_heads(Frame& f) {
  const std::string& a = f.w[1];
  if (a == "pred-gt")
    f.v.head_layout() = HeadLayout::kPredictionAndTruth;
  else if (a == "pred-compared")
    f.v.head_layout() = HeadLayout::kPredictionAndComparison;
  else if (a == "all")
    f.v.head_layout() = HeadLayout::kAll;
  else
    return f.fail("heads takes pred-gt, pred-compared or all");
  f.next();
}

// spectrogram off|wide|narrow [RANGE_DB [MAX_HZ]]: Praat's defaults 50 dB and 5000 Hz.
void op_spectrogram(Frame& f) {
  const std::string& a = f.w[1];
  SpectrogramBand b = SpectrogramBand::kOff;
  if (a == "wide")
    b = SpectrogramBand::kWide;
  else if (a == "narrow")
    b = SpectrogramBand::kNarrow;
  else if (a != "off")
    return f.fail("spectrogram takes off, wide or narrow");
  f.v.set_spectrogram(b, f.w.size() > 2 ? float(f.num(2)) : 50.0f,
                      f.w.size() > 3 ? float(f.num(3)) : 5000.0f);
  f.next();
}

// video-offset S: as the View > Video offset field does.
void op_video_offset(Frame& f) {
  if (!f.need_session()) return;
  try {
    f.v.set_video_offset(f.num(1));
  } catch (const std::exception& e) {
    f.v.set_status("error: " + describe(e));  // as in the GUI; scripts expect it
  }
  f.next();
}

// wait-video: until the video panel shows the frame of the playhead (or there is none).
void op_wait_video(Frame& f) {
  VideoPanel& v = f.v.video();
  f.wait_for(f.sub() < 2 || (v.wanted() >= 0 && v.shown() != v.wanted()), "the video frame");
}

// wait-spectrogram: until every visible spectrogram tile is computed and drawn.
void op_wait_spectrogram(Frame& f) {
  f.wait_for(f.sub() < 3 || f.v.spectrogram().missing() > 0, "the spectrogram");
}

// export-video OUT.mp4 [pred-vs-gt|single] [WxH]: through `upperface render`; waits.
void op_export_video(Frame& f) {
  if (!f.need_session()) return;
  if (f.sub() > 0) {
    if (!f.v.exporting() && f.v.last_export_result().rfind("exported", 0) != 0)
      return f.fail(f.v.last_export_result());
    return f.wait_for(f.v.exporting(), "the export");
  }
  VideoExportRequest q;
  q.cli = default_cli_path();
  q.session = f.v.data()->path;
  q.output = f.w[1];
  if (f.w.size() > 2) q.layout = f.w[2];
  if (f.w.size() > 3 && std::sscanf(f.w[3].c_str(), "%dx%d", &q.width, &q.height) != 2)
    return f.fail("size must be WxH");
  q.prediction = f.v.data()->prediction_name;
  try {
    f.v.start_video_export(q);
  } catch (const Error& e) {
    // As in the GUI: a refused export is reported in the status bar (scripts expect it).
    f.v.set_status("error: " + describe(e));
    return f.next();
  }
  ++f.sub();
}

// [SECTION] input ops

void op_quit(Frame& f) { f.quit(); }

void op_wait(Frame& f) {
  if (f.sub()++ >= int(f.num(1))) f.next();
}

void op_key(Frame& f) {
  if (f.sub() > 0) return f.next();
  f.press(*parse_key(f.w[1]));
  ++f.sub();
}

void op_type(Frame& f) {
  for (char ch : join(f.w, 1)) f.io.AddInputCharacter((unsigned)ch);
  f.next();
}

// Space starts, the manual clock advances, Space stops: SECONDS of playback time.
void op_play(Frame& f) {
  if (!f.need_session()) return;
  const int frames = int(std::lround(f.num(1) / kScriptDt));
  const int k = f.sub();
  if (k == 0) {
    f.press({GLFW_KEY_SPACE});
  } else if (k == 1) {
    if (!f.v.playback().playing()) return f.fail("Space did not start playback");
  } else if (k < 2 + frames) {
    f.v.playback().step(kScriptDt);
  } else if (k == 2 + frames) {
    f.press({GLFW_KEY_SPACE});
  } else {
    return f.next();
  }
  ++f.sub();
}

void op_speed(Frame& f) {
  f.v.playback().set_speed(f.num(1));
  f.next();
}

void op_zoom(Frame& f) {
  f.v.axis().t0 = f.num(1);
  f.v.axis().t1 = f.num(2);
  f.next();
}

void op_fit(Frame& f) {
  f.v.fit_view();
  f.next();
}

void op_scrub(Frame& f) {
  if (f.need_session()) f.drag_across(f.v.rects().ruler);
}

void op_select_span(Frame& f) {
  if (f.need_session()) f.drag_across(f.v.rects().waveform);
}

void op_drag_boundary(Frame& f) {
  if (!f.need_session()) return;
  const Interval* it = f.item(1, 2);
  if (!it) return;
  if (f.w[3] != "start" && f.w[3] != "end") return f.fail("side must be start or end");
  f.drag_once([&] {
    return std::pair{f.tier_point(f.w[1], f.w[3] == "end" ? it->end_s : it->start_s),
                     f.tier_point(f.w[1], f.num(4))};
  });
}

void op_select(Frame& f) {
  if (!f.need_session()) return;
  if (const Interval* it = f.item(1, 2)) f.click(f.tier_point(f.w[1], (it->start_s + it->end_s) / 2));
}

void op_drag_tier(Frame& f) {
  if (!f.need_session()) return;
  if (!edit::tier_from_name(f.w[1])) return f.fail("unknown tier '" + f.w[1] + "'");
  f.drag(f.tier_point(f.w[1], f.num(2)), f.tier_point(f.w[1], f.num(3)));
}

void op_draw_stroke(Frame& f) {
  if (!f.need_session()) return;
  const auto ch = channel_from_name(f.w[1]);
  if (!ch) return f.fail("unknown channel '" + f.w[1] + "'");
  const ImVec4 r = f.v.rects().curves[size_t(index(*ch))];
  if (r.z <= r.x) return f.fail("channel lane " + f.w[1] + " is hidden");
  const auto [lo, hi] = f.v.lane_range(*ch);
  auto Y = [&, lo = lo, hi = hi](double val) { return r.w - float((val - lo) / (hi - lo)) * (r.w - r.y); };
  f.drag_once([&] {
    return std::pair{ImVec2{f.v.axis().x(f.num(2)), Y(f.num(3))},
                     ImVec2{f.v.axis().x(f.num(4)), Y(f.num(5))}};
  });
}

void op_screenshot(Frame& f) {
  f.screenshot(f.w[1], f.w.size() > 2 ? f.w[2] : "window");  // taken in after_render of this frame
}

// [SECTION] expectations: `expect WHAT ...`, each checks one thing and fails with what it found

// The arguments of an expectation: w[2], w[3], ... of `expect WHAT ...`.
struct Expect {
  Frame& f;
  const std::string& what;

  void args(size_t n) const {
    if (f.w.size() < n + 2)
      throw UsageError("script line " + std::to_string(f.line) + ": expect " + what + " needs " +
                       std::to_string(n) + " values");
  }
  void close_to(double got, size_t want, const std::string& name) const {  // w[want] V, w[want+1] TOL
    const double v = f.num(want), tol = f.num(want + 1);
    if (!(std::abs(got - v) <= tol)) {
      char b[200];
      std::snprintf(b, sizeof b, "%s is %.6g, expected %.6g +- %.3g", name.c_str(), got, v, tol);
      f.fail(b);
    }
  }
  void flag(bool got, const std::string& name) const {
    args(1);
    const bool want = f.num(2) != 0;
    if (got != want) f.fail(name + " is " + (got ? "1" : "0") + ", expected " + f.w[2]);
  }
  const edit::Document& doc() const { return f.v.editor()->doc(); }
};

void expect_boundary_or_label(const Expect& e) {
  Frame& f = e.f;
  e.args(3);
  const auto tier = edit::tier_from_name(f.w[2]);
  if (!tier) return f.fail("unknown tier " + f.w[2]);
  const long item = long(f.num(3));
  if (item < 0 || item >= long(e.doc().tier(*tier).items.size())) return f.fail("no item " + f.w[3]);
  const Interval& it = e.doc().tier(*tier).items[size_t(item)];
  if (e.what == "label") {
    if (it.label != join(f.w, 4)) f.fail("label is \"" + it.label + "\"");
  } else {
    e.args(5);
    e.close_to(f.w[4] == "end" ? it.end_s : it.start_s, 5, "boundary");
  }
}

// expect metric INDEX CH rmse|pcc|ahr|nahr V TOL (INDEX 0: the prediction, 1: the compared)
void expect_metric(const Expect& e) {
  Frame& f = e.f;
  e.args(5);
  const auto& ms = f.v.span_metrics();
  const long i = long(f.num(2));
  const auto ch = channel_from_name(f.w[3]);
  if (!ch) return f.fail("unknown channel " + f.w[3]);
  if (i < 0 || i >= long(ms.size())) return f.fail("no metrics row " + f.w[2] + " (select a span?)");
  const auto& m = ms[size_t(i)].ch[size_t(index(*ch))];
  const std::string& k = f.w[4];
  if (k != "rmse" && k != "pcc" && k != "ahr" && k != "nahr")
    return f.fail("metric must be rmse, pcc, ahr or nahr");
  const double got = k == "rmse" ? m.rmse_raw : k == "pcc" ? m.pcc : k == "ahr" ? m.ahr : m.nahr;
  e.close_to(got, 5, k + " of " + f.w[3]);
}

void expect_curve(const Expect& e) {
  Frame& f = e.f;
  e.args(5);
  const auto set = edit::curve_set_from_name(f.w[2]);
  const auto ch = channel_from_name(f.w[3]);
  if (!set || !ch) return f.fail("unknown curve set or channel");
  const Curves& cv = e.doc().curve_set(*set);
  if (cv.frames() == 0) return f.fail("no " + f.w[2] + " curves");
  const long k = std::clamp(long(std::llround(f.num(4) * cv.fps)), 0L, cv.frames() - 1);
  e.close_to(cv.values(k, index(*ch)), 5, f.w[2] + " " + f.w[3]);
}

struct Expectation {
  const char* name;
  bool needs_session;
  void (*check)(const Expect& e);
};

const Expectation kExpectations[] = {
    {"session-open", false, [](const Expect& e) { e.flag(e.f.v.has_session(), "session-open"); }},
    {"file", false,
     [](const Expect& e) {
       e.args(1);
       if (!std::filesystem::exists(e.f.w[2])) e.f.fail(e.f.w[2] + " does not exist");
     }},
    {"status-contains", false,
     [](const Expect& e) {
       e.args(1);
       if (e.f.v.status_message().find(join(e.f.w, 2)) == std::string::npos)
         e.f.fail("status is \"" + e.f.v.status_message() + "\"");
     }},
    {"no-error", false,
     [](const Expect& e) {
       if (e.f.v.status_message().rfind("error", 0) == 0)
         e.f.fail("status is \"" + e.f.v.status_message() + "\"");
     }},
    {"video-frame", true,
     [](const Expect& e) {
       e.args(1);
       const long want = long(e.f.num(2));
       if (e.f.v.video().shown() != want || e.f.v.video().wanted() != want)
         e.f.fail("video shows frame " + std::to_string(e.f.v.video().shown()) + " (wanted " +
                  std::to_string(e.f.v.video().wanted()) + "), expected " + e.f.w[2]);
     }},
    {"video-pixel", true,  // X Y R G B TOL: the shown frame's pixel at source coordinates
     [](const Expect& e) {
       e.args(6);
       int rgb[3];
       if (!e.f.v.video().pixel(int(e.f.num(2)), int(e.f.num(3)), rgb))
         return e.f.fail("no video frame is shown");
       const double tol = e.f.num(7);
       for (int c = 0; c < 3; ++c)
         if (std::abs(rgb[c] - e.f.num(4 + size_t(c))) > tol) {
           char b[160];
           std::snprintf(b, sizeof b,
                         "video pixel (%s, %s) of frame %ld is (%d, %d, %d), expected (%s, %s, %s) +- %s",
                         e.f.w[2].c_str(), e.f.w[3].c_str(), e.f.v.video().shown(), rgb[0], rgb[1], rgb[2],
                         e.f.w[4].c_str(), e.f.w[5].c_str(), e.f.w[6].c_str(), e.f.w[7].c_str());
           return e.f.fail(b);
         }
     }},
    {"video-offset", true,
     [](const Expect& e) {
       e.args(2);
       e.close_to(e.f.v.video().offset_s(), 2, "video offset");
     }},
    {"playhead", true,
     [](const Expect& e) {
       e.args(2);
       e.close_to(e.f.v.playhead(), 2, "playhead");
     }},
    {"playing", true, [](const Expect& e) { e.flag(e.f.v.playback().playing(), "playing"); }},
    {"head-lod", true, [](const Expect& e) { e.flag(e.f.v.head_lod_shown(), "head-lod"); }},
    {"modified", true, [](const Expect& e) { e.flag(e.f.v.modified(), "modified"); }},
    {"title-modified", true,
     [](const Expect& e) {
       e.flag(e.f.v.title().rfind("* ", 0) == 0, "title-modified (" + e.f.v.title() + ")");
     }},
    {"synthetic", true,
     [](const Expect& e) { e.flag(e.doc().curve_set(edit::CurveSet::kGroundTruth).synthetic, "synthetic"); }},
    {"undo-depth", true,
     [](const Expect& e) {
       e.args(1);
       if (long(e.f.v.editor()->undo_depth()) != long(e.f.num(2)))
         e.f.fail("undo depth is " + std::to_string(e.f.v.editor()->undo_depth()));
     }},
    {"count", true,
     [](const Expect& e) {
       e.args(2);
       const auto tier = edit::tier_from_name(e.f.w[2]);
       if (!tier) return e.f.fail("unknown tier " + e.f.w[2]);
       if (long(e.doc().tier(*tier).items.size()) != long(e.f.num(3)))
         e.f.fail(e.f.w[2] + " has " + std::to_string(e.doc().tier(*tier).items.size()) + " items");
     }},
    {"boundary", true, &expect_boundary_or_label},
    {"label", true, &expect_boundary_or_label},
    {"comparison", true,
     [](const Expect& e) {
       e.args(1);
       const std::string got = e.f.v.comparison() ? e.f.v.comparison()->name : "none";
       if (got != e.f.w[2]) e.f.fail("comparison is \"" + got + "\"");
     }},
    {"prediction-name", true,
     [](const Expect& e) {
       e.args(1);
       if (e.f.v.data()->prediction_name != e.f.w[2])
         e.f.fail("prediction is \"" + e.f.v.data()->prediction_name + "\"");
     }},
    {"probabilities", true,
     [](const Expect& e) { e.flag(e.f.v.data()->probabilities.has_value(), "probabilities"); }},
    {"metric", true, &expect_metric},
    {"curve", true, &expect_curve},
};

void op_expect(Frame& f) {
  const std::string& what = f.w[1];
  const Expectation* x = nullptr;
  for (const auto& c : kExpectations)
    if (what == c.name) x = &c;
  if (x && x->needs_session && !f.need_session()) return;
  if (!x) {
    if (!f.need_session()) return;  // as before: a session is checked before the name
    throw UsageError("script line " + std::to_string(f.line) + ": unknown expectation '" + what + "'");
  }
  x->check(Expect{f, what});
  if (!f.s.failed()) f.next();
}

// [SECTION] the op table: name, argument counts (words after the name), what one frame of it does

struct Op {
  const char* name;
  size_t min_args, max_args;
  void (*run)(Frame& f);
};

const Op kOps[] = {
    {"open", 1, 1, &op_open},
    {"reopen", 0, 0, &op_reopen},
    {"close", 0, 0, &op_close},
    {"quit", 0, 0, &op_quit},
    {"wait", 1, 1, &op_wait},
    {"key", 1, 1, &op_key},
    {"type", 1, 99, &op_type},
    {"play", 1, 1, &op_play},
    {"speed", 1, 1, &op_speed},
    {"zoom", 2, 2, &op_zoom},
    {"fit", 0, 0, &op_fit},
    {"scrub", 2, 2, &op_scrub},
    {"drag-boundary", 4, 4, &op_drag_boundary},
    {"select", 2, 2, &op_select},
    {"select-span", 2, 2, &op_select_span},
    {"drag-tier", 3, 3, &op_drag_tier},
    {"recover-autosave", 0, 0, &op_recover_autosave},
    {"predict", 1, 5, &op_predict},
    {"keep-comparison", 0, 0, &op_keep_comparison},
    {"compare", 1, 1, &op_compare},
    {"clear-comparison", 0, 0, &op_clear_comparison},
    {"heads", 1, 1, &op_heads},
    {"spectrogram", 1, 3, &op_spectrogram},
    {"wait-spectrogram", 0, 0, &op_wait_spectrogram},
    {"video-offset", 1, 1, &op_video_offset},
    {"wait-video", 0, 0, &op_wait_video},
    {"export-video", 1, 3, &op_export_video},
    {"draw-stroke", 5, 5, &op_draw_stroke},
    {"screenshot", 1, 2, &op_screenshot},
    {"expect", 1, 99, &op_expect},
};

// The panels a screenshot can crop to by name (besides tiers, channels and "window").
struct Panel {
  const char* name;
  ImVec4 PanelRects::*rect;
};

const Panel kPanels[] = {{"head", &PanelRects::head},       {"video", &PanelRects::video},
                         {"toolbar", &PanelRects::toolbar}, {"timeline", &PanelRects::timeline},
                         {"ruler", &PanelRects::ruler},     {"waveform", &PanelRects::waveform},
                         {"f0", &PanelRects::f0},           {"spectrogram", &PanelRects::spectrogram},
                         {"status", &PanelRects::status},   {"metrics", &PanelRects::metrics}};

const Op* find_op(const std::string& name) {
  for (const auto& op : kOps)
    if (name == op.name) return &op;
  return nullptr;
}

}  // namespace

Script::Script(const std::filesystem::path& path, std::filesystem::path screenshot_dir)
    : path_(path), shots_(std::move(screenshot_dir)) {
  std::ifstream f(path);
  if (!f) throw FileError(path, "cannot open the script");
  std::string line;
  int n = 0;
  while (std::getline(f, line)) {
    ++n;
    if (auto h = line.find('#'); h != std::string::npos) line.resize(h);
    std::stringstream ss(line);
    Cmd c{n, {}};
    for (std::string w; ss >> w;) c.w.push_back(w);
    if (c.w.empty()) continue;
    const Op* op = find_op(c.w[0]);
    if (!op) throw UsageError(path.string() + ":" + std::to_string(n) + ": unknown command '" + c.w[0] + "'");
    const size_t args = c.w.size() - 1;
    if (args < op->min_args || args > op->max_args)
      throw UsageError(path.string() + ":" + std::to_string(n) + ": '" + c.w[0] + "' takes " +
                       std::to_string(op->min_args) +
                       (op->max_args != op->min_args ? ".." + std::to_string(op->max_args) : "") +
                       " arguments, got " + std::to_string(args));
    if (c.w[0] == "key" && !parse_key(c.w[1]))
      throw UsageError(path.string() + ":" + std::to_string(n) + ": unknown key '" + c.w[1] + "'");
    cmds_.push_back(std::move(c));
  }
  if (!shots_.empty()) std::filesystem::create_directories(shots_);
}

void Script::fail(const std::string& what) {
  failed_ = true;
  error_ =
      path_.string() + ":" + std::to_string(cmds_[pc_].line) + ": " + join(cmds_[pc_].w, 0) + ": " + what;
}

void Script::next() {
  log_.push_back("ok " + std::to_string(cmds_[pc_].line) + ": " + join(cmds_[pc_].w, 0));
  ++pc_;
  sub_ = 0;
}

ImVec2 Script::tier_point(Viewer& v, const std::string& tier, double t) const {
  const auto id = edit::tier_from_name(tier);
  const ImVec4 r = v.rects().tiers[size_t(*id)];
  return {v.axis().x(t), (r.y + r.w) / 2};
}

void Script::before_frame(Viewer& v, ImGuiIO& io) {
  // Keys pressed last frame are released; the mouse stays where the script left it.
  for (int k = 0; k < 512; ++k) io.KeysDown[k] = false;
  io.KeyCtrl = io.KeyShift = io.KeyAlt = io.KeySuper = false;
  io.MousePos = mouse_;
  io.MouseDown[0] = mouse_down_;
  if (done()) return;
  const Cmd& c = cmds_[pc_];
  Frame f{*this, v, io, c.w, c.line};
  try {
    find_op(c.w[0])->run(f);  // the constructor checked every name
  } catch (const UsageError&) {
    throw;
  } catch (const std::exception& e) {
    fail(describe(e));
  }
}

void Script::after_render(Viewer& v, int fb_w, int fb_h) {
  if (pending_shot_.empty()) return;
  const ImVec2 disp = ImGui::GetIO().DisplaySize;
  const float sx = float(fb_w) / disp.x, sy = float(fb_h) / disp.y;
  ImVec4 r{0, 0, disp.x, disp.y};
  const auto& R = v.rects();
  const std::string& p = pending_panel_;
  const auto named =
      std::find_if(std::begin(kPanels), std::end(kPanels), [&](const Panel& q) { return p == q.name; });
  if (named != std::end(kPanels))
    r = R.*(named->rect);
  else if (auto t = edit::tier_from_name(p))
    r = R.tiers[size_t(*t)];
  else if (auto ch = channel_from_name(p))
    r = R.curves[size_t(index(*ch))];
  else if (p != "window")
    return fail("unknown panel '" + p + "'");
  const int x0 = std::clamp(int(std::floor(r.x * sx)), 0, fb_w),
            x1 = std::clamp(int(std::ceil(r.z * sx)), 0, fb_w);
  const int y0 = std::clamp(int(std::floor(r.y * sy)), 0, fb_h),
            y1 = std::clamp(int(std::ceil(r.w * sy)), 0, fb_h);
  const int w = x1 - x0, h = y1 - y0;
  if (w <= 0 || h <= 0) return fail("panel '" + p + "' is empty (hidden?)");
  std::vector<unsigned char> px(size_t(w) * size_t(h) * 4), flipped(px.size());
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadBuffer(GL_BACK);
  glReadPixels(x0, fb_h - y1, w, h, GL_RGBA, GL_UNSIGNED_BYTE, px.data());
  for (int y = 0; y < h; ++y)
    std::copy_n(&px[size_t(h - 1 - y) * size_t(w) * 4], size_t(w) * 4, &flipped[size_t(y) * size_t(w) * 4]);
  for (size_t i = 3; i < flipped.size(); i += 4) flipped[i] = 255;
  const auto out = (shots_.empty() ? std::filesystem::path(".") : shots_) / (pending_shot_ + ".png");
  if (!stbi_write_png(out.string().c_str(), w, h, 4, flipped.data(), w * 4))
    return fail("cannot write " + out.string());
  pending_shot_.clear();
  next();
}

}  // namespace upperface::viewer
