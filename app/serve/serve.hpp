// `upperface serve`: a local HTTP prediction service over the core (cpp-httplib). One model is loaded
// once; requests send speech and words (or text to speak) and get the curves back, whole or streamed
// as NDJSON frame by frame while the IPUs are decoded.
//
//   upperface::serve::ServeOptions o;
//   o.model = "assets/model.safetensors";
//   upperface::serve::Server s(o);   // loads the model; throws on bad options or a bad checkpoint
//   int port = s.bind();             // o.port, or any free port when it is 0
//   std::thread t([&] { s.run(); }); // serves until stop()
//   s.stop();                        // stops accepting, finishes the requests in flight
//   t.join();
//
// Endpoints, formats and limits: docs/serve.md.
#pragma once
#include <atomic>
#include <cstddef>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <string_view>

namespace upperface::serve {

struct ServeOptions {
  std::string host = "127.0.0.1";  // any address other than loopback needs a token
  int port = 8765;                 // 0: any free port (bind() returns it)
  std::filesystem::path model;     // the checkpoint (transformer or LSTM baseline)
  std::filesystem::path assets;    // the folder with the built-in word embeddings
  std::string token;               // non-empty: every request needs "Authorization: Bearer TOKEN"
  int max_clients = 2;             // requests decoding at once; past that 503 + Retry-After
  size_t max_body_bytes = size_t(64) << 20;
  size_t max_json_bytes = size_t(1) << 20;   // /v1/say bodies
  size_t max_words_bytes = size_t(4) << 20;  // the TextGrid or CSV part of /v1/predict
  double max_audio_s = 600.0;                // uploaded or synthesised speech
  long max_words = 5000;
  double request_timeout_s = 60.0;   // decoding stops past it (504)
  int io_timeout_s = 10;             // reading a request, writing a response
  int connection_threads = 0;        // 0: 4 * max_clients + 8
  int max_waiting_connections = 64;  // accepted connections waiting for a thread; past that 503
  // One line per request and per lifecycle event (the server itself never prints).
  std::function<void(std::string_view)> log;
};

// Whether `host` names a loopback address (127.0.0.0/8, ::1, localhost).
bool is_loopback(const std::string& host);

// Reads a token file: one line, at least 16 characters, no spaces. Throws FileError.
std::string read_token_file(const std::filesystem::path& path);

class Server {
 public:
  // Checks the options (a non-loopback host without a token is refused with UsageError) and
  // loads the model and the word embeddings it reads.
  explicit Server(ServeOptions options);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  int bind();  // binds host:port; returns the port. Throws Error when the address is taken.
  void run();  // serves until stop(); returns after the requests in flight finished
  // Refuses new decodings (503), waits for the requests in flight to finish their answers, then
  // closes the listener so run() returns. Thread-safe and idempotent.
  void stop();
  int port() const;
  long in_flight() const;  // requests decoding now

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace upperface::serve
