// The curves a render/export command shows from a session: a prediction (by name, default the
// last one), the ground truth, and the audio. A bare curves CSV also works where no audio is needed.
#pragma once
#include <optional>
#include <string>

#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/session.hpp"

namespace upperface::cli {

struct SessionCurves {
  std::filesystem::path audio;  // empty for a bare curves CSV
  std::optional<Curves> prediction, ground_truth;
  std::string prediction_name;
  bool gt_synthetic = false;
  std::optional<SessionVideo> video;  // the session's source video, if it names one
};

inline SessionCurves load_session_curves(const std::filesystem::path& path,
                                         const std::string& prediction_name) {
  SessionCurves out;
  if (path.extension() == ".csv") {
    Curves c = read_curves_csv(path);
    out.gt_synthetic = c.synthetic;
    if (!prediction_name.empty()) throw UsageError("--prediction needs a session file, not a curves CSV");
    out.prediction_name = path.stem().string();
    out.prediction = std::move(c);
    return out;
  }
  const Session s = load_session(path);
  out.audio = s.audio;
  out.video = s.video;
  if (s.ground_truth) {
    out.ground_truth = read_curves_csv(s.ground_truth->path);
    out.gt_synthetic = s.ground_truth->synthetic || out.ground_truth->synthetic;
  }
  if (!prediction_name.empty()) {
    const SessionPrediction* p = s.prediction(prediction_name);
    if (!p) throw FileError(path, "has no prediction named '" + prediction_name + "'");
    out.prediction = read_curves_csv(p->path);
    out.prediction_name = p->name;
  } else if (!s.predictions.empty()) {
    out.prediction = read_curves_csv(s.predictions.back().path);
    out.prediction_name = s.predictions.back().name;
  }
  return out;
}

}  // namespace upperface::cli
