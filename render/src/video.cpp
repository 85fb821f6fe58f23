// Pipes raw RGB frames into the ffmpeg program (H.264 via libx264, audio muxed as AAC).
#include "upperface/render/video.hpp"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <vector>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

extern char** environ;

namespace upperface::render {

namespace {
std::string fmt(double x) {
  std::ostringstream s;
  s.precision(17);
  s << x;
  return s.str();
}
}  // namespace

VideoWriter::VideoWriter(std::filesystem::path out, VideoOptions opt)
    : out_(std::move(out)), opt_(std::move(opt)) {
  if (opt_.width <= 0 || opt_.height <= 0 || opt_.width % 2 || opt_.height % 2)
    throw Error("video size " + std::to_string(opt_.width) + "x" + std::to_string(opt_.height) +
                " must be positive and even (H.264 with 4:2:0 colour)");
  if (!(opt_.fps > 0 && opt_.fps <= 240))
    throw Error("video frame rate " + fmt(opt_.fps) + " is outside (0, 240]");
  if (!opt_.audio.empty() && !std::filesystem::is_regular_file(opt_.audio))
    throw FileError(opt_.audio, "no such audio file");
  std::error_code ec;
  const auto dir = out_.parent_path().empty() ? std::filesystem::path(".") : out_.parent_path();
  if (!std::filesystem::is_directory(dir, ec)) throw FileError(out_, "the output folder does not exist");
  std::string stem =
      ".";  // hidden siblings of the output (built with += to dodge a GCC 12 -Wrestrict false alarm)
  stem += out_.filename().string();
  file_.emplace(out_);
  log_ = dir / (stem + ".ffmpeg.log");
  // ffmpeg's log and video are created in the output folder: a folder that cannot be written is
  // named here, before a spawn failure would blame ffmpeg.
  if (const int fd = ::open(log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644); fd >= 0)
    ::close(fd);
  else
    throw FileError(out_, "cannot write in the folder " + dir.string() + " (" + std::strerror(errno) + ")");

  // -xerror: a failed write (a full disk) is exit 1, not a truncated video and exit 0.
  std::vector<std::string> a = {opt_.ffmpeg,
                                "-hide_banner",
                                "-loglevel",
                                "error",
                                "-xerror",
                                "-nostdin",
                                "-y",
                                "-f",
                                "rawvideo",
                                "-pix_fmt",
                                opt_.input == FrameFormat::yuv420p ? "yuv420p" : "rgb24",
                                "-s",
                                std::to_string(opt_.width) + "x" + std::to_string(opt_.height),
                                "-framerate",
                                fmt(opt_.fps),
                                "-i",
                                "pipe:0"};
  if (!(opt_.audio_offset_s >= 0) || !(opt_.audio_duration_s >= 0))
    throw Error("audio offset " + fmt(opt_.audio_offset_s) + " s and duration " + fmt(opt_.audio_duration_s) +
                " s must not be negative");
  if (!opt_.audio.empty()) {
    // Input options: ffmpeg decodes from the start and drops samples before the offset, so the
    // cut is sample-exact for PCM audio.
    if (opt_.audio_offset_s > 0) a.insert(a.end(), {"-ss", fmt(opt_.audio_offset_s)});
    if (opt_.audio_duration_s > 0) a.insert(a.end(), {"-t", fmt(opt_.audio_duration_s)});
    a.insert(a.end(), {"-i", opt_.audio.string()});
  }
  a.insert(a.end(), {"-map", "0:v:0"});
  if (!opt_.audio.empty()) a.insert(a.end(), {"-map", "1:a:0", "-c:a", "aac", "-b:a", "160k"});
  a.insert(a.end(), {"-c:v", "libx264", "-preset", opt_.preset, "-crf", std::to_string(opt_.crf), "-pix_fmt",
                     "yuv420p", "-threads", std::to_string(opt_.threads), "-movflags", "+faststart", "-f",
                     "mp4", file_->temp().string()});

  // Close-on-exec: another thread may spawn its own ffmpeg meanwhile (stimuli render in parallel);
  // if that child inherited this pipe's write end, closing ours would never give this ffmpeg its
  // end of input and both would wait forever. The dup2 onto stdin below clears the flag there.
  int fds[2];
  if (pipe2(fds, O_CLOEXEC) != 0)
    throw Error(std::string("cannot create a pipe to ffmpeg: ") + std::strerror(errno));
  // A 1 MiB pipe (the default is 64 KiB): a 1280x720 frame goes in two writes instead of twenty,
  // with as many fewer wake-ups of ffmpeg's reader. Best effort: the pipe works at any size.
  (void)fcntl(fds[1], F_SETPIPE_SZ, 1 << 20);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, fds[0], 0);
  posix_spawn_file_actions_addclose(&fa, fds[1]);
  posix_spawn_file_actions_addopen(&fa, 2, log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  std::vector<char*> argv;
  for (auto& s : a) argv.push_back(s.data());
  argv.push_back(nullptr);
  const int rc = posix_spawnp(&pid_, opt_.ffmpeg.c_str(), &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  close(fds[0]);
  if (rc != 0) {
    close(fds[1]);
    pid_ = -1;
    std::error_code rm;
    std::filesystem::remove(log_, rm);
    throw Error("cannot start '" + opt_.ffmpeg + "' (" + std::strerror(rc) + "); install the ffmpeg package");
  }
  fd_ = fds[1];
  signal(SIGPIPE, SIG_IGN);  // a dying ffmpeg must give an error here, not kill us
}

std::string VideoWriter::failure(const std::string& what) const {
  std::ifstream f(log_);
  std::string log((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  while (!log.empty() && (log.back() == '\n' || log.back() == ' ')) log.pop_back();
  if (log.size() > 600) log = "..." + log.substr(log.size() - 600);
  return what + (log.empty() ? "" : ": ffmpeg says: " + log);
}

size_t VideoWriter::frame_bytes() const {
  const size_t pixels = size_t(opt_.width) * size_t(opt_.height);
  return opt_.input == FrameFormat::yuv420p ? pixels * 3 / 2 : pixels * 3;
}

void VideoWriter::write(const unsigned char* frame) {
  if (fd_ < 0) throw Error("VideoWriter::write after finish()");
  size_t left = frame_bytes();
  const unsigned char* p = frame;
  while (left > 0) {
    ssize_t n = ::write(fd_, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw FileError(out_, failure("ffmpeg stopped accepting frames"));
    p += n;
    left -= size_t(n);
  }
  ++frames_;
}

unsigned char* VideoWriter::buffer() {
  if (fd_ < 0) throw Error("VideoWriter::buffer after finish()");
  if (ring_.empty()) {
    // Frames after a buffer's own before it is reused: enough to exceed what the pipe holds.
    const int cap = fcntl(fd_, F_GETPIPE_SZ);
    const size_t pipe_bytes = cap > 0 ? size_t(cap) : size_t(1) << 20;
    const size_t n = (pipe_bytes + frame_bytes() - 1) / frame_bytes() + 1;
    const size_t rounded = (frame_bytes() + 4095) / 4096 * 4096;
    for (size_t i = 0; i < n; ++i) {
      void* p = std::aligned_alloc(4096, rounded);
      if (!p) throw Error("out of memory for the frames piped to ffmpeg");
      ring_.emplace_back(static_cast<unsigned char*>(p), &std::free);
    }
  }
  return ring_[next_].get();
}

void VideoWriter::write_buffer() {
  if (ring_.empty() || fd_ < 0) throw Error("VideoWriter::write_buffer without buffer()");
  const unsigned char* frame = ring_[next_].get();
  next_ = (next_ + 1) % ring_.size();
  if (!splice_) return write(frame);
  iovec iov{const_cast<unsigned char*>(frame), frame_bytes()};
  while (iov.iov_len > 0) {
    const ssize_t n = vmsplice(fd_, &iov, 1, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EINVAL || errno == ENOSYS) && iov.iov_len == frame_bytes()) {
      splice_ = false;  // not a pipe vmsplice can fill: plain writes from now on
      return write(frame);
    }
    if (n <= 0) throw FileError(out_, failure("ffmpeg stopped accepting frames"));
    iov.iov_base = static_cast<unsigned char*>(iov.iov_base) + n;
    iov.iov_len -= size_t(n);
  }
  ++frames_;
}

void VideoWriter::finish() {
  if (fd_ < 0) return;
  close(fd_);
  fd_ = -1;
  int status = 0;
  while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  std::error_code ec;
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    std::string msg = failure("ffmpeg failed while encoding");
    file_->discard();
    std::filesystem::remove(log_, ec);
    throw FileError(out_, msg);
  }
  std::filesystem::remove(log_, ec);
  file_->commit();
}

VideoWriter::~VideoWriter() {
  const bool unfinished = fd_ >= 0 || pid_ > 0;
  if (fd_ >= 0) close(fd_);
  if (pid_ > 0) {
    kill(pid_, SIGTERM);
    int status = 0;
    waitpid(pid_, &status, 0);
  }
  std::error_code ec;
  if (unfinished) {
    if (file_) file_->discard();
    std::filesystem::remove(log_, ec);
  }
}

}  // namespace upperface::render

namespace upperface::render {

namespace {

// Fixed point, 20 fractional bits. Luma: BT.601 * 219/255, + 16, as OpenCV's RGB -> I420. Chroma of
// an 8-bit colour: Cb = (B - Y) 0.564 * 224/255 + 128, Cr = (R - Y) 0.713 * 224/255 + 128, with
// Y = 0.299 R + 0.587 G + 0.114 B (OpenCV's float YCrCb scaled to 16..240).
constexpr int kShift = 20;
constexpr int kYR = 269484, kYG = 528482, kYB = 102760, kYOffset = (16 << kShift) + (1 << (kShift - 1));
constexpr double kCu = 0.564 * 224.0 / 255.0 * (1 << kShift), kCv = 0.713 * 224.0 / 255.0 * (1 << kShift);
constexpr int fix(double x) { return int(x < 0 ? x - 0.5 : x + 0.5); }
constexpr int kUR = fix(-0.299 * kCu), kUG = fix(-0.587 * kCu), kUB = fix((1 - 0.114) * kCu);
constexpr int kVR = fix((1 - 0.299) * kCv), kVG = fix(-0.587 * kCv), kVB = fix(-0.114 * kCv);
constexpr int kCOffset = (128 << kShift) + (1 << (kShift - 1));

// Plain loops that the compiler vectorises; built for AVX2 as well where the CPU has it (twice the
// lanes: about 0.8 instead of 1.9 ms for a 1280x720 frame).
#if defined(__x86_64__) && defined(__GNUC__)
__attribute__((target_clones("avx2", "default")))
#endif
void convert(const unsigned char* rgba, size_t w, int height, unsigned char* yuv) {
  const size_t plane = w / 2 * size_t(height / 2);
  unsigned char* u_plane = yuv + w * size_t(height);
  unsigned char* v_plane = u_plane + plane;
  for (int y = 0; y < height; y += 2) {
    const unsigned char* r0 = rgba + size_t(y) * w * 4;
    const unsigned char* r1 = r0 + w * 4;
    unsigned char* y0 = yuv + size_t(y) * w;
    unsigned char* y1 = y0 + w;
    for (size_t x = 0; x < w; ++x) {
      y0[x] = static_cast<unsigned char>((kYR * r0[x * 4] + kYG * r0[x * 4 + 1] + kYB * r0[x * 4 + 2] + kYOffset) >> kShift);
      y1[x] = static_cast<unsigned char>((kYR * r1[x * 4] + kYG * r1[x * 4 + 1] + kYB * r1[x * 4 + 2] + kYOffset) >> kShift);
    }
    unsigned char* u = u_plane + size_t(y / 2) * (w / 2);
    unsigned char* v = v_plane + size_t(y / 2) * (w / 2);
    for (size_t x = 0; x < w / 2; ++x) {
      const unsigned char* a = r0 + x * 8;
      const unsigned char* b = r1 + x * 8;
      // The block's average colour in 8 bits, (sum + 2) / 4 as OpenCV's INTER_AREA halving.
      const int R = (a[0] + a[4] + b[0] + b[4] + 2) >> 2;
      const int G = (a[1] + a[5] + b[1] + b[5] + 2) >> 2;
      const int B = (a[2] + a[6] + b[2] + b[6] + 2) >> 2;
      u[x] = static_cast<unsigned char>((kUR * R + kUG * G + kUB * B + kCOffset) >> kShift);
      v[x] = static_cast<unsigned char>((kVR * R + kVG * G + kVB * B + kCOffset) >> kShift);
    }
  }
}

}  // namespace

void rgba_to_yuv420p(const unsigned char* rgba, int width, int height, unsigned char* yuv) {
  if (width <= 0 || height <= 0 || width % 2 || height % 2)
    throw Error("rgba_to_yuv420p: the size " + std::to_string(width) + "x" + std::to_string(height) +
                " must be positive and even");
  convert(rgba, size_t(width), height, yuv);
}

double probe_duration_s(const std::filesystem::path& media, const std::string& ffprobe) {
  if (!std::filesystem::is_regular_file(media)) throw FileError(media, "no such file");
  std::string q = "'";
  for (char c : media.string()) q += (c == '\'') ? std::string("'\\''") : std::string(1, c);
  q += "'";
  const std::string cmd = ffprobe +
                          " -v error -show_entries format=duration -of default=noprint_wrappers=1:nokey=1 " +
                          q + " 2>/dev/null";
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) throw FileError(media, "cannot run " + ffprobe);
  char buf[128] = {};
  const size_t n = fread(buf, 1, sizeof buf - 1, p);
  const int rc = pclose(p);
  buf[n] = 0;
  char* end = nullptr;
  const double d = std::strtod(buf, &end);
  if (rc != 0 || end == buf || !(d > 0))
    throw FileError(media, "ffprobe cannot read a duration (not an audio file?)");
  return d;
}

}  // namespace upperface::render
