// `upperface serve`: the prediction service (app/serve/serve.hpp) on a port, until SIGTERM or SIGINT.
#include <malloc.h>

#include <Eigen/Core>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <mutex>
#include <thread>

#include "command.hpp"
#include "progress_line.hpp"
#include "serve.hpp"

namespace upperface::cli {
namespace {

namespace fs = std::filesystem;

const char* kUsage =
    "usage: upperface serve [--host 127.0.0.1] [--port 8765] [--model M] [--token-file F]\n"
    "                       [--max-clients N] [--timeout S]\n"
    "  Serves predictions over HTTP with the model loaded once (docs/serve.md):\n"
    "    GET  /v1/health    status, version, requests decoding now\n"
    "    GET  /v1/models    the loaded model\n"
    "    POST /v1/predict   multipart: audio (WAV), words (TextGrid or start_s,end_s,word CSV),\n"
    "                       optional vectors (.npy) and fields tier, format, decoding, ...\n"
    "    POST /v1/say       JSON: text, voice, style, ... as `upperface say` takes them; the answer\n"
    "                       holds the speech (WAV, base64), the word timings and the curves\n"
    "  format: curves (JSON, default), csv (OpenFace columns), arkit (Live Link Face columns as JSON),\n"
    "  livelink-csv. With 'Accept: application/x-ndjson' the frames of each IPU are streamed as\n"
    "  soon as they are decoded, one JSON object per line.\n"
    "  --host H         address to bind (default 127.0.0.1); any other than loopback needs --token-file\n"
    "  --port P         port (default 8765; 0 picks a free one, printed on stderr)\n"
    "  --model M        checkpoint: a file, 'default' (assets/model.safetensors, the default) or\n"
    "                   'baseline' (assets/baseline-lstm.safetensors)\n"
    "  --token-file F   a file holding one bearer token (16+ printable characters): every request\n"
    "                   must then send 'Authorization: Bearer TOKEN'\n"
    "  --max-clients N  requests decoding at once (default 2); past that 503 with Retry-After\n"
    "  --timeout S      longest decoding of one request, seconds (default 60; past it 504)\n"
    "  Limits: a body of 64 MB, 10 minutes of audio, 5,000 words (413 past them).\n"
    "  SIGTERM or SIGINT stops accepting, finishes the requests in flight, then exits 0.\n";

fs::path model_arg(const std::string& m) {
  const fs::path assets = UPPERFACE_ASSETS_DIR;
  if (m == "default") return assets / "model.safetensors";
  if (m == "baseline") return assets / "baseline-lstm.safetensors";
  return m;
}

int run(Args& args) {
  serve::ServeOptions o;
  o.host = args.value_or({"--host"}, "127.0.0.1");
  const long port = args.integer({"--port"}, 8765);
  o.model = model_arg(args.value_or({"--model", "-m"}, "default"));
  const auto token_file = args.value({"--token-file"});
  const long clients = args.integer({"--max-clients"}, 2);
  o.request_timeout_s = args.number({"--timeout"}, 60.0);
  args.positionals(0, 0);
  if (port < 0 || port > 65535) throw UsageError("--port must be 0..65535");
  if (clients < 1 || clients > 256) throw UsageError("--max-clients must be 1..256");
  if (!(o.request_timeout_s > 0) || o.request_timeout_s > 3600)
    throw UsageError("--timeout must be in (0, 3600] s");
  o.port = int(port);
  o.max_clients = int(clients);
  o.assets = UPPERFACE_ASSETS_DIR;
  if (token_file) o.token = serve::read_token_file(*token_file);
  if (!serve::is_loopback(o.host) && !token_file)
    throw UsageError("--host " + o.host +
                     " is not loopback: it needs --token-file (a bearer token every request sends)");
  std::mutex log_mu;
  o.log = [&log_mu](std::string_view line) {
    const std::time_t t = std::time(nullptr);
    char ts[32];
    std::strftime(ts, sizeof ts, "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&t));
    std::lock_guard<std::mutex> lk(log_mu);
    std::fprintf(stderr, "%s serve: %.*s\n", ts, int(line.size()), line.data());
  };

  Eigen::setNbThreads(1);  // one thread per request; requests run side by side
  // Two malloc arenas rather than glibc's 8 per core: with dozens of connection threads each arena
  // keeps its own high-water mark of freed request buffers, and the RSS then climbs for minutes
  // before it levels off (docs/serve.md, "Performance").
  mallopt(M_ARENA_MAX, 2);
  std::signal(SIGPIPE, SIG_IGN);
  serve::Server server(o);
  server.bind();
  install_stop_handler();
  std::thread watch([&] {
    while (!stop_flag().load()) std::this_thread::sleep_for(std::chrono::milliseconds(50));
    o.log("stopping: finishing " + std::to_string(server.in_flight()) + " request(s) in flight");
    server.stop();
  });
  server.run();
  stop_flag().store(true);
  watch.join();
  return 0;
}

const Registration reg{{"serve",
                        "serve predictions over HTTP (streamed frame by frame) with the model loaded once",
                        kUsage, &run}};

}  // namespace
}  // namespace upperface::cli
