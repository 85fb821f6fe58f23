// Loading a session into the viewer's editable document, saving it back, autosave and recent files.
#pragma once
#include <array>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "upperface/base/progress.hpp"
#include "upperface/base/types.hpp"
#include "upperface/edit/edit.hpp"
#include "upperface/formats/session.hpp"
#include "upperface/model/bin_probabilities.hpp"
#include "upperface/speech/spectrogram.hpp"

namespace upperface::viewer {

// One prediction of the session as the viewer shows it: its curves and, when the side file
// next to its CSV exists (bin_probabilities_path), the model's distribution over bins.
struct LoadedPrediction {
  std::string name;
  Curves curves;
  std::optional<BinProbabilities> probabilities;  // of the shown prediction
  std::string probabilities_note;                 // why they are missing, when a side file is broken
  std::string note;  // why there are no probabilities ("" when there are, or none were stored)
};
// Reads the prediction's CSV (FileError when it fails) and its side file (a broken side file does not
// stop the prediction from showing: its error goes into `note`).
LoadedPrediction load_prediction(const SessionPrediction& p);

// Everything the viewer shows about one session besides the editable document.
struct SessionData {
  std::filesystem::path path;  // the session file
  Session session;
  Audio audio;
  F0Track f0;
  std::vector<float> f0_interp;  // Hz, interpolated across unvoiced frames (model input form)
  IntensityTrack intensity;      // Praat's To Intensity (100 Hz); empty for a recording under 64 ms
  std::string prediction_name;   // the session prediction loaded as CurveSet::kPrediction ("" none)
  std::optional<BinProbabilities> probabilities;  // of the shown prediction
  std::string probabilities_note;                 // why they are missing, when a side file is broken
  bool ipus_from_file = false;  // the IPU tier was read from the annotations file (else segmented)
  edit::Document loaded;        // the document as last read or saved (save writes what differs)
};

// Reads the session, its audio, words, ground truth, newest prediction and annotations, tracks
// F0, and segments IPUs when the annotations file has no "ipus" tier. Throws FileError.
std::pair<SessionData, edit::Document> load_for_viewing(const std::filesystem::path& session_path,
                                                        const Progress& progress = {});

// Writes the word tier into the session's words TextGrid (other tiers of that file are kept),
// the IPU and annotation tiers into the annotations TextGrid (created next to the session when
// the session names none), edited curves into their CSV files, then the session file. Each file
// is written to a temporary file and renamed. Removes the autosave side file.
void save_document(SessionData& data, const edit::Document& doc);

// The autosave side file: "<session>.autosave" (never the user's file).
std::filesystem::path autosave_path(const std::filesystem::path& session_path);
void write_autosave(const std::filesystem::path& session_path, const edit::Document& doc);
// The autosaved document if the side file exists and is newer than the session file.
std::optional<edit::Document> read_autosave(const std::filesystem::path& session_path);

// Exports: all three tiers as one TextGrid (or ELAN EAF 3.0 when `path` ends in .eaf); a curve set
// as CSV.
void export_textgrid(const edit::Document& doc, const std::filesystem::path& path);
void export_curves(const edit::Document& doc, edit::CurveSet set, const std::filesystem::path& path);

// Recent sessions in $XDG_CONFIG_HOME/upperface/recent.json (default ~/.config), newest first.
std::filesystem::path recent_file();
std::vector<std::filesystem::path> read_recent();
void add_recent(const std::filesystem::path& session_path);

}  // namespace upperface::viewer
