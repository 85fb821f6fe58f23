// H.264 + AAC video writing by piping raw frames (RGB, or YUV 4:2:0 already converted) to the
// `ffmpeg` program, which also reads and muxes the audio file. Written to a temporary file
// (AtomicFile), renamed on finish().
#pragma once
#include <sys/types.h>

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "upperface/base/atomic_write.hpp"

namespace upperface::render {

// What VideoWriter::write receives: [height][width][3] RGB rows, or planar YUV 4:2:0 (BT.601,
// limited range, as ffmpeg's own rgb24 conversion: [height][width] Y, then [height/2][width/2] U
// and V), which halves the bytes piped and leaves ffmpeg only the encoding.
enum class FrameFormat { rgb24, yuv420p };

struct VideoOptions {
  int width = 640, height = 480;
  double fps = 25.0;
  std::filesystem::path audio;       // WAV/any ffmpeg-readable file; empty = no sound track
  double audio_offset_s = 0;         // where in `audio` the sound track starts
  double audio_duration_s = 0;       // how much of it; 0 = to its end
  std::string preset = "superfast";  // x264 preset: ~2x faster than veryfast at CRF 20, larger files
  int crf = 20;
  int threads = 2;
  std::string ffmpeg = "ffmpeg";
  FrameFormat input = FrameFormat::rgb24;
};

class VideoWriter {
 public:
  VideoWriter(std::filesystem::path out, VideoOptions opt);  // starts ffmpeg; throws Error/FileError
  ~VideoWriter();  // without finish(): kills ffmpeg, removes the temp file
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;
  void write(const unsigned char* frame);  // one frame in opt.input's layout, top row first
  // Zero-copy writing: fill buffer() with the next frame (frame_bytes(), page-aligned), then
  // write_buffer(). The pages go into ffmpeg's pipe by reference (vmsplice), so the kernel does not
  // copy the frame into the pipe; ffmpeg's read copies it out. A buffer is handed out again only
  // when the frames written after it are more than the pipe holds, so ffmpeg has read all of it.
  unsigned char* buffer();
  void write_buffer();
  size_t frame_bytes() const;
  void finish();  // waits for ffmpeg, renames; throws on failure
  long frames() const { return frames_; }

 private:
  std::filesystem::path out_, log_;
  std::optional<AtomicFile> file_;  // ffmpeg's output until finish() renames it
  VideoOptions opt_;
  int fd_ = -1;
  bool splice_ = true;  // vmsplice works on this pipe (else write_buffer() writes)
  std::vector<std::unique_ptr<unsigned char, void (*)(void*)>> ring_;  // buffer() ring
  size_t next_ = 0;
  pid_t pid_ = -1;
  long frames_ = 0;
  std::string failure(const std::string& what) const;
};

}  // namespace upperface::render

namespace upperface::render {
// RGBA rows [height][width][4] (top first, alpha ignored) to the planar YUV 4:2:0 that
// VideoWriter takes, in one pass over two rows at a time. BT.601 limited range, as ffmpeg's rgb24
// conversion: luma is OpenCV's I420 luma (20-bit fixed point, bit-exact), chroma is that of each
// 2x2 block's average colour (rounded to 8 bits, then OpenCV's YCrCb in 20-bit fixed point), because
// sampling one pixel per block aliases edges (11 % larger H.264 files at the same CRF). Width and
// height must be even; yuv holds width * height * 3 / 2 bytes.
void rgba_to_yuv420p(const unsigned char* rgba, int width, int height, unsigned char* yuv);

// Duration in seconds of an audio/video file as ffprobe reports it. Throws FileError.
double probe_duration_s(const std::filesystem::path& media, const std::string& ffprobe = "ffprobe");
}  // namespace upperface::render
