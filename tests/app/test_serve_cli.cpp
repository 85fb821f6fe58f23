// `upperface serve` as a program: it prints where it listens, SIGTERM lets the request in flight
// finish before it exits 0, and an open address without a token is a usage error.
#include <doctest/doctest.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <regex>
#include <thread>

#include "app/run.hpp"
#include "serve_client.hpp"
#include "shared_data.hpp"
#include "upperface/formats/textgrid.hpp"
#include "upperface/speech/audio.hpp"
#include "upperface/speech/synth.hpp"

using namespace upperface;

namespace {

// `upperface serve ARGS` as a child process, its stderr in `log`.
pid_t spawn_serve(const std::vector<std::string>& args, const std::string& log) {
  const pid_t pid = ::fork();
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ::dup2(fd, 2);
    ::dup2(fd, 1);
    std::vector<char*> argv{const_cast<char*>(UPPERFACE_CLI), const_cast<char*>("serve")};
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    ::execv(UPPERFACE_CLI, argv.data());
    ::_exit(127);
  }
  return pid;
}

// The port the server printed, waiting up to 60 s for it.
int wait_for_port(const std::string& log, pid_t pid) {
  const std::regex re("serving .* on http://127\\.0\\.0\\.1:(\\d+)");
  for (int i = 0; i < 6000; ++i) {
    std::smatch m;
    const std::string text = test::slurp(log);
    if (std::regex_search(text, m, re)) return std::stoi(m[1]);
    int status = 0;
    if (::waitpid(pid, &status, WNOHANG) == pid) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return -1;
}

}  // namespace

TEST_CASE("serve CLI: SIGTERM finishes the request in flight, then the program exits 0") {
  const auto dir = test::scratch("serve_cli");
  const std::string log = (dir / "serve.log").string();
  const pid_t pid = spawn_serve({"--port", "0", "--max-clients", "1"}, log);
  const int port = wait_for_port(log, pid);
  INFO(test::slurp(log));
  REQUIRE(port > 0);

  // About 30 s of speech, so that its decoding is still running when the signal comes.
  auto sp = synthesize(
      "Author of the danger trail, Philip Steels, etc. For the twentieth time that evening "
      "the two men shook hands.",
      Voice::parse("en-us"));
  Audio a{sp.audio.sample_rate, {}};
  Tier w{"words", false, {}};
  for (int i = 0; i < 5; ++i) {
    const double off = a.duration_s();
    a.samples.insert(a.samples.end(), sp.audio.samples.begin(), sp.audio.samples.end());
    for (auto iv : sp.words) {
      iv.start_s += off, iv.end_s += off;
      w.items.push_back(iv);
    }
  }
  const std::string body = serve::multipart_body(
      {{"audio", wav_bytes(a), "a.wav", ""}, {"words", words_csv_text(w), "w.csv", ""}});
  serve::Reply reply;
  std::thread client([&] {
    httplib::Client c("127.0.0.1", port);
    c.set_read_timeout(120, 0);
    reply =
        serve::post(c, "/v1/predict", body, serve::multipart_type(), {{"Accept", "application/x-ndjson"}});
  });
  httplib::Client probe("127.0.0.1", port);
  bool decoding = false;
  for (int i = 0; i < 20000 && !decoding; ++i) {
    auto h = probe.Get("/v1/health");
    decoding = h && h->status == 200 && nlohmann::json::parse(h->body)["decoding"] == 1;
    if (!decoding) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  CHECK(decoding);
  ::kill(pid, SIGTERM);
  client.join();
  int status = 0;
  REQUIRE(::waitpid(pid, &status, 0) == pid);
  CHECK(WIFEXITED(status));
  CHECK(WEXITSTATUS(status) == 0);
  REQUIRE(reply.status == 200);
  CHECK(reply.body.find("{\"decode_ms\"") != std::string::npos);  // the stream's last line, "end"
  CHECK(reply.body.find("\"type\":\"end\"") != std::string::npos);
  CHECK(test::slurp(log).find("stopping") != std::string::npos);
}

TEST_CASE(
    "serve CLI: another address without a token, a bad token file and a missing model are clear errors") {
  const auto dir = test::scratch("serve_cli_bad");
  auto r = test::run(std::string(UPPERFACE_CLI) + " serve --host 0.0.0.0 --port 0");
  CHECK(r.code == 2);
  CHECK(r.err.find("--token-file") != std::string::npos);
  r = test::run(std::string(UPPERFACE_CLI) + " serve --port 0 --token-file " + (dir / "missing").string());
  CHECK(r.code == 1);
  CHECK(r.err.find((dir / "missing").string()) != std::string::npos);
  r = test::run(std::string(UPPERFACE_CLI) + " serve --port 0 --model " +
                (dir / "none.safetensors").string());
  CHECK(r.code == 1);
  CHECK(r.err.find("none.safetensors") != std::string::npos);
  r = test::run(std::string(UPPERFACE_CLI) + " serve --max-clients 0");
  CHECK(r.code == 2);
}
