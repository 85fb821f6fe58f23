// A small client of `upperface serve` over cpp-httplib, for the load benchmark and the tests: a
// multipart body built by hand (so a test can also cut it short), and POSTs whose answer is read
// as it arrives (the time of the first streamed frame).
#pragma once
#include <algorithm>
#include <chrono>
#include <functional>
#include <string>
#include <utility>
#include <vector>

// Eigen before httplib.h: httplib includes <resolv.h>, whose `_res` macro breaks Eigen's product
// kernels (a parameter of that name) if they are parsed after it.
// clang-format off
#include <Eigen/Core>
#include <httplib.h>
// clang-format on

namespace upperface::serve {

struct Part {
  std::string name, content, filename, content_type;  // filename empty: a text field
};

inline constexpr const char* kTestBoundary = "upperface-boundary-7c1e4f";

inline std::string multipart_body(const std::vector<Part>& parts,
                                  const std::string& boundary = kTestBoundary) {
  std::string b;
  for (const auto& p : parts) {
    b += "--" + boundary + "\r\nContent-Disposition: form-data; name=\"" + p.name + "\"";
    if (!p.filename.empty()) b += "; filename=\"" + p.filename + "\"";
    b += "\r\n";
    if (!p.content_type.empty()) b += "Content-Type: " + p.content_type + "\r\n";
    b += "\r\n" + p.content + "\r\n";
  }
  return b + "--" + boundary + "--\r\n";
}
inline std::string multipart_type(const std::string& boundary = kTestBoundary) {
  return "multipart/form-data; boundary=" + boundary;
}

struct Reply {
  int status = 0;  // 0: no answer (connection failed)
  std::string body, content_type, retry_after;
  double first_byte_ms = -1;   // time from sending to the first byte of the body
  double first_frame_ms = -1;  // streams: time to the first complete "frames" line
  double total_ms = 0;
};

// POSTs `body` and reads the answer as it arrives.
inline Reply post(httplib::Client& cli, const std::string& path, const std::string& body,
                  const std::string& content_type, const httplib::Headers& extra = {}) {
  using clk = std::chrono::steady_clock;
  Reply r;
  httplib::Request req;
  req.method = "POST";
  req.path = path;
  req.headers = extra;
  req.headers.emplace("Content-Type", content_type);
  req.body = body;
  const auto t0 = clk::now();
  auto ms = [&] { return std::chrono::duration<double, std::milli>(clk::now() - t0).count(); };
  const std::string marker = "{\"type\":\"frames\"";
  size_t frames_at = std::string::npos;  // where the first "frames" line starts, once seen
  req.content_receiver = [&](const char* data, size_t n, uint64_t, uint64_t) {
    if (r.first_byte_ms < 0) r.first_byte_ms = ms();
    const size_t before = r.body.size();
    r.body.append(data, n);
    if (r.first_frame_ms < 0) {
      // The first "frames" line is complete once the newline after its start arrived (a line may
      // come in several pieces).
      if (frames_at == std::string::npos)
        frames_at = r.body.find(marker, before >= marker.size() ? before - marker.size() : 0);
      if (frames_at != std::string::npos &&
          r.body.find('\n', std::max(frames_at, before)) != std::string::npos)
        r.first_frame_ms = ms();
    }
    return true;
  };
  httplib::Response res;
  httplib::Error err = httplib::Error::Success;
  if (cli.send(req, res, err)) {
    r.status = res.status;
    r.content_type = res.get_header_value("Content-Type");
    r.retry_after = res.get_header_value("Retry-After");
    if (r.body.empty()) r.body = res.body;
  }
  r.total_ms = ms();
  return r;
}

}  // namespace upperface::serve
