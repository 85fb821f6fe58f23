// The session file: one JSON file naming an utterance's audio, words, ground truth, predictions
// and annotations, by paths relative to the session file.
//
//   Session s = upperface::load_session("demo.session.json");   // paths resolved, files checked
//   Curves gt = upperface::read_curves_csv(s.ground_truth->path);
//   s.predictions.push_back({"greedy", "pred.csv", "models/default.safetensors", {{"mode", "greedy"}},
//                            upperface::now_utc_iso8601()});
//   upperface::save_session(s, "demo.session.json");             // atomic; paths made relative
//
// JSON layout (docs/formats/session.md):
//   {"format": "upperface-session", "version": 1, "name": "...",
//    "audio": "a.wav",
//    "words": {"path": "a.TextGrid", "tier": "words"},
//    "ground_truth": {"path": "a.gt.csv", "synthetic": false},          (optional)
//    "predictions": [{"name": "...", "path": "p.csv", "model": "m.safetensors",
//                     "decoding": {...}, "created": "2026-01-01T00:00:00Z"}], (optional)
//    "annotations": {"path": "a.annotations.TextGrid"},                 (optional)
//    "video": {"path": "a.mp4", "offset_s": 0.0}}                        (optional)
// Keys this version does not know are kept (in `extra`) and written back on save.
#pragma once
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

namespace upperface {

inline constexpr const char* kSessionFormat = "upperface-session";
inline constexpr int kSessionVersion = 1;

struct SessionWords {
  std::filesystem::path path;  // TextGrid (or start_s,end_s,word CSV)
  std::string tier = "words";
  nlohmann::json extra = nlohmann::json::object();
};

struct SessionGroundTruth {
  std::filesystem::path path;  // curves CSV (curves.hpp)
  bool synthetic = false;      // rule-generated, not measured: label every number made from it
  nlohmann::json extra = nlohmann::json::object();
};

struct SessionPrediction {
  std::string name;                                    // unique within the session, e.g. "greedy"
  std::filesystem::path path;                          // curves CSV
  std::string model;                                   // checkpoint path or name, as given (not resolved)
  nlohmann::json decoding = nlohmann::json::object();  // e.g. {"mode": "greedy"}
  std::string created;                                 // ISO 8601 UTC, e.g. "2026-12-12T10:00:00Z"
  nlohmann::json extra = nlohmann::json::object();
};

struct SessionAnnotations {
  std::filesystem::path path;  // TextGrid of annotation tiers; may not exist yet
  nlohmann::json extra = nlohmann::json::object();
};

// The source video of the recording (what OpenFace tracked). Its frame at video time v is shown
// at recording time t = v + offset_s: a positive offset means the video starts offset_s seconds
// after the audio. Decoding is the application's (OpenCV); the core only keeps the path.
struct SessionVideo {
  std::filesystem::path path;
  double offset_s = 0;
  nlohmann::json extra = nlohmann::json::object();
};

// Paths are absolute (resolved against the session file's folder) once loaded; relative paths
// set by a program are taken relative to the folder of the file it is saved to.
struct Session {
  std::string name;             // optional display name
  std::filesystem::path audio;  // WAV
  SessionWords words;
  std::optional<SessionGroundTruth> ground_truth;
  std::vector<SessionPrediction> predictions;
  std::optional<SessionAnnotations> annotations;
  std::optional<SessionVideo> video;
  nlohmann::json extra = nlohmann::json::object();  // unknown top-level keys, kept on save

  const SessionPrediction* prediction(const std::string& pred_name) const;
};

struct SessionLoadOptions {
  // Check that audio, words, ground truth, predictions and the video exist (annotations may be absent:
  // the viewer creates that file on its first save).
  bool require_files = true;
};

// Loads and validates. Throws FileError(path, ...) for unreadable or invalid JSON, a wrong
// `format`, an unknown `version`, a missing key, a wrong type, duplicate prediction names, or
// (with require_files) a referenced file that is missing.
Session load_session(const std::filesystem::path& path, const SessionLoadOptions& opt = {});

// Checks the referenced files of a session held in memory; throws FileError(session_path, ...).
void validate_session_files(const Session& s, const std::filesystem::path& session_path);

// The JSON document of `s` with paths relative to `dir` (the session file's folder).
nlohmann::ordered_json session_to_json(const Session& s, const std::filesystem::path& dir);

// Saves atomically, paths made relative to the file's folder. Validates the structure (not the
// referenced files) and throws FileError on a problem.
void save_session(const Session& s, const std::filesystem::path& path);

// Current time as "YYYY-MM-DDTHH:MM:SSZ" (for SessionPrediction::created).
std::string now_utc_iso8601();

}  // namespace upperface
