// `upperface session new|show|add-prediction`: create, inspect (every referenced file is read)
// and extend session files.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <nlohmann/json.hpp>

#include "command.hpp"
#include "upperface/base/json.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/eaf.hpp"
#include "upperface/formats/openface.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/text/ipu.hpp"
#include "video_source.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

struct Opts {
  std::optional<std::string> audio, words, tier, gt, openface, video, video_offset, annotations, name, output,
      path, model, decoding;
  bool synthetic = false, replace = false, json = false;
};

void only(const std::string& sub, const Opts& o, std::initializer_list<const char*> allowed) {
  auto check = [&](bool given, const char* opt) {
    if (!given) return;
    for (const char* a : allowed)
      if (std::string(a) == opt) return;
    throw UsageError(std::string(opt) + " does not apply to 'session " + sub + "'");
  };
  check(bool(o.audio), "--audio");
  check(bool(o.words), "--words");
  check(bool(o.tier), "--tier");
  check(bool(o.gt), "--gt");
  check(bool(o.openface), "--openface");
  check(bool(o.video), "--video");
  check(bool(o.video_offset), "--video-offset");
  check(bool(o.annotations), "--annotations");
  check(bool(o.name), "--name");
  check(bool(o.output), "--output");
  check(bool(o.path), "--path");
  check(bool(o.model), "--model");
  check(bool(o.decoding), "--decoding");
  check(o.synthetic, "--synthetic");
  check(o.replace, "--replace");
  check(o.json, "--json");
}

double audio_duration_s(const fs::path& audio) { return read_audio(audio).duration_s(); }

// Paths given on the command line are relative to the current folder: make them absolute so the
// session stores them relative to its own file.
fs::path arg_path(const std::string& s) { return fs::absolute(s).lexically_normal(); }

int session_new(const Opts& o) {
  if (!o.audio) throw UsageError("session new needs --audio FILE");
  if (!o.words) throw UsageError("session new needs --words FILE");
  if (!o.output) throw UsageError("session new needs -o SESSION.json");
  if (o.gt && o.openface) throw UsageError("--gt and --openface both give the ground truth: use one");
  if (o.openface && o.synthetic)
    throw UsageError("--synthetic does not apply to --openface (OpenFace measures a video)");
  Session s;
  s.name = o.name.value_or(fs::path(*o.audio).stem().string());
  s.audio = arg_path(*o.audio);
  s.words.path = arg_path(*o.words);
  s.words.tier = o.tier.value_or("words");
  read_words(s.words.path, s.words.tier);  // fails early on a bad file or a missing tier
  if (o.gt) {
    Curves gt = read_curves_csv(arg_path(*o.gt));
    s.ground_truth =
        SessionGroundTruth{arg_path(*o.gt), gt.synthetic || o.synthetic, nlohmann::json::object()};
  }
  const fs::path out = arg_path(*o.output);
  if (o.openface) {
    // The curves at the model's rate beside the session, as `upperface openface` writes them.
    const OpenFaceData d = read_openface(arg_path(*o.openface));
    fs::path gt_path = out;
    gt_path.replace_extension(".gt.csv");
    write_curves_csv(d.curves, gt_path);
    s.ground_truth = SessionGroundTruth{gt_path, false, nlohmann::json::object()};
    std::printf("%s: %ld OpenFace frames (%ld flagged and interpolated) -> %ld frames at %g fps in %s\n",
                o.openface->c_str(), d.source_frames, d.flagged_frames, d.curves.frames(), d.curves.fps,
                gt_path.string().c_str());
  }
  if (o.video_offset && !o.video) throw UsageError("--video-offset needs --video");
  if (o.video) {
    double offset = 0;
    if (o.video_offset) {
      char* end = nullptr;
      offset = std::strtod(o.video_offset->c_str(), &end);
      if (end == o.video_offset->c_str() || *end || !std::isfinite(offset))
        throw UsageError("--video-offset must be a number of seconds, got '" + *o.video_offset + "'");
    }
    const fs::path vpath = arg_path(*o.video);
    const video::VideoReader v(vpath);  // missing, undecodable, no frames: one error each
    video::check_video_offset(offset, audio_duration_s(s.audio), v.info(), vpath);
    s.video = SessionVideo{vpath, offset, nlohmann::json::object()};
    std::printf("%s: %dx%d, %ld frames at %g fps (%.3f s), offset %g s\n", o.video->c_str(), v.info().width,
                v.info().height, v.info().frames, v.info().fps, v.info().duration_s(), offset);
  }
  if (o.annotations) s.annotations = SessionAnnotations{arg_path(*o.annotations), nlohmann::json::object()};
  validate_session_files(s, out);
  save_session(s, out);
  std::printf("wrote %s\n", out.string().c_str());
  return 0;
}

int session_add(const fs::path& file, const Opts& o) {
  if (!o.name) throw UsageError("session add-prediction needs --name NAME");
  if (!o.path) throw UsageError("session add-prediction needs --path CURVES.csv");
  Session s = load_session(file, SessionLoadOptions{false});
  SessionPrediction p;
  p.name = *o.name;
  p.path = arg_path(*o.path);
  p.model = o.model.value_or("");
  if (o.decoding) {
    try {
      p.decoding = parse_json(*o.decoding, "--decoding");
    } catch (const FileError& e) {
      throw UsageError(std::string("--decoding must be a JSON object: ") + e.what());
    }
    if (!p.decoding.is_object())
      throw UsageError("--decoding must be a JSON object, e.g. '{\"mode\":\"greedy\"}'");
  }
  p.created = now_utc_iso8601();
  read_curves_csv(p.path);  // a prediction must be readable curves
  bool replaced = false;
  for (auto& q : s.predictions)
    if (q.name == p.name) {
      if (!o.replace) throw Error("session already has a prediction named '" + p.name + "' (use --replace)");
      q = p;
      replaced = true;
    }
  if (!replaced) s.predictions.push_back(p);
  save_session(s, file);
  std::printf("%s prediction '%s' in %s\n", replaced ? "replaced" : "added", p.name.c_str(),
              file.string().c_str());
  return 0;
}

int session_show(const fs::path& file, const Opts& o) {
  Session s = load_session(file);
  // Read every referenced file so that a problem shows here rather than in the viewer.
  const Tier words = read_words(s.words.path, s.words.tier);
  long n_words = 0;
  for (const auto& w : words.items) n_words += !is_silence_label(w.label);
  std::vector<Ipu> ipus;
  try {
    ipus = segment_ipus(words);
  } catch (const FileError&) {
    throw;
  } catch (const Error& e) {
    throw FileError(s.words.path, e.what());
  }
  std::optional<Curves> gt;
  if (s.ground_truth) gt = read_curves_csv(s.ground_truth->path);
  std::vector<Curves> preds;
  for (const auto& p : s.predictions) preds.push_back(read_curves_csv(p.path));
  std::optional<TextGrid> ann;
  if (s.annotations && fs::exists(s.annotations->path)) ann = read_tiers(s.annotations->path);
  std::optional<video::VideoReader> vid;
  if (s.video) {
    vid.emplace(s.video->path);
    video::check_video_offset(s.video->offset_s, read_audio(s.audio).duration_s(), vid->info(), file);
  }

  if (o.json) {
    nlohmann::ordered_json j = session_to_json(s, fs::absolute(file).parent_path());
    j["summary"] = {{"words", n_words}, {"ipus", ipus.size()}};
    if (gt)
      j["summary"]["ground_truth"] = {
          {"frames", gt->frames()}, {"fps", gt->fps}, {"duration_s", gt->duration_s()}};
    std::cout << j.dump() << "\n";
    return 0;
  }
  std::printf("session   %s%s\n", file.string().c_str(),
              s.name.empty() ? "" : ("  (" + s.name + ")").c_str());
  std::printf("audio     %s\n", s.audio.string().c_str());
  std::printf("words     %s, tier \"%s\": %ld words, %zu IPUs\n", s.words.path.string().c_str(),
              words.name.c_str(), n_words, ipus.size());
  if (gt)
    std::printf("truth     %s: %ld frames at %g fps (%.2f s)%s\n", s.ground_truth->path.string().c_str(),
                gt->frames(), gt->fps, gt->duration_s(),
                (s.ground_truth->synthetic || gt->synthetic) ? "  SYNTHETIC" : "");
  else
    std::printf("truth     (none)\n");
  for (size_t i = 0; i < preds.size(); ++i) {
    const auto& p = s.predictions[i];
    std::printf("predicted %s: %s, %ld frames at %g fps%s%s%s\n", p.name.c_str(), p.path.string().c_str(),
                preds[i].frames(), preds[i].fps, p.model.empty() ? "" : (", model " + p.model).c_str(),
                p.decoding.empty() ? "" : (", decoding " + p.decoding.dump()).c_str(),
                p.created.empty() ? "" : (", " + p.created).c_str());
  }
  if (vid) {
    const video::VideoReader& v = *vid;
    std::printf("video     %s: %dx%d, %ld frames at %g fps (%.3f s), offset %g s\n",
                s.video->path.string().c_str(), v.info().width, v.info().height, v.info().frames,
                v.info().fps, v.info().duration_s(), s.video->offset_s);
  }
  if (s.annotations)
    std::printf("notes     %s%s\n", s.annotations->path.string().c_str(),
                ann ? (": " + std::to_string(ann->tiers.size()) + " tier(s)").c_str() : " (not created yet)");
  return 0;
}

int run_session(Args& args) {
  Opts o;
  o.audio = args.value({"--audio"});
  o.words = args.value({"--words"});
  o.tier = args.value({"--tier"});
  o.gt = args.value({"--gt"});
  o.openface = args.value({"--openface"});
  o.video = args.value({"--video"});
  o.video_offset = args.value({"--video-offset"});
  o.annotations = args.value({"--annotations"});
  o.name = args.value({"--name"});
  o.output = args.value({"-o", "--output"});
  o.path = args.value({"--path"});
  o.model = args.value({"--model"});
  o.decoding = args.value({"--decoding"});
  o.synthetic = args.flag({"--synthetic"});
  o.replace = args.flag({"--replace"});
  o.json = args.flag({"--json"});
  auto pos = args.positionals(1, 2);
  const std::string& sub = pos[0];
  if (sub == "new") {
    if (pos.size() != 1) throw UsageError("session new takes no positional argument (use -o SESSION.json)");
    only(sub, o,
         {"--audio", "--words", "--tier", "--gt", "--openface", "--video", "--video-offset", "--synthetic",
          "--annotations", "--name", "--output"});
    return session_new(o);
  }
  if (sub == "show" || sub == "add-prediction") {
    if (pos.size() != 2) throw UsageError("session " + sub + " needs the session file");
    if (sub == "show") {
      only(sub, o, {"--json"});
      return session_show(pos[1], o);
    }
    only(sub, o, {"--name", "--path", "--model", "--decoding", "--replace"});
    return session_add(pos[1], o);
  }
  throw UsageError("unknown session subcommand '" + sub + "' (new, show, add-prediction)");
}

const Registration reg{
    {"session", "create, check and extend session files (audio + words + truth + predictions)",
     "usage: upperface session new --audio WAV --words WORDS [--tier NAME]\n"
     "                             [--gt CURVES.csv [--synthetic] | --openface OPENFACE.csv]\n"
     "                             [--video V.mp4 [--video-offset S]] [--annotations NOTES.TextGrid]\n"
     "                             [--name NAME] -o SESSION.json\n"
     "       upperface session show SESSION.json [--json]\n"
     "       upperface session add-prediction SESSION.json --name NAME --path CURVES.csv [--model M]\n"
     "                             [--decoding JSON] [--replace]\n"
     "  A session file (JSON, format \"upperface-session\" version 1) names one utterance's audio, word\n"
     "  tier, ground-truth curves, predictions and annotation TextGrid by paths relative to itself.\n"
     "  new             checks every file (the words are parsed and the tier looked up, the ground\n"
     "                  truth read as curves) and writes the session atomically\n"
     "    --words FILE  a TextGrid, an ELAN .eaf (its time-aligned tiers) or a words CSV\n"
     "    --tier NAME   word tier of the TextGrid or .eaf (default: words)\n"
     "    --gt CSV      ground-truth curves; --synthetic labels them synthetic (also taken from the\n"
     "                  CSV's synthetic column)\n"
     "    --openface F  ground truth from an OpenFace CSV, converted as `upperface openface` does (24\n"
     "                  fps, rotations centred) into SESSION.gt.csv beside the session\n"
     "    --video V     the source video (decoded with OpenCV: a missing, undecodable or frameless file\n"
     "                  is an error); the viewer shows it beside the heads\n"
     "    --video-offset S  the video starts S seconds after the audio (negative: before); |S| must\n"
     "                  be shorter than the recording (default 0)\n"
     "    --annotations the annotation TextGrid (may not exist yet: the viewer creates it)\n"
     "  show            loads the session and reads every file it names; prints a summary (--json: the\n"
     "                  session with a summary). Exit 1 with the first problem found.\n"
     "  add-prediction  adds (or with --replace, replaces) a named prediction with the current time\n"
     "    --decoding J  decoding settings as a JSON object, e.g. '{\"mode\":\"greedy\"}'\n",
     &run_session}};

}  // namespace
}  // namespace upperface::cli
