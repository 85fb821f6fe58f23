// The worker of a GUI prediction: load the checkpoint and embeddings, predict_curves with progress.
#include "inference.hpp"

#include <cstdio>

#include "playback.hpp"
#include "upperface/base/error.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/text/embedding_table.hpp"

namespace upperface::viewer {

std::string prediction_base_name(const InferenceRequest& r, const PredictOptions& opt) {
  char buf[64];
  if (opt.utterance.expected)
    std::snprintf(buf, sizeof buf, "expected");
  else if (opt.draws > 1)
    std::snprintf(buf, sizeof buf, "sampled-mean-%d", opt.draws);
  else if (r.sample)
    std::snprintf(buf, sizeof buf, "sampled-t%.2f-s%lu", double(r.temperature), r.seed);
  else
    std::snprintf(buf, sizeof buf, "greedy");
  std::string s = buf;
  if (r.drop_text) s += "-no-text";
  if (r.drop_speech) s += "-no-speech";
  return s;
}

nlohmann::json decoding_record(const InferenceRequest& r, const PredictOptions& opt) {
  const auto& d = opt.utterance.decode;
  nlohmann::json j = opt.utterance.expected ? nlohmann::json{{"mode", "expected"}}
                     : opt.draws > 1 ? nlohmann::json{{"mode", "sampled-mean"}, {"draws", opt.draws},
                                                      {"temperature", d.temperature}, {"seed", d.seed}}
                     : d.sample ? nlohmann::json{{"mode", "sample"}, {"temperature", d.temperature}, {"seed", d.seed}}
                                : nlohmann::json{{"mode", "greedy"}};
  if (r.drop_speech || r.drop_text) {
    j["dropped"] = nlohmann::json::array();
    if (r.drop_speech) j["dropped"].push_back("speech");
    if (r.drop_text) j["dropped"].push_back("text");
  }
  return j;
}

InferenceJob::InferenceJob(InferenceRequest request) : req_(std::move(request)) {
  t0_ = wall_seconds();
  worker_ = std::thread([this] { run(); });
}

InferenceJob::~InferenceJob() {
  stop_ = true;
  if (worker_.joinable()) worker_.join();
}

void InferenceJob::run() {
  auto set_stage = [this](std::string s) {
    std::lock_guard lk(mu_);
    stage_ = std::move(s);
  };
  try {
    set_stage("loading " + req_.model.filename().string());
    const Predictor model = Predictor::load(req_.model);  // the transformer or the LSTM baseline
    set_stage("loading word embeddings");
    const EmbeddingTable emb = load_builtin_embeddings(req_.assets);
    PredictOptions opt;
    if (req_.model_default) {
      opt = demo_predict_options(model);
    } else {
      opt.utterance.decode.sample = req_.sample;
      opt.utterance.decode.temperature = req_.temperature;
      opt.utterance.decode.seed = req_.seed;
    }
    opt.utterance.centre.rad = req_.rotation_centre;
    opt.drop_speech = req_.drop_speech;
    opt.drop_text = req_.drop_text;
    Progress progress;
    progress.stop = &stop_;
    progress.report = [this, &set_stage](long done, long total, std::string_view what) {
      done_ = done;
      total_ = total;
      if (!what.empty()) set_stage(std::string(what));
    };
    set_stage("decoding");
    InferenceResult r;
    F0Reference f0_ref;  // f0_relative models: the recording's own median voiced F0
    r.curves = predict_curves(model, req_.audio, req_.words, emb, opt, progress, &r.probabilities, &f0_ref);
    r.curves.source = "model:" + req_.model.filename().string();
    r.name = prediction_base_name(req_, opt);
    r.decoding = decoding_record(req_, opt);
    record_f0_reference(r.decoding, f0_ref);
    std::lock_guard lk(mu_);
    result_ = std::move(r);
  } catch (const Interrupted&) {
    std::lock_guard lk(mu_);
    error_ = "stopped";
  } catch (const std::exception& e) {
    std::lock_guard lk(mu_);
    error_ = describe(e);
  }
  t1_ = wall_seconds();
  finished_ = true;
}

double InferenceJob::fraction() const {
  const long t = total_.load();
  return t > 0 ? double(done_.load()) / double(t) : 0.0;
}

std::string InferenceJob::stage() const {
  std::lock_guard lk(mu_);
  return stage_;
}

double InferenceJob::elapsed_s() const { return (finished_ ? t1_ : wall_seconds()) - t0_; }

std::optional<InferenceResult> InferenceJob::result() {
  std::lock_guard lk(mu_);
  return std::move(result_);
}

std::string InferenceJob::error() const {
  std::lock_guard lk(mu_);
  return error_;
}

}  // namespace upperface::viewer
