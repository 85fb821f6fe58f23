// The export pipeline: GL drawing and read-back on the calling thread (two frames in flight, so
// llvmpipe's rasteriser threads work on one while this thread draws and reads the other), mouth
// blur, labels, the conversion to YUV 4:2:0, PNG frames and the pipe to ffmpeg on an encoding
// thread.
#include "export_video.hpp"

#include <cmath>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <thread>

#include "upperface/base/error.hpp"
#include "upperface/render/frame_state.hpp"

namespace upperface::cli {

namespace {

// Sends finished RGBA frames on: to ffmpeg as YUV 4:2:0, converted here in one pass (half the
// bytes of RGB through the pipe and no conversion left in ffmpeg), and as PNG when a frames folder
// is given.
class FrameSink {
 public:
  FrameSink(render::VideoWriter& writer, const std::filesystem::path& frames_dir)
      : writer_(writer), dir_(frames_dir) {}
  void put(const cv::Mat& rgba, long k) {
    if (!rgba.isContinuous() || rgba.type() != CV_8UC4) throw Error("export: a frame is not continuous RGBA rows");
    render::rgba_to_yuv420p(rgba.data, rgba.cols, rgba.rows, writer_.buffer());
    writer_.write_buffer();
    if (dir_.empty()) return;
    cv::cvtColor(rgba, bgr_, cv::COLOR_RGBA2BGR);
    char name[32];
    std::snprintf(name, sizeof name, "frame_%06ld.png", k);
    const auto p = dir_ / name;
    if (!cv::imwrite(p.string(), bgr_)) throw FileError(p, "cannot write the frame");
  }

 private:
  render::VideoWriter& writer_;
  std::filesystem::path dir_;
  cv::Mat bgr_;
};

// Channel rows of every panel at time t: [panels][kNumChannels].
struct Rows {
  std::vector<std::array<float, kNumChannels>> rows;
  std::vector<const float*> ptrs;
  void at(const ExportJob& job, double t) {
    rows.resize(job.panels.size());
    ptrs.resize(job.panels.size());
    for (size_t p = 0; p < job.panels.size(); ++p) {
      rows[p] = render::sample_curves(*job.panels[p], t);
      ptrs[p] = rows[p].data();
    }
  }
};

// Frames handed from the GL thread to the encoding thread: a fixed ring of buffers.
class FrameQueue {
 public:
  struct Slot {
    cv::Mat rgba;
    FrameMarks marks;
    long index = 0;
  };
  FrameQueue(int n, int w, int h) : slots_(size_t(n)) {
    for (size_t i = 0; i < slots_.size(); ++i) {
      slots_[i].rgba.create(h, w, CV_8UC4);
      free_.push_back(i);
    }
  }
  // GL thread: a free buffer to fill (waits while the encoder is behind); nullptr once it failed.
  Slot* acquire() {
    std::unique_lock lk(m_);
    cv_.wait(lk, [&] { return !free_.empty() || failed_; });
    if (failed_) return nullptr;
    const size_t i = free_.front();
    free_.erase(free_.begin());
    return &slots_[i];
  }
  void push(Slot* s) {
    {
      std::lock_guard lk(m_);
      full_.push_back(size_t(s - slots_.data()));
    }
    cv_.notify_all();
  }
  void close() {
    {
      std::lock_guard lk(m_);
      closed_ = true;
    }
    cv_.notify_all();
  }
  // Encoding thread: the next filled buffer, or nullptr when closed and drained.
  Slot* next() {
    std::unique_lock lk(m_);
    cv_.wait(lk, [&] { return !full_.empty() || closed_; });
    if (full_.empty()) return nullptr;
    const size_t i = full_.front();
    full_.erase(full_.begin());
    return &slots_[i];
  }
  void release(Slot* s) {
    {
      std::lock_guard lk(m_);
      free_.push_back(size_t(s - slots_.data()));
    }
    cv_.notify_all();
  }
  void fail(std::exception_ptr e) {
    {
      std::lock_guard lk(m_);
      if (!error_) error_ = e;
      failed_ = true;
    }
    cv_.notify_all();
  }
  std::exception_ptr error() {
    std::lock_guard lk(m_);
    return error_;
  }

 private:
  std::vector<Slot> slots_;
  std::vector<size_t> free_, full_;
  std::mutex m_;
  std::condition_variable cv_;
  bool closed_ = false, failed_ = false;
  std::exception_ptr error_;
};

void check_job(const Compositor& comp, const ExportJob& job, const render::VideoOptions& video) {
  if (int(job.panels.size()) != comp.panels())
    throw Error("export: the layout has " + std::to_string(comp.panels()) + " panel(s), the job " +
                std::to_string(job.panels.size()));
  for (const Curves* c : job.panels)
    if (!c) throw Error("export: a panel has no curves");
  if (job.frames < 1) throw Error("export: no frames to write");
  if (job.overlay && !job.pipelined) throw Error("export: a per-frame overlay needs the pipelined export");
  if (video.width != comp.options().width || video.height != comp.options().height)
    throw Error("export: the video size differs from the compositor's");
}

}  // namespace

long frames_for(double duration_s, double fps) { return std::max(1L, std::lround(duration_s * fps)); }

std::string default_preset(int width, int height) {
  return long(width) * height <= 640L * 480L ? "superfast" : "ultrafast";
}

void export_video(Compositor& comp, const ExportJob& job, const render::VideoOptions& video,
                  const std::filesystem::path& out, const Progress& progress) {
  check_job(comp, job, video);
  if (!job.frames_dir.empty()) std::filesystem::create_directories(job.frames_dir);
  render::VideoOptions vo = video;
  vo.input = render::FrameFormat::yuv420p;
  render::VideoWriter writer(out, vo);  // removes its temporary file unless finished
  const double fps = video.fps;
  const std::string name = out.filename().string();
  Rows rows;

  if (!job.pipelined) {
    FrameSink sink(writer, job.frames_dir);
    for (long k = 0; k < job.frames; ++k) {
      if (progress.stop_requested()) throw Interrupted{};
      const double t = job.start_s + double(k) / fps;
      rows.at(job, t);
      sink.put(comp.compose(rows.ptrs, t), k);
      progress(k + 1, job.frames, name);
    }
    writer.finish();
    return;
  }

  // Three buffers: one being filled, one being encoded, one spare so neither side waits on a
  // single slow frame.
  FrameQueue queue(3, video.width, video.height);
  std::thread encoder([&] {
    try {
      FramePost post(comp.options());
      FrameSink sink(writer, job.frames_dir);
      while (FrameQueue::Slot* s = queue.next()) {
        if (job.overlay) job.overlay(s->index, s->rgba);
        post.apply(s->rgba, s->marks);
        sink.put(s->rgba, s->index);
        const long index = s->index;
        queue.release(s);
        progress(index + 1, job.frames, name);
      }
    } catch (...) {
      queue.fail(std::current_exception());
    }
  });
  auto finish_thread = [&] {
    queue.close();
    if (encoder.joinable()) encoder.join();
  };
  try {
    FrameMarks marks[2];
    // Reads frame j (drawn into buffer j % 2) into a free slot and hands it to the encoder.
    auto hand_off = [&](long j) {
      FrameQueue::Slot* s = queue.acquire();  // waits while the encoder is three frames behind
      if (!s) return false;                   // the encoder failed: its error is rethrown below
      comp.read_frame(int(j % 2), s->rgba);
      s->marks = std::move(marks[j % 2]);
      s->index = j;
      queue.push(s);
      return true;
    };
    bool ok = true;
    for (long k = 0; k < job.frames && ok; ++k) {
      if (progress.stop_requested()) throw Interrupted{};
      const double t = job.start_s + double(k) / fps;
      rows.at(job, t);
      marks[k % 2] = comp.draw_frame(rows.ptrs, t, int(k % 2));  // rasterised from now on
      if (k > 0) ok = hand_off(k - 1);  // while frame k rasterises, read k - 1 and encode k - 2
    }
    if (ok) hand_off(job.frames - 1);
  } catch (...) {
    queue.fail(std::current_exception());
    finish_thread();
    throw;
  }
  finish_thread();
  if (auto e = queue.error()) std::rethrow_exception(e);
  writer.finish();
}

}  // namespace upperface::cli
