// The prediction service: routes, request checks and limits, admission, the output formats and the
// NDJSON stream. Every request is decoded on its own handler thread (one thread per request).
#include "serve.hpp"

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <future>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <thread>
#include <vector>

#include "upperface/base/error.hpp"
#include "upperface/base/version.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/prosody/say.hpp"
#include "upperface/render/interchange.hpp"
#include "upperface/render/mapping.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/text/ipu.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

// Last: httplib includes <resolv.h>, whose `_res` macro breaks Eigen headers parsed after it.
#include <httplib.h>

namespace upperface::serve {

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using clk = std::chrono::steady_clock;

// [SECTION] errors

// A refusal with its HTTP status; the body is {"error": {"code", "message"}}.
struct HttpError {
  int status;
  std::string code, message;
  int retry_after_s = 0;
};

void set_error(httplib::Response& res, int status, const std::string& code, const std::string& message) {
  res.status = status;
  res.set_content(json{{"error", {{"code", code}, {"message", message}}}}.dump() + "\n", "application/json");
}

std::string status_code_name(int status) {
  switch (status) {
    case 400:
      return "bad_request";
    case 401:
      return "unauthorized";
    case 404:
      return "not_found";
    case 405:
      return "method_not_allowed";
    case 408:
      return "request_timeout";
    case 413:
      return "too_large";
    case 414:
      return "uri_too_long";
    case 415:
      return "unsupported_media_type";
    case 422:
      return "unprocessable";
    case 503:
      return "busy";
    case 504:
      return "timeout";
    default:
      return status >= 500 ? "internal" : "error";
  }
}

// Thrown from the frame sink when the client went away mid-stream.
struct ClientGone {};

// [SECTION] connection threads with a bounded queue

// Set on a connection that arrived while every connection thread was busy and the queue was full:
// it is answered 503 at once on the accepting thread and closed.
thread_local bool t_overflow = false;

class BoundedPool final : public httplib::TaskQueue {
 public:
  BoundedPool(int threads, int max_waiting) : max_waiting_(size_t(max_waiting)) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { work(); });
  }
  ~BoundedPool() override = default;

  void enqueue(std::function<void()> fn) override {
    {
      std::unique_lock<std::mutex> lk(mu_);
      if (jobs_.size() < max_waiting_) {
        jobs_.push_back(std::move(fn));
        cv_.notify_one();
        return;
      }
    }
    t_overflow = true;  // answered 503 by the pre-routing handler, then closed
    fn();
    t_overflow = false;
  }
  void shutdown() override {
    {
      std::unique_lock<std::mutex> lk(mu_);
      down_ = true;
    }
    cv_.notify_all();
    for (auto& t : threads_) t.join();
  }

 private:
  void work() {
    for (;;) {
      std::function<void()> fn;
      {
        std::unique_lock<std::mutex> lk(mu_);
        cv_.wait(lk, [&] { return down_ || !jobs_.empty(); });
        if (down_ && jobs_.empty()) return;
        fn = std::move(jobs_.front());
        jobs_.pop_front();
      }
      fn();
    }
  }
  size_t max_waiting_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> jobs_;
  std::vector<std::thread> threads_;
  bool down_ = false;
};

// The decoding threads: exactly --max-clients of them, so the per-thread scratch of the model's
// layers (thread_local in nn/) exists --max-clients times however many connections come and go.
class DecodePool {
 public:
  explicit DecodePool(int threads) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { work(); });
  }
  ~DecodePool() {
    {
      std::unique_lock<std::mutex> lk(mu_);
      down_ = true;
    }
    cv_.notify_all();
    for (auto& t : threads_) t.join();
  }
  // Runs fn on a decoding thread and waits for it; its exception is rethrown here.
  template <class R>
  R run(std::function<R()> fn) {
    auto task = std::make_shared<std::packaged_task<R()>>(std::move(fn));
    std::future<R> f = task->get_future();
    {
      std::unique_lock<std::mutex> lk(mu_);
      jobs_.push_back([task] { (*task)(); });
    }
    cv_.notify_one();
    return f.get();
  }

 private:
  void work() {
    for (;;) {
      std::function<void()> fn;
      {
        std::unique_lock<std::mutex> lk(mu_);
        cv_.wait(lk, [&] { return down_ || !jobs_.empty(); });
        if (jobs_.empty()) return;
        fn = std::move(jobs_.front());
        jobs_.pop_front();
      }
      fn();
    }
  }
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> jobs_;  // at most --max-clients: each holds a slot
  std::vector<std::thread> threads_;
  bool down_ = false;
};

// [SECTION] request fields

// JSON nested deeper than this is refused before it is parsed.
constexpr int kMaxJsonDepth = 32;

json parse_json_body(const std::string& body, const std::string& what) {
  int depth = 0;
  bool in_string = false, escaped = false;
  for (char ch : body) {
    if (in_string) {
      if (escaped)
        escaped = false;
      else if (ch == '\\')
        escaped = true;
      else if (ch == '"')
        in_string = false;
    } else if (ch == '"') {
      in_string = true;
    } else if (ch == '[' || ch == '{') {
      if (++depth > kMaxJsonDepth)
        throw HttpError{400, "bad_json",
                        what + ": nested deeper than " + std::to_string(kMaxJsonDepth) + " levels"};
    } else if (ch == ']' || ch == '}') {
      --depth;
    }
  }
  try {
    return json::parse(body);
  } catch (const json::exception& e) {
    throw HttpError{400, "bad_json", what + " is not valid JSON: " + e.what()};
  }
}

// Typed access to a request's fields (a JSON object, or the text parts of a multipart form), with
// the unknown ones refused so a misspelt option is an error rather than silently ignored.
class Fields {
 public:
  Fields(json j, std::string where) : j_(std::move(j)), where_(std::move(where)) {
    if (!j_.is_object()) throw HttpError{400, "bad_request", where_ + " must be a JSON object"};
  }
  void check_known(const std::set<std::string>& known) const {
    for (auto it = j_.begin(); it != j_.end(); ++it)
      if (!known.count(it.key()))
        throw HttpError{400, "unknown_field", where_ + ": unknown field '" + it.key().substr(0, 64) + "'"};
  }
  bool has(const std::string& k) const { return j_.contains(k) && !j_[k].is_null(); }
  std::string str(const std::string& k, const std::string& fallback, size_t max_len = 64) const {
    if (!has(k)) return fallback;
    if (!j_[k].is_string()) throw bad(k, "must be a string");
    const std::string s = j_[k].get<std::string>();
    if (s.size() > max_len) throw bad(k, "is longer than " + std::to_string(max_len) + " characters");
    return s;
  }
  double number(const std::string& k, double fallback, double lo, double hi) const {
    if (!has(k)) return fallback;
    double v = 0;
    if (j_[k].is_number()) {
      v = j_[k].get<double>();
    } else if (j_[k].is_string()) {  // multipart text parts
      const std::string s = j_[k].get<std::string>();
      char* end = nullptr;
      v = std::strtod(s.c_str(), &end);
      if (s.empty() || end != s.c_str() + s.size()) throw bad(k, "must be a number");
    } else {
      throw bad(k, "must be a number");
    }
    if (!std::isfinite(v) || v < lo || v > hi)
      throw bad(k, "must be in [" + trim_number(lo) + ", " + trim_number(hi) + "]");
    return v;
  }
  long integer(const std::string& k, long fallback, long lo, long hi) const {
    const double v = number(k, double(fallback), double(lo), double(hi));
    if (v != std::floor(v)) throw bad(k, "must be a whole number");
    return long(v);
  }
  bool boolean(const std::string& k, bool fallback) const {
    if (!has(k)) return fallback;
    if (j_[k].is_boolean()) return j_[k].get<bool>();
    if (j_[k].is_string() && (j_[k] == "true" || j_[k] == "false")) return j_[k] == "true";
    throw bad(k, "must be true or false");
  }
  HttpError bad(const std::string& k, const std::string& what) const {
    return {422, "bad_field", where_ + ": '" + k + "' " + what};
  }

 private:
  static std::string trim_number(double x) {
    char b[32];
    std::snprintf(b, sizeof b, "%g", x);
    return b;
  }
  json j_;
  std::string where_;
};

// [SECTION] output formats

enum class Format { kCurves, kCsv, kArkit, kLivelinkCsv };

Format parse_format(const std::string& s) {
  if (s == "curves" || s == "json") return Format::kCurves;
  if (s == "csv") return Format::kCsv;
  if (s == "arkit") return Format::kArkit;
  if (s == "livelink-csv") return Format::kLivelinkCsv;
  throw HttpError{422, "bad_field",
                  "format must be curves, csv, arkit or livelink-csv, got '" + s.substr(0, 32) + "'"};
}
const char* format_name(Format f) {
  switch (f) {
    case Format::kCurves:
      return "curves";
    case Format::kCsv:
      return "csv";
    case Format::kArkit:
      return "arkit";
    case Format::kLivelinkCsv:
      return "livelink-csv";
  }
  return "";
}

json columns(Format f) {
  json c = json::array();
  if (f == Format::kArkit) {
    for (const auto& n : render::livelink_value_columns()) c.push_back(n);
  } else {
    for (const auto& ci : kChannelTable) c.push_back(std::string(ci.name));
  }
  return c;
}

// Rows [first, first + n) of `curves` as JSON arrays, written by hand (compact, 6 significant digits).
void append_rows(std::string& out, const Curves& c, long from, long n, Format f, const render::AuMapping& m) {
  char buf[32];
  out += '[';
  for (long k = from; k < from + n; ++k) {
    if (k > from) out += ',';
    out += '[';
    auto put = [&](float x, bool first) {
      std::snprintf(buf, sizeof buf, first ? "%.6g" : ",%.6g", double(x));
      out += buf;
    };
    if (f == Format::kArkit) {
      const auto v = render::livelink_values(m, c, k);
      for (size_t i = 0; i < v.size(); ++i) put(v[i], i == 0);
    } else {
      for (int ch = 0; ch < kNumChannels; ++ch) put(c.values(k, ch), ch == 0);
    }
    out += ']';
  }
  out += ']';
}

std::string base64(std::string_view in) {
  static const char* t = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((in.size() + 2) / 3 * 4);
  size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    const uint32_t v =
        uint32_t(uint8_t(in[i])) << 16 | uint32_t(uint8_t(in[i + 1])) << 8 | uint8_t(in[i + 2]);
    for (int s = 18; s >= 0; s -= 6) out += t[(v >> s) & 63];
  }
  if (i + 1 == in.size()) {
    const uint32_t v = uint32_t(uint8_t(in[i])) << 16;
    out += t[(v >> 18) & 63], out += t[(v >> 12) & 63], out += "==";
  } else if (i + 2 == in.size()) {
    const uint32_t v = uint32_t(uint8_t(in[i])) << 16 | uint32_t(uint8_t(in[i + 1])) << 8;
    out += t[(v >> 18) & 63], out += t[(v >> 12) & 63], out += t[(v >> 6) & 63], out += '=';
  }
  return out;
}

json words_json(const Tier& words) {
  json w = json::array();
  for (const auto& iv : words.items)
    if (!is_silence_label(iv.label))
      w.push_back({{"start_s", iv.start_s}, {"end_s", iv.end_s}, {"word", iv.label}});
  return w;
}

long count_words(const Tier& words) {
  long n = 0;
  for (const auto& iv : words.items) n += !is_silence_label(iv.label);
  return n;
}

// [SECTION] a decoding job

// What one request asks to decode, everything checked and in memory.
struct Job {
  Audio audio;
  Tier words;
  std::unique_ptr<PrecomputedEmbeddings> vectors;  // else the server's table
  PredictOptions options;
  Format format = Format::kCurves;
  bool stream = false;
  std::optional<json> speech;   // /v1/say: the speech and the word timings (sent first)
  std::optional<Curves> truth;  // /v1/say with ground_truth: the SYNTHETIC rule-based curves
  clk::time_point deadline;
  std::atomic<bool> stop{false};
};

}  // namespace

// [SECTION] the server

struct Server::Impl {
  ServeOptions opt;
  std::optional<Predictor> model;
  std::optional<EmbeddingTable> table;
  std::string model_id;
  render::AuMapping mapping = render::default_mapping();
  httplib::Server http;
  std::unique_ptr<DecodePool> decoders;
  std::atomic<long> decoding{0};
  std::atomic<bool> stopping{false};
  int port = 0;

  // A decoding slot, released when the last copy goes (a stream holds it until it ends).
  struct Slot {
    explicit Slot(Impl* impl) : s(impl) {}
    Slot(const Slot&) = delete;
    Slot& operator=(const Slot&) = delete;
    ~Slot() { s->decoding.fetch_sub(1); }
    Impl* s;
  };
  std::shared_ptr<Slot> acquire() {
    const long n = decoding.fetch_add(1);
    if (stopping.load()) {
      decoding.fetch_sub(1);
      throw HttpError{503, "stopping", "the server is shutting down", 5};
    }
    if (n >= opt.max_clients) {
      decoding.fetch_sub(1);
      throw HttpError{503, "busy",
                      "the server is decoding " + std::to_string(opt.max_clients) +
                          " requests (--max-clients): retry later",
                      1};
    }
    return std::make_shared<Slot>(this);
  }

  void log(const std::string& line) const {
    if (opt.log) opt.log(line);
  }

  PredictOptions decoding_options(const Fields& f) const {
    const std::string mode = f.str("decoding", "default");
    PredictOptions p;
    if (mode == "default") {
      p = demo_predict_options(*model);
    } else if (mode == "expected") {
      p.utterance.expected = true;
    } else if (mode == "greedy") {
    } else if (mode == "sampled") {
      p = demo_predict_options();
    } else {
      throw f.bad("decoding",
                  "must be default, expected, greedy or sampled, got '" + mode.substr(0, 32) + "'");
    }
    if (mode == "sampled" || (mode == "default" && p.utterance.decode.sample)) {
      p.draws = int(f.integer("draws", p.draws, 1, 16));
      p.utterance.decode.temperature = float(f.number("temperature", 1.0, 0.01, 100.0));
      p.utterance.decode.seed = uint64_t(f.integer("sample_seed", 0, 0, 1L << 40));
    } else if (f.has("draws") || f.has("temperature") || f.has("sample_seed")) {
      throw f.bad("draws", "(and temperature, sample_seed) apply only to sampled decoding");
    }
    p.f0_ref_hz = f.number("f0_ref_hz", 0.0, 0.0, 2000.0);
    p.utterance.threads = 1;
    return p;
  }

  void check_model_field(const Fields& f) const {
    const std::string m = f.str("model", model_id, 128);
    if (m != model_id)
      throw HttpError{404, "unknown_model",
                      "no model '" + m + "' here: GET /v1/models lists '" + model_id + "'"};
  }

  void check_words(const Tier& words, const std::string& what) const {
    const long n = count_words(words);
    if (n > opt.max_words)
      throw HttpError{
          413, "too_many_words",
          what + " has " + std::to_string(n) + " words, the limit is " + std::to_string(opt.max_words)};
    if (n == 0) throw HttpError{422, "no_words", what + " holds no words"};
  }

  // [SECTION] /v1/predict
  std::shared_ptr<Job> predict_job(const httplib::Request& req) const {
    if (!req.is_multipart_form_data())
      throw HttpError{415, "unsupported_media_type",
                      "POST /v1/predict takes multipart/form-data with the parts 'audio' (WAV) and 'words' "
                      "(TextGrid or start_s,end_s,word CSV)"};
    const std::set<std::string> files = {"audio", "words", "vectors"};
    const std::set<std::string> known = {"tier",        "format",      "decoding",  "draws",
                                         "temperature", "sample_seed", "f0_ref_hz", "model"};
    json fields = json::object();
    for (const auto& [name, part] : req.files) {
      if (files.count(name)) continue;
      if (!known.count(name))
        throw HttpError{400, "unknown_field", "multipart: unknown part '" + name.substr(0, 64) + "'"};
      if (req.files.count(name) > 1)
        throw HttpError{400, "bad_request", "multipart: part '" + name + "' given twice"};
      fields[name] = part.content;
    }
    for (const auto& n : files)
      if (req.files.count(n) > 1)
        throw HttpError{400, "bad_request", "multipart: part '" + n + "' given twice"};
    const Fields f(fields, "multipart");
    check_model_field(f);
    auto job = std::make_shared<Job>();
    job->format = parse_format(f.str("format", "curves"));
    job->options = decoding_options(f);
    if (!req.has_file("audio"))
      throw HttpError{400, "missing_part", "multipart: the part 'audio' (a WAV file) is missing"};
    if (!req.has_file("words"))
      throw HttpError{400, "missing_part",
                      "multipart: the part 'words' (a TextGrid or words CSV) is missing"};
    // Uploads are named by their part, never by the client's file name: nothing here touches a path.
    const std::string& audio = req.get_file_value("audio").content;
    const std::string& words = req.get_file_value("words").content;
    try {
      AudioReadOptions ar;
      ar.max_duration_s = opt.max_audio_s;
      job->audio = decode_audio(audio, "audio", ar);
    } catch (const AudioTooLong& e) {
      throw HttpError{413, "audio_too_long", e.what()};
    }
    if (words.size() > opt.max_words_bytes)
      throw HttpError{413, "too_large",
                      "words: " + std::to_string(words.size()) + " bytes, the limit is " +
                          std::to_string(opt.max_words_bytes)};
    const std::string tier = f.str("tier", "words", 256);
    size_t lead = 0;
    if (words.compare(0, 3, "\xEF\xBB\xBF") == 0) lead = 3;
    if (words.compare(lead, 7, "start_s") == 0)
      job->words = parse_words_csv(words, "words");
    else
      job->words = find_tier(parse_textgrid(words, "words"), tier, "words");
    check_words(job->words, "words");
    const bool precomputed = model->config().text_embedding == "precomputed";
    if (req.has_file("vectors")) {
      job->vectors = std::make_unique<PrecomputedEmbeddings>(
          parse_npy_matrix(req.get_file_value("vectors").content, "vectors"), "vectors",
          count_words(job->words));
    } else if (precomputed) {
      throw HttpError{422, "missing_part", "the model reads per-word vectors: add the part 'vectors' (.npy)"};
    }
    return job;
  }

  // [SECTION] /v1/say
  std::shared_ptr<Job> say_job(const httplib::Request& req) const {
    if (req.body.size() > opt.max_json_bytes)
      throw HttpError{413, "too_large",
                      "POST /v1/say: a JSON body of " + std::to_string(req.body.size()) +
                          " bytes, the limit is " + std::to_string(opt.max_json_bytes)};
    const Fields f(parse_json_body(req.body, "POST /v1/say body"), "body");
    f.check_known({"text", "voice", "pitch", "rate", "range", "style", "speaker", "seed", "ground_truth",
                   "format", "decoding", "draws", "temperature", "sample_seed", "f0_ref_hz", "model"});
    check_model_field(f);
    if (!f.has("text")) throw HttpError{422, "bad_field", "body: 'text' (the sentence to speak) is missing"};
    const std::string text = f.str("text", "", opt.max_json_bytes);
    long n_words = 0;
    bool in_word = false;
    for (char ch : text) {
      const bool space = std::isspace(static_cast<unsigned char>(ch));
      n_words += !space && !in_word;
      in_word = !space;
    }
    if (n_words == 0) throw HttpError{422, "no_words", "body: 'text' holds no words"};
    if (n_words > opt.max_words)
      throw HttpError{413, "too_many_words",
                      "body: 'text' has " + std::to_string(n_words) + " words, the limit is " +
                          std::to_string(opt.max_words)};
    SayOptions so;
    try {
      so.voice = Voice::parse(f.str("voice", "en-us"));
    } catch (const Error& e) {
      throw f.bad("voice", std::string("is not a voice: ") + e.what());
    }
    so.voice.pitch = int(f.integer("pitch", 50, 0, 100));
    so.voice.rate = int(f.integer("rate", 175, 80, 450));
    so.voice.range = int(f.integer("range", 50, 0, 100));
    so.style = f.str("style", "neutral");
    so.speaker_seed = uint64_t(f.integer("speaker", 1, 0, 1L << 40));
    so.seed = uint64_t(f.integer("seed", 1, 0, 1L << 40));
    try {
      make_speaker(so.style, so.speaker_seed);
    } catch (const Error& e) {
      throw f.bad("style", e.what());
    }
    // espeak-ng speaks about `rate` words a minute: refuse what would exceed the audio limit.
    const double expected_s = double(n_words) * 60.0 / so.voice.rate;
    if (expected_s > opt.max_audio_s)
      throw HttpError{413, "audio_too_long",
                      "body: 'text' would take about " + std::to_string(long(expected_s)) +
                          " s to speak, the limit is " + std::to_string(long(opt.max_audio_s)) + " s"};
    auto job = std::make_shared<Job>();
    job->format = parse_format(f.str("format", "curves"));
    job->options = decoding_options(f);
    const bool truth = f.boolean("ground_truth", false);
    Speech sp;
    if (truth) {
      Utterance u = synthesize_utterance(text, so);
      job->truth = u.truth.curves;
      sp = std::move(u.speech);
    } else {
      sp = synthesize(text, so.voice, so.synth);
    }
    if (sp.audio.duration_s() > opt.max_audio_s)
      throw HttpError{413, "audio_too_long",
                      "the speech lasts " + std::to_string(long(sp.audio.duration_s())) +
                          " s, the limit is " + std::to_string(long(opt.max_audio_s)) + " s"};
    job->words = Tier{"words", false, sp.words};
    check_words(job->words, "the spoken text");
    job->speech = json{{"sample_rate", sp.audio.sample_rate},
                       {"duration_s", sp.audio.duration_s()},
                       {"voice", so.voice.spec()},
                       {"wav_base64", base64(wav_bytes(sp.audio))},
                       {"words", words_json(job->words)}};
    job->audio = std::move(sp.audio);
    return job;
  }

  // [SECTION] decoding and the response
  json header(const Job& job) const {
    return {{"model", model_id},
            {"arch", model->arch()},
            {"fps", model->config().fps},
            {"format", format_name(job.format)},
            {"columns", columns(job.format)},
            {"duration_s", job.audio.duration_s()}};
  }

  // On a decoding thread; the caller (a connection thread) holds a slot and waits.
  Curves decode(Job& job, const FrameSink& sink) const {
    Progress pr;
    pr.stop = &job.stop;
    pr.report = [&job](long, long, std::string_view) {
      if (clk::now() > job.deadline) job.stop.store(true);
    };
    const WordEmbeddings& emb = job.vectors ? static_cast<const WordEmbeddings&>(*job.vectors) : *table;
    try {
      return decoders->run<Curves>(
          [&] { return predict_curves_streamed(*model, job.audio, job.words, emb, job.options, sink, pr); });
    } catch (const Interrupted&) {
      throw HttpError{504, "timeout",
                      "decoding took longer than the limit of " +
                          std::to_string(long(opt.request_timeout_s)) + " s (--timeout)"};
    }
  }

  std::string whole_response(Job& job, const Curves& c, double ms) const {
    if (!job.speech && job.format == Format::kCsv) return curves_csv_text(c);
    if (!job.speech && job.format == Format::kLivelinkCsv) return render::livelink_csv_text(mapping, c);
    json h = header(job);
    h["frames"] = c.frames();
    h["decode_ms"] = std::round(ms * 10) / 10;
    std::string body;
    if (job.format == Format::kCsv) {
      h["csv"] = curves_csv_text(c);
    } else if (job.format == Format::kLivelinkCsv) {
      h["csv"] = render::livelink_csv_text(mapping, c);
    } else {
      h["values"] = nullptr;  // placeholder, replaced by the rows written by hand below
    }
    json top;
    if (job.speech) {
      top = {{"speech", *job.speech}, {"prediction", h}};
      if (job.truth) {
        json t = {{"synthetic", true}, {"source", job.truth->source}, {"fps", job.truth->fps}};
        t["values"] = nullptr;
        top["ground_truth_synthetic"] = t;
      }
    } else {
      top = h;
    }
    std::string s = top.dump();
    // Splice the rows in where the placeholders are (the prediction's first, then the truth's).
    auto splice = [&](const Curves& cv, Format f) {
      const auto at = s.find("\"values\":null");
      if (at == std::string::npos) return;
      std::string rows;
      append_rows(rows, cv, 0, cv.frames(), f, mapping);
      s.replace(at, 13, "\"values\":" + rows);
    };
    if (job.format == Format::kCurves || job.format == Format::kArkit) splice(c, job.format);
    if (job.truth) splice(*job.truth, Format::kCurves);
    return s + "\n";
  }

  void handle_decode(const httplib::Request& req, httplib::Response& res, bool say) {
    const auto t0 = clk::now();
    const bool stream = req.get_header_value("Accept").find("application/x-ndjson") != std::string::npos;
    // The slot first: a busy server answers 503 before reading uploads or synthesising speech.
    std::shared_ptr<Slot> slot = acquire();
    std::shared_ptr<Job> job = say ? say_job(req) : predict_job(req);
    job->stream = stream;
    job->deadline = t0 + std::chrono::milliseconds(long(opt.request_timeout_s * 1000));
    const bool csv = job->format == Format::kCsv || job->format == Format::kLivelinkCsv;
    if (!stream) {
      const Curves c = decode(*job, {});
      const double ms = std::chrono::duration<double, std::milli>(clk::now() - t0).count();
      // Sent through a provider that holds the slot until the answer is written (stop() waits for it).
      auto body = std::make_shared<const std::string>(whole_response(*job, c, ms));
      res.set_content_provider(body->size(), csv && !say ? "text/csv" : "application/json",
                               [body, slot](size_t offset, size_t length, httplib::DataSink& sink) mutable {
                                 // Released before the last bytes go: a client that has its answer
                                 // never finds its own request still holding a slot.
                                 if (offset + length >= body->size()) slot.reset();
                                 return sink.write(body->data() + offset, length);
                               });
      return;
    }
    if (csv) throw HttpError{422, "bad_field", "a stream sends JSON frames: format must be curves or arkit"};
    res.set_header("Cache-Control", "no-store");
    res.set_chunked_content_provider("application/x-ndjson", [this, job, slot, t0](
                                                                 size_t, httplib::DataSink& sink) mutable {
      // The slot goes when the stream has ended, however it ends.
      struct Release {
        std::shared_ptr<Slot>& s;
        ~Release() { s.reset(); }
      } release{slot};
      auto send = [&](const std::string& line) {
        if (!sink.write(line.data(), line.size())) throw ClientGone{};
      };
      try {
        if (job->speech) send(json{{"type", "speech"}, {"speech", *job->speech}}.dump() + "\n");
        json h = header(*job);
        h["type"] = "start";
        send(h.dump() + "\n");
        const Curves c = decode(*job, [&](long first, const Curves& chunk) {
          std::string line = "{\"type\":\"frames\",\"first\":" + std::to_string(first) + ",\"values\":";
          append_rows(line, chunk, 0, chunk.frames(), job->format, mapping);
          line += "}\n";
          send(line);
        });
        if (job->truth) {
          std::string line = "{\"type\":\"ground_truth_synthetic\",\"synthetic\":true,\"values\":";
          append_rows(line, *job->truth, 0, job->truth->frames(), Format::kCurves, mapping);
          send(line + "}\n");
        }
        const double ms = std::chrono::duration<double, std::milli>(clk::now() - t0).count();
        const std::string end =
            json{{"type", "end"}, {"frames", c.frames()}, {"decode_ms", std::round(ms * 10) / 10}}.dump() +
            "\n";
        slot.reset();  // before the last line, as for a whole answer
        send(end);
        sink.done();
      } catch (const ClientGone&) {
        return false;
      } catch (const HttpError& e) {
        const std::string line =
            json{{"type", "error"}, {"error", {{"code", e.code}, {"message", e.message}}}}.dump() + "\n";
        slot.reset();
        sink.write(line.data(), line.size());
        sink.done();
      } catch (const std::exception& e) {
        const std::string line =
            json{{"type", "error"}, {"error", {{"code", "unprocessable"}, {"message", e.what()}}}}.dump() +
            "\n";
        slot.reset();
        sink.write(line.data(), line.size());
        sink.done();
      }
      return true;
    });
  }

  // Runs a handler, turning every refusal and error into one JSON error response.
  template <class F>
  void guarded(httplib::Response& res, F&& f) {
    try {
      f();
    } catch (const HttpError& e) {
      set_error(res, e.status, e.code, e.message);
      if (e.retry_after_s > 0) res.set_header("Retry-After", std::to_string(e.retry_after_s));
    } catch (const FileError& e) {
      set_error(res, 422, "unprocessable", e.what());
    } catch (const Error& e) {
      set_error(res, 422, "unprocessable", e.what());
    } catch (const UsageError& e) {
      set_error(res, 422, "unprocessable", e.what());
    } catch (const std::bad_alloc&) {
      set_error(res, 503, "out_of_memory", "the server ran out of memory for this request");
    } catch (const std::exception& e) {
      set_error(res, 500, "internal", e.what());
    }
  }

  json model_json() const {
    const ModelConfig& c = model->config();
    const PredictOptions d = demo_predict_options(*model);
    json ext = json::array();
    for (const auto& e : c.extensions) ext.push_back(e);
    return {{"id", model_id},
            {"file", opt.model.filename().string()},
            {"format", model->format()},
            {"arch", model->arch()},
            {"fps", c.fps},
            {"bins", c.bins},
            {"extensions", ext},
            {"text_embedding", c.text_embedding},
            {"default_decoding", d.utterance.expected        ? "expected"
                                 : d.utterance.decode.sample ? "mean of " + std::to_string(d.draws) + " draws"
                                                             : "greedy"},
            {"channels", columns(Format::kCurves)}};
  }

  void routes() {
    auto json_reply = [](httplib::Response& res, const json& j) {
      res.set_content(j.dump() + "\n", "application/json");
    };
    http.Get("/v1/health", [this, json_reply](const httplib::Request&, httplib::Response& res) {
      json_reply(res, {{"status", stopping ? "stopping" : "ok"},
                       {"version", upperface::version()},
                       {"model", model_id},
                       {"decoding", decoding.load()},
                       {"max_clients", opt.max_clients}});
    });
    http.Get("/v1/models", [this, json_reply](const httplib::Request&, httplib::Response& res) {
      json_reply(res, {{"models", json::array({model_json()})}});
    });
    http.Post("/v1/predict", [this](const httplib::Request& req, httplib::Response& res) {
      guarded(res, [&] { handle_decode(req, res, false); });
    });
    http.Post("/v1/say", [this](const httplib::Request& req, httplib::Response& res) {
      guarded(res, [&] { handle_decode(req, res, true); });
    });
    const auto wrong_method = [](const char* allowed) {
      return [allowed](const httplib::Request& req, httplib::Response& res) {
        set_error(res, 405, "method_not_allowed", req.method + " " + req.path + ": use " + allowed);
        res.set_header("Allow", allowed);
      };
    };
    for (const char* p : {"/v1/predict", "/v1/say"}) {
      http.Get(p, wrong_method("POST"));
      http.Put(p, wrong_method("POST"));
      http.Delete(p, wrong_method("POST"));
    }
    for (const char* p : {"/v1/health", "/v1/models"}) {
      http.Post(p, wrong_method("GET"));
      http.Put(p, wrong_method("GET"));
      http.Delete(p, wrong_method("GET"));
    }
  }
};

bool is_loopback(const std::string& host) {
  return host == "localhost" || host == "::1" || host == "[::1]" || host.rfind("127.", 0) == 0;
}

std::string read_token_file(const fs::path& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw FileError(path, "no such file (the bearer token, --token-file)");
  if (fs::file_size(path, ec) > 4096) throw FileError(path, "is larger than 4 KB: not a token file");
  FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) throw FileError(path, "cannot be read");
  std::string s(4096, '\0');
  s.resize(std::fread(s.data(), 1, s.size(), f));
  std::fclose(f);
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ' || s.back() == '\t'))
    s.pop_back();
  if (s.size() < 16) throw FileError(path, "the token must be at least 16 characters on one line");
  for (char ch : s)
    if (ch <= ' ' || ch > '~')
      throw FileError(path, "the token must be printable ASCII without spaces, on one line");
  return s;
}

Server::Server(ServeOptions options) : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.opt = std::move(options);
  ServeOptions& o = s.opt;
  if (!is_loopback(o.host) && o.token.empty())
    throw UsageError("binding " + o.host +
                     " (not loopback) needs --token-file: every request must then carry "
                     "'Authorization: Bearer TOKEN'");
  if (o.port < 0 || o.port > 65535) throw UsageError("--port must be 0..65535");
  if (o.max_clients < 1 || o.max_clients > 256) throw UsageError("--max-clients must be 1..256");
  if (!(o.request_timeout_s > 0)) throw UsageError("--timeout must be > 0 seconds");
  s.model.emplace(Predictor::load(o.model));
  s.model_id = o.model.stem().string();
  if (s.model->config().text_embedding != "precomputed") {
    s.table.emplace(load_builtin_embeddings(o.assets));
    s.model->check_embeddings(*s.table, o.model.string());
  }
  s.decoders = std::make_unique<DecodePool>(o.max_clients);
  const int threads = o.connection_threads > 0 ? o.connection_threads : 4 * o.max_clients + 8;
  const int waiting = o.max_waiting_connections;
  s.http.new_task_queue = [threads, waiting] { return new BoundedPool(threads, waiting); };
  s.http.set_payload_max_length(o.max_body_bytes);
  s.http.set_read_timeout(o.io_timeout_s, 0);
  s.http.set_write_timeout(o.io_timeout_s, 0);
  s.http.set_keep_alive_timeout(5);
  s.http.set_keep_alive_max_count(100);
  s.http.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    Impl& m = *impl_;
    if (t_overflow) {
      set_error(res, 503, "busy", "every connection thread is busy and the queue is full: retry later");
      res.set_header("Retry-After", "1");
      res.set_header("Connection", "close");
      return httplib::Server::HandlerResponse::Handled;
    }
    if (!m.opt.token.empty()) {
      const std::string want = "Bearer " + m.opt.token;
      const std::string got = req.get_header_value("Authorization");
      // Compared in time independent of where they differ.
      unsigned diff = got.size() == want.size() ? 0u : 1u;
      for (size_t i = 0; i < want.size(); ++i) diff |= unsigned(i < got.size() ? got[i] ^ want[i] : 1);
      if (diff != 0) {
        set_error(res, 401, "unauthorized",
                  got.empty() ? "this server needs 'Authorization: Bearer TOKEN'" : "wrong bearer token");
        res.set_header("WWW-Authenticate", "Bearer");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });
  s.http.set_error_handler(
      httplib::Server::HandlerWithResponse([](const httplib::Request& req, httplib::Response& res) {
        if (!res.body.empty()) return httplib::Server::HandlerResponse::Unhandled;
        std::string msg;
        if (res.status == 404)
          msg = "no such endpoint: " + req.method + " " + req.path.substr(0, 128) +
                " (endpoints: GET /v1/health, GET /v1/models, POST /v1/predict, POST /v1/say)";
        else if (res.status == 413)
          msg = "the request body is larger than the limit";
        else if (res.status == 400)
          msg = "malformed request (bad HTTP, a truncated or malformed multipart body, or a bad header)";
        else
          msg = "HTTP " + std::to_string(res.status);
        set_error(res, res.status, status_code_name(res.status), msg);
        return httplib::Server::HandlerResponse::Handled;
      }));
  s.http.set_logger([this](const httplib::Request& req, const httplib::Response& res) {
    impl_->log(req.method + " " + req.path.substr(0, 128) + " " + std::to_string(res.status) + " " +
               req.remote_addr);
  });
  s.routes();
}

Server::~Server() = default;

int Server::bind() {
  Impl& s = *impl_;
  const int p = s.opt.port == 0                               ? s.http.bind_to_any_port(s.opt.host)
                : s.http.bind_to_port(s.opt.host, s.opt.port) ? s.opt.port
                                                              : -1;
  if (p <= 0)
    throw Error("cannot listen on " + s.opt.host + ":" + std::to_string(s.opt.port) +
                " (address in use, or not an address of this machine)");
  s.port = p;
  return p;
}

void Server::run() {
  Impl& s = *impl_;
  s.log("serving " + s.model_id + " on http://" + s.opt.host + ":" + std::to_string(s.port));
  s.http.listen_after_bind();
  s.log("stopped");
}

void Server::stop() {
  // New decodings are refused (503) from here; the ones in flight run to the end of their answer
  // (each is bounded by the decoding and write timeouts), then the listener closes.
  impl_->stopping = true;
  while (impl_->decoding.load() > 0) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  impl_->http.stop();
}

int Server::port() const { return impl_->port; }
long Server::in_flight() const { return impl_->decoding.load(); }

}  // namespace upperface::serve
