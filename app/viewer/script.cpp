// The scripted-run interpreter: one command at a time, each over as many UI frames as it needs.
#include "script.hpp"

#include <GL/gl.h>
#include <GLFW/glfw3.h>
#include <stb_image_write.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>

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

// Argument counts of every command (min, max words after the command name).
const std::map<std::string, std::pair<size_t, size_t>>& arity() {
  static const std::map<std::string, std::pair<size_t, size_t>> m = {{"open", {1, 1}},
                                                                     {"reopen", {0, 0}},
                                                                     {"close", {0, 0}},
                                                                     {"quit", {0, 0}},
                                                                     {"wait", {1, 1}},
                                                                     {"key", {1, 1}},
                                                                     {"type", {1, 99}},
                                                                     {"play", {1, 1}},
                                                                     {"speed", {1, 1}},
                                                                     {"zoom", {2, 2}},
                                                                     {"fit", {0, 0}},
                                                                     {"scrub", {2, 2}},
                                                                     {"drag-boundary", {4, 4}},
                                                                     {"select", {2, 2}},
                                                                     {"select-span", {2, 2}},
                                                                     {"drag-tier", {3, 3}},
                                                                     {"recover-autosave", {0, 0}},
                                                                     {"predict", {1, 5}},
                                                                     {"keep-comparison", {0, 0}},
                                                                     {"compare", {1, 1}},
                                                                     {"clear-comparison", {0, 0}},
                                                                     {"heads", {1, 1}},
                                                                     {"export-video", {1, 3}},
                                                                     {"draw-stroke", {5, 5}},
                                                                     {"screenshot", {1, 2}},
                                                                     {"expect", {1, 99}}};
  return m;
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
    const auto it = arity().find(c.w[0]);
    if (it == arity().end())
      throw UsageError(path.string() + ":" + std::to_string(n) + ": unknown command '" + c.w[0] + "'");
    const size_t args = c.w.size() - 1;
    if (args < it->second.first || args > it->second.second)
      throw UsageError(
          path.string() + ":" + std::to_string(n) + ": '" + c.w[0] + "' takes " +
          std::to_string(it->second.first) +
          (it->second.second != it->second.first ? ".." + std::to_string(it->second.second) : "") +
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
  const auto& w = c.w;
  const std::string& op = w[0];
  const int L = c.line;
  auto need_session = [&] {
    if (!v.has_session()) {
      fail("no session is open");
      return false;
    }
    return true;
  };
  auto press = [&](const KeySpec& k) {
    io.KeysDown[k.key] = true;
    io.KeyCtrl = k.ctrl;
    io.KeyShift = k.shift;
  };
  // A drag over kDragFrames frames: up at `from`, down, move, release at `to`, settle.
  auto drag = [&](ImVec2 from, ImVec2 to) {
    if (sub_ == 0) {
      mouse_ = from;
      mouse_down_ = false;
    } else if (sub_ == 1) {
      mouse_down_ = true;
    } else if (sub_ < 2 + kDragFrames) {
      const float u = float(sub_ - 1) / float(kDragFrames);
      mouse_ = {from.x + u * (to.x - from.x), from.y + u * (to.y - from.y)};
    } else if (sub_ == 2 + kDragFrames) {
      mouse_ = to;
      mouse_down_ = false;
    } else {
      next();
      return;
    }
    io.MousePos = mouse_;
    io.MouseDown[0] = mouse_down_;
    ++sub_;
  };
  auto click = [&](ImVec2 at) {
    if (sub_ == 0) {
      mouse_ = at;
      mouse_down_ = false;
    } else if (sub_ == 1) {
      mouse_down_ = true;
    } else if (sub_ == 2) {
      mouse_down_ = false;
    } else {
      next();
      return;
    }
    io.MousePos = mouse_;
    io.MouseDown[0] = mouse_down_;
    ++sub_;
  };

  try {
    if (op == "open") {
      v.open(w[1]);
      last_opened_ = w[1];
      next();
    } else if (op == "reopen") {
      if (last_opened_.empty()) return fail("nothing was opened");
      v.close();
      v.open(last_opened_);
      next();
    } else if (op == "close") {
      if (v.request_close()) v.close();
      next();
    } else if (op == "recover-autosave") {
      if (!v.recover_autosave()) return fail("there is no autosave to recover");
      next();
    } else if (op == "predict") {
      // predict MODEL [TEMPERATURE SEED] [no-text] [no-speech]: greedy, or sampled; inputs dropped;
      // waits (UI frames keep running).
      if (!need_session()) return;
      if (sub_ == 0) {
        std::vector<std::string> nums;
        bool no_text = false, no_speech = false;
        for (size_t i = 2; i < w.size(); ++i) {
          if (w[i] == "no-text")
            no_text = true;
          else if (w[i] == "no-speech")
            no_speech = true;
          else
            nums.push_back(w[i]);
        }
        if (nums.size() == 1 || nums.size() > 2) return fail("sampling needs a temperature and a seed");
        const bool sampled = nums.size() == 2;
        v.start_prediction(w[1], sampled, sampled ? float(num(nums[0], L)) : 1.0f,
                           sampled ? (unsigned long)num(nums[1], L) : 0UL, no_speech, no_text);
        ++sub_;
      } else if (!v.predicting()) {
        next();
      } else if (std::this_thread::sleep_for(std::chrono::milliseconds(20)); ++sub_ > 50 * 600) {
        // Waiting frames sleep: the worker (or the child) needs the CPU more than the UI does.
        return fail("the prediction did not finish in 10 minutes");
      }
    } else if (op == "keep-comparison") {
      if (!need_session()) return;
      v.keep_for_comparison();
      next();
    } else if (op == "compare") {
      if (!need_session()) return;
      v.compare_with(w[1]);
      next();
    } else if (op == "clear-comparison") {
      v.clear_comparison();
      next();
    } else if (op == "heads") {
      if (w[1] == "pred-gt")
        v.head_layout() = HeadLayout::kPredictionAndTruth;
      else if (w[1] == "pred-compared")
        v.head_layout() = HeadLayout::kPredictionAndComparison;
      else if (w[1] == "all")
        v.head_layout() = HeadLayout::kAll;
      else
        return fail("heads takes pred-gt, pred-compared or all");
      next();
    } else if (op == "export-video") {
      // export-video OUT.mp4 [pred-vs-gt|single] [WxH]: through `upperface render`; waits.
      if (!need_session()) return;
      if (sub_ == 0) {
        VideoExportRequest q;
        q.cli = default_cli_path();
        q.session = v.data()->path;
        q.output = w[1];
        if (w.size() > 2) q.layout = w[2];
        if (w.size() > 3 && std::sscanf(w[3].c_str(), "%dx%d", &q.width, &q.height) != 2)
          return fail("size must be WxH");
        q.prediction = v.data()->prediction_name;
        try {
          v.start_video_export(q);
        } catch (const Error& e) {
          // As in the GUI: a refused export is reported in the status bar (scripts expect it).
          v.set_status("error: " + describe(e));
          next();
          return;
        }
        ++sub_;
      } else if (!v.exporting()) {
        if (v.last_export_result().rfind("exported", 0) != 0) return fail(v.last_export_result());
        next();
      } else if (std::this_thread::sleep_for(std::chrono::milliseconds(20)); ++sub_ > 50 * 600) {
        return fail("the export did not finish in 10 minutes");
      }
    } else if (op == "quit") {
      pc_ = cmds_.size();
    } else if (op == "wait") {
      if (sub_++ >= int(num(w[1], L))) next();
    } else if (op == "key") {
      if (sub_ == 0) {
        press(*parse_key(w[1]));
        ++sub_;
      } else {
        next();
      }
    } else if (op == "type") {
      for (char ch : join(w, 1)) io.AddInputCharacter((unsigned)ch);
      next();
    } else if (op == "play") {
      if (!need_session()) return;
      // Space starts, the manual clock advances, Space stops: SECONDS of playback time.
      const int frames = int(std::lround(num(w[1], L) / kScriptDt));
      if (sub_ == 0) {
        press({GLFW_KEY_SPACE});
      } else if (sub_ == 1) {
        if (!v.playback().playing()) return fail("Space did not start playback");
      } else if (sub_ < 2 + frames) {
        v.playback().step(kScriptDt);
      } else if (sub_ == 2 + frames) {
        press({GLFW_KEY_SPACE});
      } else {
        next();
        return;
      }
      ++sub_;
    } else if (op == "speed") {
      v.playback().set_speed(num(w[1], L));
      next();
    } else if (op == "zoom") {
      v.axis().t0 = num(w[1], L);
      v.axis().t1 = num(w[2], L);
      next();
    } else if (op == "fit") {
      v.fit_view();
      next();
    } else if (op == "scrub") {
      if (!need_session()) return;
      const ImVec4 r = v.rects().ruler;
      const float y = (r.y + r.w) / 2;
      drag({v.axis().x(num(w[1], L)), y}, {v.axis().x(num(w[2], L)), y});
    } else if (op == "drag-boundary") {
      if (!need_session()) return;
      const auto tier = edit::tier_from_name(w[1]);
      if (!tier) return fail("unknown tier '" + w[1] + "'");
      const long item = long(num(w[2], L));
      const auto& items = v.editor()->doc().tier(*tier).items;
      if (item < 0 || item >= long(items.size())) return fail("no item " + w[2]);
      if (w[3] != "start" && w[3] != "end") return fail("side must be start or end");
      if (sub_ == 0) {
        from_ = tier_point(v, w[1], w[3] == "end" ? items[size_t(item)].end_s : items[size_t(item)].start_s);
        to_ = tier_point(v, w[1], num(w[4], L));
      }
      drag(from_, to_);
    } else if (op == "select") {
      if (!need_session()) return;
      const auto tier = edit::tier_from_name(w[1]);
      if (!tier) return fail("unknown tier '" + w[1] + "'");
      const long item = long(num(w[2], L));
      const auto& items = v.editor()->doc().tier(*tier).items;
      if (item < 0 || item >= long(items.size())) return fail("no item " + w[2]);
      click(tier_point(v, w[1], (items[size_t(item)].start_s + items[size_t(item)].end_s) / 2));
    } else if (op == "select-span") {
      if (!need_session()) return;
      const ImVec4 r = v.rects().waveform;
      const float y = (r.y + r.w) / 2;
      drag({v.axis().x(num(w[1], L)), y}, {v.axis().x(num(w[2], L)), y});
    } else if (op == "drag-tier") {
      if (!need_session()) return;
      if (!edit::tier_from_name(w[1])) return fail("unknown tier '" + w[1] + "'");
      drag(tier_point(v, w[1], num(w[2], L)), tier_point(v, w[1], num(w[3], L)));
    } else if (op == "draw-stroke") {
      if (!need_session()) return;
      const auto ch = channel_from_name(w[1]);
      if (!ch) return fail("unknown channel '" + w[1] + "'");
      const ImVec4 r = v.rects().curves[size_t(index(*ch))];
      if (r.z <= r.x) return fail("channel lane " + w[1] + " is hidden");
      const auto [lo, hi] = v.lane_range(*ch);
      auto Y = [&, lo = lo, hi = hi](double val) {
        return r.w - float((val - lo) / (hi - lo)) * (r.w - r.y);
      };
      if (sub_ == 0) {
        from_ = {v.axis().x(num(w[2], L)), Y(num(w[3], L))};
        to_ = {v.axis().x(num(w[4], L)), Y(num(w[5], L))};
      }
      drag(from_, to_);
    } else if (op == "screenshot") {
      pending_shot_ = w[1];
      pending_panel_ = w.size() > 2 ? w[2] : "window";
      // Taken in after_render of this frame.
    } else if (op == "expect") {
      const std::string& what = w[1];
      auto args = [&](size_t n) {
        if (w.size() < n + 2)
          throw UsageError("script line " + std::to_string(L) + ": expect " + what + " needs " +
                           std::to_string(n) + " values");
      };
      auto close_to = [&](double got, double want, double tol, const std::string& name) {
        if (!(std::abs(got - want) <= tol)) {
          char b[200];
          std::snprintf(b, sizeof b, "%s is %.6g, expected %.6g +- %.3g", name.c_str(), got, want, tol);
          fail(b);
          return false;
        }
        return true;
      };
      auto flag = [&](bool got, const std::string& name) {
        args(1);
        const bool want = num(w[2], L) != 0;
        if (got != want) fail(name + " is " + (got ? "1" : "0") + ", expected " + w[2]);
      };
      if (what == "session-open") {
        flag(v.has_session(), "session-open");
      } else if (what == "file") {
        args(1);
        if (!std::filesystem::exists(w[2])) fail(w[2] + " does not exist");
      } else if (what == "status-contains") {
        args(1);
        if (v.status_message().find(join(w, 2)) == std::string::npos)
          fail("status is \"" + v.status_message() + "\"");
      } else if (what == "no-error") {
        if (v.status_message().rfind("error", 0) == 0) fail("status is \"" + v.status_message() + "\"");
      } else {
        if (!need_session()) return;
        const auto& doc = v.editor()->doc();
        if (what == "playhead") {
          args(2);
          close_to(v.playhead(), num(w[2], L), num(w[3], L), "playhead");
        } else if (what == "playing") {
          flag(v.playback().playing(), "playing");
        } else if (what == "modified") {
          flag(v.editor()->modified(), "modified");
        } else if (what == "title-modified") {
          flag(v.title().rfind("* ", 0) == 0, "title-modified (" + v.title() + ")");
        } else if (what == "synthetic") {
          flag(doc.curve_set(edit::CurveSet::kGroundTruth).synthetic, "synthetic");
        } else if (what == "undo-depth") {
          args(1);
          if (long(v.editor()->undo_depth()) != long(num(w[2], L)))
            fail("undo depth is " + std::to_string(v.editor()->undo_depth()));
        } else if (what == "count") {
          args(2);
          const auto tier = edit::tier_from_name(w[2]);
          if (!tier) return fail("unknown tier " + w[2]);
          if (long(doc.tier(*tier).items.size()) != long(num(w[3], L)))
            fail(w[2] + " has " + std::to_string(doc.tier(*tier).items.size()) + " items");
        } else if (what == "boundary" || what == "label") {
          args(3);
          const auto tier = edit::tier_from_name(w[2]);
          if (!tier) return fail("unknown tier " + w[2]);
          const long item = long(num(w[3], L));
          if (item < 0 || item >= long(doc.tier(*tier).items.size())) return fail("no item " + w[3]);
          const Interval& it = doc.tier(*tier).items[size_t(item)];
          if (what == "label") {
            if (it.label != join(w, 4)) fail("label is \"" + it.label + "\"");
          } else {
            args(5);
            close_to(w[4] == "end" ? it.end_s : it.start_s, num(w[5], L), num(w[6], L), "boundary");
          }
        } else if (what == "comparison") {
          args(1);
          const std::string got = v.comparison() ? v.comparison()->name : "none";
          if (got != w[2]) fail("comparison is \"" + got + "\"");
        } else if (what == "prediction-name") {
          args(1);
          if (v.data()->prediction_name != w[2]) fail("prediction is \"" + v.data()->prediction_name + "\"");
        } else if (what == "probabilities") {
          flag(v.data()->probabilities.has_value(), "probabilities");
        } else if (what == "metric") {
          // expect metric INDEX CH rmse|pcc|ahr|nahr V TOL (INDEX 0: the prediction, 1: the compared)
          args(5);
          const auto& ms = v.span_metrics();
          const long i = long(num(w[2], L));
          const auto ch = channel_from_name(w[3]);
          if (!ch) return fail("unknown channel " + w[3]);
          if (i < 0 || i >= long(ms.size())) return fail("no metrics row " + w[2] + " (select a span?)");
          const auto& m = ms[size_t(i)].ch[size_t(index(*ch))];
          const double got = w[4] == "rmse"   ? m.rmse_raw
                             : w[4] == "pcc"  ? m.pcc
                             : w[4] == "ahr"  ? m.ahr
                             : w[4] == "nahr" ? m.nahr
                                              : std::nan("");
          if (std::isnan(got) && w[4] != "rmse" && w[4] != "pcc" && w[4] != "ahr" && w[4] != "nahr")
            return fail("metric must be rmse, pcc, ahr or nahr");
          close_to(got, num(w[5], L), num(w[6], L), w[4] + " of " + w[3]);
        } else if (what == "curve") {
          args(5);
          const auto set = edit::curve_set_from_name(w[2]);
          const auto ch = channel_from_name(w[3]);
          if (!set || !ch) return fail("unknown curve set or channel");
          const Curves& cv = doc.curve_set(*set);
          if (cv.frames() == 0) return fail("no " + w[2] + " curves");
          const long k = std::clamp(long(std::llround(num(w[4], L) * cv.fps)), 0L, cv.frames() - 1);
          close_to(cv.values(k, index(*ch)), num(w[5], L), num(w[6], L), w[2] + " " + w[3]);
        } else {
          throw UsageError("script line " + std::to_string(L) + ": unknown expectation '" + what + "'");
        }
      }
      if (!failed_) next();
    }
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
  if (p == "head")
    r = R.head;
  else if (p == "toolbar")
    r = R.toolbar;
  else if (p == "timeline")
    r = R.timeline;
  else if (p == "ruler")
    r = R.ruler;
  else if (p == "waveform")
    r = R.waveform;
  else if (p == "f0")
    r = R.f0;
  else if (p == "status")
    r = R.status;
  else if (p == "metrics")
    r = R.metrics;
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
