// The source-video panel's worker, cache and texture.
#include "video_panel.hpp"

#include <GL/gl.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "upperface/base/error.hpp"

namespace upperface::viewer {

namespace {
constexpr size_t kCacheFrames = 48;  // about 2 s at 25 fps
constexpr long kAhead = 12;          // frames decoded past the playhead while playing
constexpr int kMaxWidth = 960;       // frames wider than this are scaled down once, on the worker
}  // namespace

VideoPanel::VideoPanel() : thread_([this] { worker(); }) {}

VideoPanel::~VideoPanel() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void VideoPanel::release_gl() {
  if (tex_) {
    GLuint t = tex_;
    glDeleteTextures(1, &t);
  }
  tex_ = 0;
  tex_w_ = tex_h_ = 0;
  shown_ = -1;
}

void VideoPanel::close() {
  std::lock_guard<std::mutex> lock(mu_);
  reader_.reset();
  cache_.clear();
  request_ = -1;
  ++generation_;
  reader_info_ = {};
  error_.clear();
  path_.clear();
  wanted_ = -1;
  shown_ = -1;
  shown_rgba_.release();
}

void VideoPanel::open(const std::optional<SessionVideo>& video, double recording_s) {
  close();
  release_gl();
  if (!video) return;
  path_ = video->path;
  recording_s_ = recording_s;
  try {
    auto reader = std::make_unique<video::VideoReader>(video->path);
    video::check_video_offset(video->offset_s, recording_s, reader->info(), video->path);
    offset_s_ = video->offset_s;
    std::lock_guard<std::mutex> lock(mu_);
    reader_info_ = reader->info();
    scale_ = reader_info_.width > kMaxWidth ? double(kMaxWidth) / reader_info_.width : 1.0;
    reader_ = std::move(reader);
  } catch (const std::exception& e) {
    error_ = "video not shown: " + describe(e);
  }
}

void VideoPanel::set_offset(double offset_s) {
  if (!has_video()) throw Error("the session has no video");
  video::check_video_offset(offset_s, recording_s_, reader_info_, path_);
  offset_s_ = offset_s;
}

long VideoPanel::decoded() const {
  std::lock_guard<std::mutex> lock(mu_);
  return decoded_;
}

long VideoPanel::seeks() const {
  std::lock_guard<std::mutex> lock(mu_);
  return reader_ ? reader_->seeks() : 0;
}

void VideoPanel::worker() {
  std::unique_lock<std::mutex> lock(mu_);
  cv::Mat bgr, rgba;
  for (;;) {
    // The wanted frame first; then, while playing, the next ones not cached yet.
    long job = -1;
    auto pick = [&] {
      job = -1;
      if (!reader_ || request_ < 0) return false;
      if (!cache_.count(request_)) {
        job = request_;
        return true;
      }
      if (!ahead_) return false;
      for (long k = request_ + 1; k <= request_ + kAhead && k < reader_info_.frames; ++k)
        if (!cache_.count(k)) {
          job = k;
          return true;
        }
      return false;
    };
    cv_.wait(lock, [&] { return stop_ || pick(); });
    if (stop_) return;
    const unsigned long gen = generation_;
    video::VideoReader* reader = reader_.get();
    const double scale = scale_;
    lock.unlock();
    const bool ok = reader->read(job, bgr);
    if (ok) {
      if (scale != 1.0) cv::resize(bgr, bgr, cv::Size(), scale, scale, cv::INTER_AREA);
      cv::cvtColor(bgr, rgba, cv::COLOR_BGR2RGBA);
    }
    lock.lock();
    if (gen != generation_) continue;
    ++decoded_;
    cache_[job] = ok ? rgba.clone() : cv::Mat();  // an empty frame: past the decodable end
    // Keep the frames nearest the request.
    while (cache_.size() > kCacheFrames) {
      auto far = cache_.begin();
      for (auto it = cache_.begin(); it != cache_.end(); ++it)
        if (std::labs(it->first - request_) > std::labs(far->first - request_)) far = it;
      cache_.erase(far);
    }
  }
}

void VideoPanel::update(double t, bool playing) {
  if (!has_video()) return;
  std::unique_lock<std::mutex> lock(mu_);
  const long k = reader_ ? reader_->frame_at(t - offset_s_) : -1;
  wanted_ = k >= 0 && k < reader_info_.frames ? k : -1;
  if (wanted_ < 0) {  // no frame at this time: the panel says so and draws none
    request_ = -1;
    shown_ = -1;
    return;
  }
  if (request_ != wanted_ || ahead_ != playing) {
    request_ = wanted_;
    ahead_ = playing;
    lock.unlock();
    cv_.notify_all();
    lock.lock();
  }
  if (shown_ == wanted_) return;
  const auto it = cache_.find(wanted_);
  if (it == cache_.end() || it->second.empty()) return;  // the last frame stays until this one is decoded
  shown_rgba_ = it->second;
  lock.unlock();
  if (!tex_ || tex_w_ != shown_rgba_.cols || tex_h_ != shown_rgba_.rows) {
    release_gl();
    GLuint id = 0;
    glGenTextures(1, &id);
    glBindTexture(GL_TEXTURE_2D, id);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA, shown_rgba_.cols, shown_rgba_.rows, 0, GL_RGBA, GL_UNSIGNED_BYTE,
                 shown_rgba_.data);
    tex_ = id;
    tex_w_ = shown_rgba_.cols;
    tex_h_ = shown_rgba_.rows;
  } else {
    glBindTexture(GL_TEXTURE_2D, tex_);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, tex_w_, tex_h_, GL_RGBA, GL_UNSIGNED_BYTE, shown_rgba_.data);
  }
  shown_ = wanted_;
}

bool VideoPanel::pixel(int x, int y, int rgb[3]) const {
  if (shown_rgba_.empty()) return false;
  const int sx = std::clamp(int(std::floor((x + 0.5) * scale_)), 0, shown_rgba_.cols - 1);
  const int sy = std::clamp(int(std::floor((y + 0.5) * scale_)), 0, shown_rgba_.rows - 1);
  const auto& p = shown_rgba_.at<cv::Vec4b>(sy, sx);
  for (int c = 0; c < 3; ++c) rgb[c] = p[c];
  return true;
}

}  // namespace upperface::viewer
