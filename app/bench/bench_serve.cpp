// `upperface bench --only serve`: the prediction service in-process on a free loopback port. The
// first streamed frame of a 3 s utterance on an idle server, then a load of 16 clients for 60 s
// (--quick: 8 clients for 8 s) mixing predict (whole and streamed), say and bad requests: latency
// percentiles, throughput against real time, failures, and the process's RSS over the run.
#include <malloc.h>

#include <Eigen/Core>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "bench.hpp"
#include "serve.hpp"
#include "serve_client.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/synth.hpp"

namespace upperface::cli {
namespace {

using clk = std::chrono::steady_clock;

struct Utt {
  std::string body;  // the multipart /v1/predict body
  double audio_s = 0;
};

Utt utterance(const std::string& text) {
  const Speech sp = synthesize(text, Voice::parse("en-us"));
  const Tier w{"words", false, sp.words};
  return {serve::multipart_body({{"audio", wav_bytes(sp.audio), "a.wav", "audio/wav"},
                                 {"words", words_csv_text(w), "w.csv", "text/csv"}}),
          sp.audio.duration_s()};
}

double rss_mb(const char* key) {  // VmRSS or VmHWM of this process
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind(key, 0) == 0) return std::stod(line.substr(std::string(key).size())) / 1024.0;
  return 0;
}

double pct(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(v.size() - 1, size_t(p * double(v.size() - 1) + 0.5));
  return v[i];
}

void bench_serve(const BenchOptions& opt, nlohmann::json& out) {
  Eigen::setNbThreads(1);
  mallopt(M_ARENA_MAX, 2);  // as `upperface serve` runs
  const int clients = opt.quick ? 8 : 16;
  const double seconds = opt.quick ? 8 : 60;
  serve::ServeOptions so;
  so.port = 0;
  so.model = std::filesystem::path(UPPERFACE_ASSETS_DIR) / "model.safetensors";
  so.assets = UPPERFACE_ASSETS_DIR;
  so.max_clients = clients;  // every client's good request is admitted: failures are real failures
  serve::Server server(so);
  const int port = server.bind();
  std::thread serving([&] { server.run(); });

  const Utt three = utterance("The two men shook hands and walked on.");
  const Utt longer = utterance(
      "Author of the danger trail, Philip Steels, etc. For the twentieth time that evening the two men "
      "shook hands.");
  const std::string say_body = nlohmann::json{{"text", "Yes, of course. I will be there at noon."}}.dump();
  const std::string truncated = longer.body.substr(0, longer.body.size() / 2);
  const httplib::Headers ndjson = {{"Accept", "application/x-ndjson"}};

  // First streamed frame on an idle server (the median of 15 after 3 warm-up requests).
  std::vector<double> first, whole;
  {
    httplib::Client cli("127.0.0.1", port);
    for (int i = 0; i < 18; ++i) {
      const auto r = serve::post(cli, "/v1/predict", three.body, serve::multipart_type(), ndjson);
      if (r.status != 200)
        throw Error("serve bench: a streamed predict answered " + std::to_string(r.status));
      if (i >= 3) first.push_back(r.first_frame_ms), whole.push_back(r.total_ms);
    }
  }
  std::fprintf(stderr,
               "  first streamed frame of a %.2f s utterance: median %.1f ms (whole answer %.1f ms)\n",
               three.audio_s, pct(first, 0.5), pct(whole, 0.5));

  // The load.
  std::mutex mu;
  std::vector<double> lat_predict, lat_stream, lat_say, first_load;
  std::atomic<long> good_ok{0}, good_failed{0}, bad_refused{0}, bad_other{0}, retried{0};
  // A client as the docs describe: a 503 is retried (after 20 ms here rather than Retry-After's
  // second, to keep the load on); the latency counts from the first attempt.
  auto with_retry = [&](const std::function<serve::Reply()>& attempt) {
    const auto start = clk::now();
    serve::Reply r = attempt();
    for (int i = 0; i < 500 && r.status == 503; ++i) {
      retried++;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
      r = attempt();
    }
    r.total_ms = std::chrono::duration<double, std::milli>(clk::now() - start).count();
    return r;
  };
  std::atomic<double> audio_done{0};
  auto add_audio = [&](double s) {
    double cur = audio_done.load();
    while (!audio_done.compare_exchange_weak(cur, cur + s)) {
    }
  };
  std::atomic<bool> done{false};
  std::vector<std::pair<double, double>> rss;  // (t s, MB)
  const auto t0 = clk::now();
  auto since = [&] { return std::chrono::duration<double>(clk::now() - t0).count(); };
  std::thread sampler([&] {
    while (!done) {
      rss.emplace_back(since(), rss_mb("VmRSS:"));
      std::this_thread::sleep_for(std::chrono::milliseconds(250));
    }
  });
  std::vector<std::thread> pool;
  for (int c = 0; c < clients; ++c)
    pool.emplace_back([&, c] {
      httplib::Client cli("127.0.0.1", port);
      cli.set_read_timeout(120, 0);
      for (long i = 0; since() < seconds; ++i) {
        const int kind = int((c + i) % 8);  // 4 predict (2 streamed), 2 say, 2 bad
        serve::Reply r;
        if (kind < 4) {
          const Utt& u = kind % 2 ? three : longer;
          r = with_retry([&] {
            return serve::post(cli, "/v1/predict", u.body, serve::multipart_type(),
                               kind >= 2 ? ndjson : httplib::Headers{});
          });
          const bool ok = r.status == 200 && r.body.find("\"type\":\"error\"") == std::string::npos;
          (ok ? good_ok : good_failed)++;
          if (ok) add_audio(u.audio_s);

          std::lock_guard<std::mutex> lk(mu);
          (kind >= 2 ? lat_stream : lat_predict).push_back(r.total_ms);
          if (kind >= 2 && ok) first_load.push_back(r.first_frame_ms);
        } else if (kind < 6) {
          r = with_retry([&] { return serve::post(cli, "/v1/say", say_body, "application/json"); });
          const bool ok = r.status == 200;
          (ok ? good_ok : good_failed)++;

          if (ok) add_audio(nlohmann::json::parse(r.body)["speech"]["duration_s"].get<double>());
          std::lock_guard<std::mutex> lk(mu);
          lat_say.push_back(r.total_ms);
        } else {
          r = kind == 6 ? serve::post(cli, "/v1/predict", truncated, serve::multipart_type())
                        : serve::post(cli, "/v1/say", "{\"text\": [", "application/json");
          (r.status == 400 ? bad_refused : bad_other)++;
        }
      }
    });
  for (auto& t : pool) t.join();
  const double wall = since();
  done = true;
  sampler.join();
  const double peak = rss_mb("VmHWM:");
  server.stop();
  serving.join();

  // RSS growth: the mean of the last fifth of the run against the mean of its second fifth
  // (the first fifth is warm-up: allocator arenas per thread, the first of each request kind).
  auto mean_rss = [&](double a, double b) {
    double s = 0;
    int n = 0;
    for (const auto& [t, m] : rss)
      if (t >= a * wall && t < b * wall) s += m, ++n;
    return n ? s / n : 0.0;
  };
  const double rss_early = mean_rss(0.2, 0.4), rss_late = mean_rss(0.8, 1.01);
  std::vector<double> all = lat_predict;
  all.insert(all.end(), lat_stream.begin(), lat_stream.end());
  all.insert(all.end(), lat_say.begin(), lat_say.end());
  out["serve"] = {
      {"clients", clients},
      {"seconds", wall},
      {"max_clients", so.max_clients},
      {"first_frame_idle_ms",
       {{"utterance_s", three.audio_s},
        {"median", pct(first, 0.5)},
        {"max", pct(first, 1.0)},
        {"whole_answer_median", pct(whole, 0.5)}}},
      {"first_frame_under_load_ms", {{"p50", pct(first_load, 0.5)}, {"p99", pct(first_load, 0.99)}}},
      {"good_requests", good_ok.load()},
      {"good_failed", good_failed.load()},
      {"retried_503", retried.load()},
      {"bad_requests_refused_400", bad_refused.load()},
      {"bad_requests_other", bad_other.load()},
      {"latency_ms", {{"p50", pct(all, 0.5)}, {"p99", pct(all, 0.99)}}},
      {"latency_predict_ms", {{"p50", pct(lat_predict, 0.5)}, {"p99", pct(lat_predict, 0.99)}}},
      {"latency_predict_stream_ms", {{"p50", pct(lat_stream, 0.5)}, {"p99", pct(lat_stream, 0.99)}}},
      {"latency_say_ms", {{"p50", pct(lat_say, 0.5)}, {"p99", pct(lat_say, 0.99)}}},
      {"audio_s", audio_done.load()},
      {"x_realtime", audio_done.load() / wall},
      {"rss_mb",
       {{"peak", peak},
        {"second_fifth_mean", rss_early},
        {"last_fifth_mean", rss_late},
        {"growth", rss_late - rss_early},
        {"tenths_mean", [&] {
           nlohmann::json t = nlohmann::json::array();
           for (int i = 0; i < 10; ++i) t.push_back(std::round(mean_rss(i / 10.0, (i + 1) / 10.0) * 10) / 10);
           return t;
         }()}}}};
  std::fprintf(stderr,
               "  %d clients for %.0f s: %ld good requests (%ld failed, %ld retries after 503), %ld bad "
               "refused (%ld otherwise); "
               "latency p50 %.0f ms p99 %.0f ms; %.0fx real time; RSS peak %.0f MB, growth %+.1f MB\n",
               clients, wall, good_ok.load(), good_failed.load(), retried.load(), bad_refused.load(),
               bad_other.load(), pct(all, 0.5), pct(all, 0.99), audio_done.load() / wall, peak,
               rss_late - rss_early);
}

const BenchRegistration reg{
    {"serve",
     "upperface serve: first streamed frame, 16 clients x 60 s load (latency, real-time "
     "factor, RSS)",
     &bench_serve}};

}  // namespace
}  // namespace upperface::cli
