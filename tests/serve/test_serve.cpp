// `upperface serve` in-process on a free port, through cpp-httplib's client: every endpoint, every
// output format, the stream, and every refusal (bad and hostile requests, limits, tokens, busy).
#include <doctest/doctest.h>

#include <Eigen/Core>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "serve.hpp"
#include "serve_client.hpp"
#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/model/predictor.hpp"
#include "upperface/render/interchange.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/synth.hpp"
#include "upperface/text/embedding_table.hpp"
#include "upperface/text/precomputed_embeddings.hpp"

using namespace upperface;
using json = nlohmann::json;
namespace fs = std::filesystem;

namespace {

const fs::path kAssets = fs::path(UPPERFACE_SOURCE_DIR) / "assets";

struct Spoken {
  Audio audio;
  Tier words;
  std::string wav, textgrid, csv;
};
const Spoken& speech() {
  static const Spoken s = [] {
    auto sp = synthesize(
        "Author of the danger trail, Philip Steels, etc. For the twentieth time that evening "
        "the two men shook hands.",
        Voice::parse("en-us"));
    Spoken r{sp.audio, Tier{"words", false, sp.words}, wav_bytes(sp.audio), "", ""};
    TextGrid g;
    g.xmax = sp.audio.duration_s();
    g.tiers.push_back(r.words);
    r.textgrid = textgrid_text(g);
    r.csv = words_csv_text(r.words);
    return r;
  }();
  return s;
}

// A server on a free loopback port, serving from a thread for the test's lifetime.
struct Running {
  std::unique_ptr<serve::Server> server;
  std::thread thread;
  std::unique_ptr<httplib::Client> cli;
  explicit Running(serve::ServeOptions o = {}) {
    o.port = 0;
    if (o.model.empty()) o.model = kAssets / "model.safetensors";
    o.assets = kAssets;
    server = std::make_unique<serve::Server>(o);
    const int port = server->bind();
    thread = std::thread([this] { server->run(); });
    cli = std::make_unique<httplib::Client>("127.0.0.1", port);
    cli->set_read_timeout(60, 0);
  }
  ~Running() {
    server->stop();
    thread.join();
  }
  serve::Reply predict(const std::vector<serve::Part>& parts, const httplib::Headers& h = {}) {
    return serve::post(*cli, "/v1/predict", serve::multipart_body(parts), serve::multipart_type(), h);
  }
  serve::Reply say(const json& body, const httplib::Headers& h = {}) {
    return serve::post(*cli, "/v1/say", body.dump(), "application/json", h);
  }
};

std::vector<serve::Part> upload(const std::vector<serve::Part>& extra = {}) {
  const auto& s = speech();
  std::vector<serve::Part> p = {{"audio", s.wav, "speech.wav", "audio/wav"},
                                {"words", s.textgrid, "speech.TextGrid", "text/plain"}};
  p.insert(p.end(), extra.begin(), extra.end());
  return p;
}

// The error body's code, checking its shape.
std::string error_code(const serve::Reply& r) {
  const json j = json::parse(r.body);
  REQUIRE(j.contains("error"));
  CHECK(j["error"]["message"].get<std::string>().size() > 5);
  return j["error"]["code"].get<std::string>();
}

std::vector<json> lines(const std::string& body) {
  std::vector<json> out;
  std::istringstream in(body);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) out.push_back(json::parse(line));
  return out;
}

// What the same model predicts in process, as the server decodes by default.
const Curves& reference() {
  static const Curves c = [] {
    Eigen::setNbThreads(1);
    const Predictor p = Predictor::load(kAssets / "model.safetensors");
    const EmbeddingTable t = load_builtin_embeddings(kAssets);
    return predict_curves(p, speech().audio, speech().words, t, demo_predict_options(p));
  }();
  return c;
}

void check_values(const json& values, const Curves& want) {
  REQUIRE(values.size() == size_t(want.frames()));
  double worst = 0;
  for (long k = 0; k < want.frames(); ++k) {
    REQUIRE(values[size_t(k)].size() == size_t(kNumChannels));
    for (int c = 0; c < kNumChannels; ++c)
      worst = std::max(worst, std::abs(values[size_t(k)][size_t(c)].get<double>() - want.values(k, c)));
  }
  CHECK(worst < 1e-4);  // printed with 6 significant digits
}

}  // namespace

TEST_CASE("serve: health and models") {
  Running s;
  auto h = s.cli->Get("/v1/health");
  REQUIRE(h);
  CHECK(h->status == 200);
  const json j = json::parse(h->body);
  CHECK(j["status"] == "ok");
  CHECK(j["model"] == "model");
  CHECK(j["max_clients"] == 2);
  auto m = s.cli->Get("/v1/models");
  REQUIRE(m);
  CHECK(m->status == 200);
  const json mj = json::parse(m->body);
  REQUIRE(mj["models"].size() == 1);
  CHECK(mj["models"][0]["id"] == "model");
  CHECK(mj["models"][0]["arch"] == "transformer");
  CHECK(mj["models"][0]["fps"] == 24.0);
  CHECK(mj["models"][0]["default_decoding"] == "expected");
  CHECK(mj["models"][0]["file"] == "model.safetensors");  // a name, never the server's path
}

TEST_CASE("serve: predict answers the curves as JSON, CSV, ARKit weights and Live Link CSV") {
  Running s;
  const Curves& want = reference();
  SUBCASE("curves JSON, from a TextGrid and from a words CSV") {
    for (const std::string& words : {speech().textgrid, speech().csv}) {
      const auto r = s.predict({{"audio", speech().wav, "a.wav", "audio/wav"}, {"words", words, "w", ""}});
      REQUIRE(r.status == 200);
      CHECK(r.content_type == "application/json");
      const json j = json::parse(r.body);
      CHECK(j["fps"] == 24.0);
      CHECK(j["frames"] == want.frames());
      CHECK(j["columns"][0] == "AU01");
      CHECK(j["columns"][8] == "RZ");
      check_values(j["values"], want);
    }
  }
  SUBCASE("csv: OpenFace columns, one row per frame") {
    const auto r = s.predict(upload({{"format", "csv", "", ""}}));
    REQUIRE(r.status == 200);
    CHECK(r.content_type == "text/csv");
    const fs::path p = test::scratch("serve_csv") / "pred.csv";
    std::ofstream(p) << r.body;
    const Curves c = read_curves_csv(p);
    REQUIRE(c.frames() == want.frames());
    CHECK((c.values - want.values).cwiseAbs().maxCoeff() < 1e-4f);
  }
  SUBCASE("arkit: the Live Link Face columns through the AU mapping") {
    const auto r = s.predict(upload({{"format", "arkit", "", ""}}));
    REQUIRE(r.status == 200);
    const json j = json::parse(r.body);
    const auto cols = render::livelink_value_columns();
    REQUIRE(j["columns"].size() == cols.size());
    CHECK(j["columns"][0] == cols[0]);
    REQUIRE(j["values"].size() == size_t(want.frames()));
    const auto m = render::default_mapping();
    for (long k = 0; k < want.frames(); k += 9) {
      const auto v = render::livelink_values(m, want, k);
      for (size_t i = 0; i < v.size(); ++i)
        CHECK(j["values"][size_t(k)][i].get<double>() == doctest::Approx(v[i]).epsilon(1e-4));
    }
    size_t pitch = 0;
    while (cols[pitch] != "HeadPitch") ++pitch;
    CHECK(j["values"][20][pitch].get<double>() == doctest::Approx(want.at(20, Channel::RX)).epsilon(1e-4));
  }
  SUBCASE("livelink-csv") {
    const auto r = s.predict(upload({{"format", "livelink-csv", "", ""}}));
    REQUIRE(r.status == 200);
    CHECK(r.body.rfind("Timecode,BlendShapeCount,EyeBlinkLeft", 0) == 0);
    CHECK(std::count(r.body.begin(), r.body.end(), '\n') == want.frames() + 1);
  }
  SUBCASE("greedy and sampled decodings are other curves; the same seed gives the same curves") {
    const auto g = s.predict(upload({{"decoding", "greedy", "", ""}}));
    const auto a = s.predict(upload({{"decoding", "sampled", "", ""}, {"draws", "2", "", ""}}));
    const auto b = s.predict(upload({{"decoding", "sampled", "", ""}, {"draws", "2", "", ""}}));
    REQUIRE(g.status == 200);
    REQUIRE(a.status == 200);
    REQUIRE(b.status == 200);
    CHECK(json::parse(a.body)["values"] == json::parse(b.body)["values"]);
    CHECK(json::parse(a.body)["values"] != json::parse(g.body)["values"]);
  }
}

TEST_CASE("serve: a stream sends the frames IPU by IPU, in order, the same as the whole answer") {
  Running s;
  const auto r = s.predict(upload(), {{"Accept", "application/x-ndjson"}});
  REQUIRE(r.status == 200);
  CHECK(r.content_type == "application/x-ndjson");
  const auto ls = lines(r.body);
  REQUIRE(ls.size() >= 4);
  CHECK(ls.front()["type"] == "start");
  CHECK(ls.front()["fps"] == 24.0);
  CHECK(ls.back()["type"] == "end");
  json values = json::array();
  int chunks = 0;
  for (size_t i = 1; i + 1 < ls.size(); ++i) {
    REQUIRE(ls[i]["type"] == "frames");
    CHECK(ls[i]["first"] == values.size());
    for (const auto& row : ls[i]["values"]) values.push_back(row);
    ++chunks;
  }
  CHECK(chunks >= 3);  // two IPUs at least, then the ease back to rest
  CHECK(ls.back()["frames"] == values.size());
  check_values(values, reference());
  CHECK(r.first_frame_ms >= 0);
  CHECK(r.first_frame_ms <= r.total_ms);

  SUBCASE("arkit frames stream too; CSV cannot") {
    const auto a = s.predict(upload({{"format", "arkit", "", ""}}), {{"Accept", "application/x-ndjson"}});
    REQUIRE(a.status == 200);
    CHECK(lines(a.body)[1]["values"][0].size() == size_t(render::kLivelinkValues));
    const auto c = s.predict(upload({{"format", "csv", "", ""}}), {{"Accept", "application/x-ndjson"}});
    CHECK(c.status == 422);
  }
}

TEST_CASE("serve: say speaks the text and answers the speech, the word timings and the curves") {
  Running s;
  SUBCASE("whole") {
    const auto r =
        s.say({{"text", "Hello there, this is a test."}, {"voice", "en-gb"}, {"ground_truth", true}});
    REQUIRE(r.status == 200);
    const json j = json::parse(r.body);
    const auto& sp = j["speech"];
    CHECK(sp["sample_rate"] == kSynthSampleRate);
    CHECK(sp["voice"] == "en-gb");
    REQUIRE(sp["words"].size() == 6);
    CHECK(sp["words"][0]["word"] == "Hello");
    // The WAV decodes back to the stated duration.
    const std::string b64 = sp["wav_base64"];
    std::string wav;
    auto val = [](char ch) -> int {
      if (ch >= 'A' && ch <= 'Z') return ch - 'A';
      if (ch >= 'a' && ch <= 'z') return ch - 'a' + 26;
      if (ch >= '0' && ch <= '9') return ch - '0' + 52;
      return ch == '+' ? 62 : ch == '/' ? 63 : -1;
    };
    uint32_t acc = 0;
    int bits = 0;
    for (char ch : b64) {
      if (val(ch) < 0) continue;
      acc = acc << 6 | uint32_t(val(ch)), bits += 6;
      if (bits >= 8) wav += char((acc >> (bits - 8)) & 0xff), bits -= 8;
    }
    const Audio a = decode_audio(wav, "say.wav");
    CHECK(a.duration_s() == doctest::Approx(sp["duration_s"].get<double>()).epsilon(1e-6));
    const auto& pr = j["prediction"];
    CHECK(pr["frames"] == long(std::ceil(a.duration_s() * 24 - 1e-9)));
    CHECK(pr["values"].size() == pr["frames"]);
    CHECK(j["ground_truth_synthetic"]["synthetic"] == true);
  }
  SUBCASE("streamed: the speech first, then the frames") {
    const auto r = s.say({{"text", "Hello there. How are you today?"}}, {{"Accept", "application/x-ndjson"}});
    REQUIRE(r.status == 200);
    const auto ls = lines(r.body);
    REQUIRE(ls.size() >= 4);
    CHECK(ls[0]["type"] == "speech");
    CHECK(ls[0]["speech"]["words"].size() == 6);
    CHECK(ls[1]["type"] == "start");
    CHECK(ls[2]["type"] == "frames");
    CHECK(ls.back()["type"] == "end");
  }
}

TEST_CASE("serve: bad and hostile requests get one clear error each") {
  Running s;
  const auto& sp = speech();
  SUBCASE("malformed, nested, unknown and missing JSON") {
    auto r = serve::post(*s.cli, "/v1/say", "{\"text\": \"hi", "application/json");
    CHECK(r.status == 400);
    CHECK(error_code(r) == "bad_json");
    r = serve::post(*s.cli, "/v1/say", std::string(100000, '[') + std::string(100000, ']'),
                    "application/json");
    CHECK(r.status == 400);
    CHECK(error_code(r) == "bad_json");
    r = s.say({{"text", "hello"}, {"voice_file", "/etc/passwd"}});
    CHECK(r.status == 400);
    CHECK(error_code(r) == "unknown_field");
    r = s.say({{"voice", "en-us"}});
    CHECK(r.status == 422);
    r = s.say(json::array({1, 2}));
    CHECK(r.status == 400);
    r = s.say({{"text", 42}});
    CHECK(r.status == 422);
  }
  SUBCASE("huge counts and out-of-range values") {
    auto r = s.say({{"text", "hello"}, {"rate", 1e12}});
    CHECK(r.status == 422);
    CHECK(error_code(r) == "bad_field");
    r = s.predict(upload({{"decoding", "sampled", "", ""}, {"draws", "1000000000000", "", ""}}));
    CHECK(r.status == 422);
    r = s.predict(upload({{"draws", "3", "", ""}}));  // draws without sampling
    CHECK(r.status == 422);
    std::string tg = sp.textgrid;
    const auto at = tg.find("intervals: size = ");
    REQUIRE(at != std::string::npos);
    tg.replace(at, tg.find('\n', at) - at, "intervals: size = 999999999999");
    r = s.predict({{"audio", sp.wav, "a.wav", ""}, {"words", tg, "w.TextGrid", ""}});
    CHECK(r.status == 422);
    const std::string npy_header =
        "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999999999, 100), }";
    std::string npy = "\x93NUMPY";
    npy += char(1), npy += char(0), npy += char(npy_header.size() + 1), npy += char(0);
    npy += npy_header + "\n";
    r = s.predict(upload({{"vectors", npy, "v.npy", ""}}));
    CHECK(r.status == 422);
    CHECK(r.body.find("vectors") != std::string::npos);
  }
  SUBCASE("a WAV whose header lies, audio that is not audio") {
    std::string wav = sp.wav.substr(0, sp.wav.size() / 2);  // the data chunk promises twice as much
    auto r = s.predict({{"audio", wav, "a.wav", ""}, {"words", sp.textgrid, "w", ""}});
    CHECK(r.status == 422);
    CHECK(r.body.find("truncated") != std::string::npos);
    r = s.predict({{"audio", "RIFF\xff\xff\xff\x7fWAVEfmt ", "a.wav", ""}, {"words", sp.textgrid, "w", ""}});
    CHECK(r.status == 422);
    r = s.predict({{"audio", "", "a.wav", ""}, {"words", sp.textgrid, "w", ""}});
    CHECK(r.status == 422);
  }
  SUBCASE("truncated and malformed multipart, missing and unknown parts, the wrong media type") {
    const std::string body = serve::multipart_body(upload());
    auto r = serve::post(*s.cli, "/v1/predict", body.substr(0, body.size() - 200), serve::multipart_type());
    CHECK(r.status == 400);
    CHECK(error_code(r) == "bad_request");
    r = serve::post(*s.cli, "/v1/predict", body, "multipart/form-data; boundary=another");
    CHECK(r.status == 400);
    r = s.predict({{"audio", sp.wav, "a.wav", ""}});
    CHECK(r.status == 400);
    CHECK(error_code(r) == "missing_part");
    r = s.predict(upload({{"path", "/etc/passwd", "", ""}}));
    CHECK(r.status == 400);
    CHECK(error_code(r) == "unknown_field");
    r = serve::post(*s.cli, "/v1/predict", "{}", "application/json");
    CHECK(r.status == 415);
    r = s.predict({{"audio", sp.wav, "a.wav", ""}, {"words", "not a textgrid", "w", ""}});
    CHECK(r.status == 422);
  }
  SUBCASE("path-like names are never opened: they name nothing or are refused") {
    // The client's file names are ignored: the upload is read from the request itself.
    auto r = s.predict(
        {{"audio", sp.wav, "../../../../etc/passwd", ""}, {"words", sp.textgrid, "/etc/shadow", ""}});
    CHECK(r.status == 200);
    r = s.predict(upload({{"model", "/etc/passwd", "", ""}}));
    CHECK(r.status == 404);
    CHECK(error_code(r) == "unknown_model");
    r = s.predict(upload({{"tier", "../../etc/passwd", "", ""}}));
    CHECK(r.status == 422);
    r = s.say({{"text", "hello"}, {"voice", "../../../../etc/passwd"}});
    CHECK(r.status == 422);
    CHECK(r.body.find("voice") != std::string::npos);
    r = s.say({{"text", "hello"}, {"model", "../assets/transformer-ar.safetensors"}});
    CHECK(r.status == 404);
  }
  SUBCASE("unknown endpoints and methods") {
    auto g = s.cli->Get("/v1/../../etc/passwd");
    REQUIRE(g);
    CHECK((g->status == 404 || g->status == 400));
    g = s.cli->Get("/v1/say");
    REQUIRE(g);
    CHECK(g->status == 405);
    auto p = s.cli->Post("/v1/health", "", "text/plain");
    REQUIRE(p);
    CHECK(p->status == 405);
  }
}

TEST_CASE("serve: limits on the body, the audio, the words and the decoding time") {
  serve::ServeOptions o;
  o.max_body_bytes = 400 * 1024;
  o.max_json_bytes = 2048;
  o.max_audio_s = 3.0;
  o.max_words = 8;
  Running s(o);
  const auto& sp = speech();
  auto r = s.predict(upload({{"pad", std::string(500 * 1024, 'x'), "", ""}}));
  CHECK(r.status == 413);
  CHECK(error_code(r) == "too_large");
  r = s.say({{"text", std::string(3000, 'a')}});
  CHECK(r.status == 413);
  r = s.predict(upload());
  CHECK(r.status == 413);  // 6 s of audio
  CHECK(error_code(r) == "audio_too_long");
  Audio shortened = sp.audio;
  shortened.samples.resize(size_t(2.5 * sp.audio.sample_rate));
  r = s.predict({{"audio", wav_bytes(shortened), "a.wav", ""}, {"words", sp.textgrid, "w", ""}});
  CHECK(r.status == 413);  // 2.5 s, but 16 words
  CHECK(error_code(r) == "too_many_words");
  r = s.say({{"text", "one two three four five six seven eight nine ten"}});
  CHECK(r.status == 413);
  CHECK(error_code(r) == "too_many_words");

  serve::ServeOptions quick;
  quick.request_timeout_s = 1e-6;
  Running t(quick);
  r = t.predict(upload());
  CHECK(r.status == 504);
  CHECK(error_code(r) == "timeout");
}

TEST_CASE("serve: a bearer token guards every endpoint, and other addresses need one") {
  serve::ServeOptions o;
  o.token = "s3cret-token-0123456789";
  Running s(o);
  auto h = s.cli->Get("/v1/health");
  REQUIRE(h);
  CHECK(h->status == 401);
  CHECK(h->get_header_value("WWW-Authenticate") == "Bearer");
  h = s.cli->Get("/v1/models", {{"Authorization", "Bearer wrong-token-0123456789"}});
  REQUIRE(h);
  CHECK(h->status == 401);
  auto r = s.predict(upload(), {{"Authorization", "Bearer s3cret-token-012345678"}});
  CHECK(r.status == 401);
  r = s.predict(upload(), {{"Authorization", "Bearer " + o.token}});
  CHECK(r.status == 200);
  h = s.cli->Get("/v1/health", {{"Authorization", "Bearer " + o.token}});
  REQUIRE(h);
  CHECK(h->status == 200);

  serve::ServeOptions open;
  open.host = "0.0.0.0";
  open.model = kAssets / "model.safetensors";
  open.assets = kAssets;
  CHECK_THROWS_AS(serve::Server{open}, UsageError);
  CHECK(serve::is_loopback("127.0.0.1"));
  CHECK(serve::is_loopback("::1"));
  CHECK_FALSE(serve::is_loopback("0.0.0.0"));
  CHECK_FALSE(serve::is_loopback("192.168.1.2"));

  const fs::path dir = test::scratch("serve_token");
  std::ofstream(dir / "short") << "abc\n";
  CHECK_THROWS_AS(serve::read_token_file(dir / "short"), FileError);
  std::ofstream(dir / "ok") << "0123456789abcdef-token\n";
  CHECK(serve::read_token_file(dir / "ok") == "0123456789abcdef-token");
  CHECK_THROWS_AS(serve::read_token_file(dir / "missing"), FileError);
}

namespace {
// Speech long enough (about 40 s) that its decoding is still running while a test looks.
std::vector<serve::Part> long_upload() {
  const auto& sp = speech();
  Audio a;
  a.sample_rate = sp.audio.sample_rate;
  Tier w{"words", false, {}};
  for (int i = 0; i < 7; ++i) {
    const double off = a.duration_s();
    a.samples.insert(a.samples.end(), sp.audio.samples.begin(), sp.audio.samples.end());
    for (auto iv : sp.words.items) {
      iv.start_s += off, iv.end_s += off;
      w.items.push_back(iv);
    }
  }
  return {{"audio", wav_bytes(a), "a.wav", ""}, {"words", words_csv_text(w), "w.csv", ""}};
}
}  // namespace

TEST_CASE("serve: past --max-clients the answer is 503 with Retry-After, and stop() finishes what is in flight") {
  serve::ServeOptions o;
  o.max_clients = 1;
  Running s(o);
  const auto body = serve::multipart_body(long_upload());
  serve::Reply first;
  std::thread a([&] {
    httplib::Client c("127.0.0.1", s.server->port());
    c.set_read_timeout(120, 0);
    first =
        serve::post(c, "/v1/predict", body, serve::multipart_type(), {{"Accept", "application/x-ndjson"}});
  });
  while (s.server->in_flight() == 0) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  const auto busy = s.predict(upload());
  CHECK(busy.status == 503);
  CHECK(busy.retry_after == "1");
  CHECK(error_code(busy) == "busy");
  auto h = s.cli->Get("/v1/health");  // health needs no decoding slot
  REQUIRE(h);
  CHECK(h->status == 200);
  CHECK(json::parse(h->body)["decoding"] == 1);
  s.server->stop();  // while the first request decodes: it must still finish whole
  a.join();
  REQUIRE(first.status == 200);
  const auto ls = lines(first.body);
  REQUIRE(!ls.empty());
  CHECK(ls.back()["type"] == "end");
  CHECK(ls.back()["frames"].get<long>() > 24 * 40);
  CHECK(s.server->in_flight() == 0);
}

TEST_CASE(
    "serve: a short load of 8 clients mixing predict, say and bad requests has no failed good request") {
  serve::ServeOptions o;
  o.max_clients = 8;
  Running s(o);
  const std::string good = serve::multipart_body(upload());
  std::string bad = good.substr(0, good.size() / 2);
  std::atomic<int> ok{0}, refused{0}, failed{0};
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(6);
  std::vector<std::thread> clients;
  for (int c = 0; c < 8; ++c)
    clients.emplace_back([&, c] {
      httplib::Client cli("127.0.0.1", s.server->port());
      cli.set_read_timeout(60, 0);
      for (int i = 0; i < 12 && std::chrono::steady_clock::now() < until; ++i) {
        const int kind = (c + i) % 4;
        serve::Reply r;
        if (kind == 0 || kind == 1)
          r = serve::post(
              cli, "/v1/predict", good, serve::multipart_type(),
              kind == 1 ? httplib::Headers{{"Accept", "application/x-ndjson"}} : httplib::Headers{});
        else if (kind == 2)
          r = serve::post(cli, "/v1/say", json{{"text", "Yes, of course."}}.dump(), "application/json");
        else
          r = serve::post(cli, "/v1/predict", bad, serve::multipart_type());
        if (kind == 3)
          (r.status == 400 ? refused : failed)++;
        else if (r.status == 200 && r.body.find("\"error\"") == std::string::npos)
          ok++;
        else
          failed++;
      }
    });
  for (auto& t : clients) t.join();
  CHECK(failed == 0);
  CHECK(ok >= 8);
  CHECK(refused >= 1);
  auto h = s.cli->Get("/v1/health");
  REQUIRE(h);
  CHECK(h->status == 200);
  CHECK(s.server->in_flight() == 0);
}
