// Prediction from the GUI: the model runs on a worker thread; the UI polls progress and the result.
#pragma once
#include <atomic>
#include <filesystem>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "upperface/base/types.hpp"
#include "upperface/model/bin_probabilities.hpp"
#include "upperface/model/predict.hpp"

namespace upperface::viewer {

struct InferenceRequest {
  std::filesystem::path model;   // checkpoint (.safetensors, ../shared/spec/MODEL.md)
  std::filesystem::path assets;  // folder of the built-in word embeddings
  // model_default: the checkpoint's own decoding (demo_predict_options(Predictor): the expectation for
  // a model that scores every frame at once, the mean of 8 draws for the autoregressive transformer),
  // what `say` shows; otherwise greedy, or sampled when `sample`.
  bool model_default = false;
  bool sample = false;           // false: greedy
  float temperature = 1.0f;
  unsigned long seed = 0;
  bool drop_speech = false, drop_text = false;  // PredictOptions: F0 / embeddings zeroed (--ablate)
  Audio audio;                                  // copies: the session may change while the job runs
  Tier words;
  std::array<double, 3> rotation_centre{0, 0, 0};  // RX RY RZ rest pose added back (radians)
};

struct InferenceResult {
  Curves curves;
  BinProbabilities probabilities;  // the model's distribution over bins per channel and frame
  std::string name;                // prediction_base_name, resolved once the checkpoint is known
  nlohmann::json decoding;         // the session's record of how it was decoded
};

// The name a prediction gets in the session from how it was made: "greedy", "sampled-t0.80-s3",
// "expected", "sampled-mean-8" (the last two: a checkpoint's own decoding, `opt`), with "-no-text" /
// "-no-speech" when an input was dropped.
std::string prediction_base_name(const InferenceRequest& r, const PredictOptions& opt);
// The session's decoding record of a prediction made with `opt`.
nlohmann::json decoding_record(const InferenceRequest& r, const PredictOptions& opt);

class InferenceJob {
 public:
  explicit InferenceJob(InferenceRequest request);  // starts the worker
  ~InferenceJob();                                  // asks it to stop and waits
  InferenceJob(const InferenceJob&) = delete;
  InferenceJob& operator=(const InferenceJob&) = delete;

  void cancel() { stop_ = true; }
  bool finished() const { return finished_.load(); }
  // Fraction of IPUs decoded (0..1) and what runs now.
  double fraction() const;
  std::string stage() const;
  double elapsed_s() const;
  // After finished(): the result, or the error (one of them is set; "stopped" when cancelled).
  std::optional<InferenceResult> result();
  std::string error() const;
  const InferenceRequest& request() const { return req_; }

 private:
  void run();
  InferenceRequest req_;
  std::atomic<bool> stop_{false}, finished_{false};
  std::atomic<long> done_{0}, total_{0};
  mutable std::mutex mu_;
  std::string stage_, error_;
  std::optional<InferenceResult> result_;
  double t0_ = 0, t1_ = 0;
  std::thread worker_;
};

}  // namespace upperface::viewer
