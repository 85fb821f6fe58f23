// The spectrogram panel's worker, tile textures and drawing.
#include "spectrogram_view.hpp"

#include <GL/gl.h>

#include <algorithm>
#include <cmath>

#include "viewer.hpp"

namespace upperface::viewer {

namespace {
constexpr size_t kMaxTextures = 128;  // 256 x 320 RGBA each: 42 MB at most
constexpr int kFallbackLevels = 4;    // coarser levels tried while a tile is computed
std::int64_t key(int level, long index) { return (std::int64_t(level) << 48) + std::int64_t(index); }
}  // namespace

const char* spectrogram_band_name(SpectrogramBand b) {
  switch (b) {
    case SpectrogramBand::kOff:
      return "off";
    case SpectrogramBand::kWide:
      return "wide";
    case SpectrogramBand::kNarrow:
      return "narrow";
  }
  return "?";
}

SpectrogramView::SpectrogramView() : thread_([this] { worker(); }) {}

SpectrogramView::~SpectrogramView() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

void SpectrogramView::release_gl() {
  for (auto& [k, t] : textures_)
    if (t.id) {
      GLuint id = t.id;
      glDeleteTextures(1, &id);
    }
  textures_.clear();
  ++revision_;
}

void SpectrogramView::set_audio(const Audio* audio) {
  audio_ = audio;
  restart();
}

void SpectrogramView::configure(SpectrogramBand band, float dynamic_range_db, double max_hz) {
  const bool retile = band != band_ || max_hz != max_hz_;
  const bool reshade = dynamic_range_db != range_db_;
  band_ = band;
  range_db_ = std::clamp(dynamic_range_db, 10.0f, 120.0f);
  max_hz_ = std::clamp(max_hz, 500.0, 20000.0);
  if (retile) {
    restart();
  } else if (reshade) {
    std::shared_ptr<SpectrogramTiles> tiles;
    {
      std::lock_guard<std::mutex> lock(mu_);
      worker_range_db_ = range_db_;
      tiles = tiles_;
    }
    std::vector<unsigned char> px;
    for (auto& [k, t] : textures_) {
      if (!tiles) break;
      shade(*t.tile, *tiles, max_db_, range_db_, px);
      glBindTexture(GL_TEXTURE_2D, t.id);
      glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
      glTexSubImage2D(GL_TEXTURE_2D, 0, 0, 0, kSpectrogramTileColumns, t.tile->bins, GL_RGBA,
                      GL_UNSIGNED_BYTE, px.data());
    }
    ++revision_;
  }
}

void SpectrogramView::restart() {
  release_gl();
  max_known_ = false;
  std::shared_ptr<SpectrogramTiles> tiles;
  if (audio_ && !audio_->samples.empty() && band_ != SpectrogramBand::kOff) {
    SpectrogramOptions o = band_ == SpectrogramBand::kWide ? kWideBand : kNarrowBand;
    o.max_hz = max_hz_;
    tiles = std::make_shared<SpectrogramTiles>(*audio_, o);
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    tiles_ = tiles;
    worker_audio_ = tiles ? audio_ : nullptr;
    ++generation_;
    wanted_.clear();
    done_.clear();
    max_done_.clear();
    worker_range_db_ = range_db_;
    need_max_ = tiles != nullptr;
  }
  cv_.notify_all();
  // The worker may still be reading the previous audio: the caller frees it once this returns.
  std::unique_lock<std::mutex> lock(mu_);
  cv_.wait(lock, [&] { return !busy_; });
}

long SpectrogramView::tiles_computed() const {
  std::lock_guard<std::mutex> lock(mu_);
  return tiles_ ? tiles_->computed() : 0;
}

void SpectrogramView::worker() {
  std::unique_lock<std::mutex> lock(mu_);
  for (;;) {
    cv_.wait(lock, [&] { return stop_ || need_max_ || (!wanted_.empty() && tiles_); });
    if (stop_) return;
    auto tiles = tiles_;
    const Audio* audio = worker_audio_;
    const unsigned long gen = generation_;
    if (need_max_ && tiles && audio) {
      need_max_ = false;
      busy_ = true;
      lock.unlock();
      // Praat's autoscaling maximum, from columns spread over the whole recording (one per 10 ms
      // at most), so that every tile is shaded alike.
      SpectrogramAnalyzer a(*audio, tiles->options());
      const double dur = audio->duration_s();
      const float m = spectrogram_max_db(a, dur, 6.0f, std::clamp(int(dur / 0.01), 1, 2000));
      lock.lock();
      busy_ = false;
      cv_.notify_all();
      if (gen == generation_) {
        max_done_.emplace_back(gen, m);
        worker_max_db_ = m;
      }
      continue;
    }
    // The first wanted tile that is not cached yet.
    std::pair<int, long> job{-1, 0};
    while (!wanted_.empty()) {
      job = wanted_.front();
      wanted_.erase(wanted_.begin());
      if (!tiles->peek(job.first, job.second)) break;
      job.first = -1;
    }
    if (job.first < 0) continue;
    const float max_db = worker_max_db_, range_db = worker_range_db_;
    busy_ = true;
    lock.unlock();
    Done d{gen, tiles->get(job.first, job.second), {}, range_db};
    shade(*d.tile, *tiles, max_db, range_db, d.rgba);
    lock.lock();
    busy_ = false;
    cv_.notify_all();
    if (gen == generation_) done_.push_back(std::move(d));
  }
}

void SpectrogramView::shade(const SpectrogramTile& tile, const SpectrogramTiles& tiles, float max_db,
                            float range_db, std::vector<unsigned char>& px) {
  const SpectrogramShading s{max_db, range_db, 6.0f};
  px.resize(size_t(kSpectrogramTileColumns) * size_t(tile.bins) * 4);
  const double first = tiles.bin_centre_hz(0), step = tiles.bin_hz();
  for (int b = 0; b < tile.bins; ++b) {
    const double pre = s.preemphasis_db(first + b * step);  // once per row, not per value
    for (int c = 0; c < kSpectrogramTileColumns; ++c) {
      // Praat: white where there is nothing, black at the maximum.
      const auto v =
          (unsigned char)std::lround(255.0f * (1.0f - s.darkness_emphasised(double(tile.at(c, b)) + pre)));
      unsigned char* p = &px[(size_t(b) * kSpectrogramTileColumns + size_t(c)) * 4];
      p[0] = p[1] = p[2] = v;
      p[3] = 255;
    }
  }
}

void SpectrogramView::upload(const std::shared_ptr<const SpectrogramTile>& tile,
                             const std::vector<unsigned char>& px) {
  GLuint id = 0;
  glGenTextures(1, &id);
  glBindTexture(GL_TEXTURE_2D, id);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA, kSpectrogramTileColumns, tile->bins, 0, GL_RGBA, GL_UNSIGNED_BYTE,
               px.data());
  textures_[key(tile->level, tile->index)] = Texture{id, tile, frame_};
  // Least recently drawn textures go first.
  while (textures_.size() > kMaxTextures) {
    auto oldest = textures_.begin();
    for (auto it = textures_.begin(); it != textures_.end(); ++it)
      if (it->second.last_used < oldest->second.last_used) oldest = it;
    GLuint old = oldest->second.id;
    glDeleteTextures(1, &old);
    textures_.erase(oldest);
  }
  ++revision_;
}

void SpectrogramView::poll() {
  ++frame_;
  std::deque<Done> done;
  unsigned long gen = 0;
  std::shared_ptr<SpectrogramTiles> tiles;
  {
    std::lock_guard<std::mutex> lock(mu_);
    gen = generation_;
    tiles = tiles_;
    for (auto& [g, m] : max_done_)
      if (g == gen) {
        max_db_ = m;
        max_known_ = true;
      }
    max_done_.clear();
    if (max_known_) done.swap(done_);
  }
  for (auto& d : done) {
    if (d.generation != gen || !tiles) continue;
    // Shaded before the dynamic range last changed: shade again here (rare).
    if (d.range_db != range_db_) shade(*d.tile, *tiles, max_db_, range_db_, d.rgba);
    upload(d.tile, d.rgba);
  }
}

void SpectrogramView::draw(ImDrawList* dl, ImVec2 a, ImVec2 b, const TimeAxis& axis, double playhead) {
  missing_ = 0;
  std::shared_ptr<SpectrogramTiles> tiles;
  {
    std::lock_guard<std::mutex> lock(mu_);
    tiles = tiles_;
  }
  if (!tiles || !audio_) return;
  const double dur = audio_->duration_s();
  const int level = spectrogram_level_for(axis.seconds_per_pixel());
  const auto [i0, i1] = tiles->tile_range(level, axis.t0, axis.t1);
  const float x_end = axis.x(dur);
  dl->PushClipRect({std::max(a.x, axis.x0), a.y}, {std::min({b.x, axis.x1, x_end}), b.y}, true);
  std::vector<std::pair<int, long>> wanted;
  auto draw_tile = [&](const Texture& t) {
    const SpectrogramTile& tile = *t.tile;
    const double t1 = tile.t0 + kSpectrogramTileColumns * tile.dt;
    // Rows: the bottom of the panel is 0 Hz, the top the analysed maximum.
    dl->AddImage(ImTextureID(intptr_t(t.id)), {axis.x(tile.t0), a.y}, {axis.x(t1), b.y}, {0, 1}, {1, 0});
  };
  // The tiles are opaque: drawn without blending, llvmpipe writes the texels instead of mixing.
  dl->AddCallback(opaque_draw, nullptr);
  for (long i = i0; i <= i1; ++i) {
    auto it = textures_.find(key(level, i));
    if (it != textures_.end()) {
      it->second.last_used = frame_;
      draw_tile(it->second);
      continue;
    }
    ++missing_;
    wanted.push_back({level, i});
    // A coarser tile covering this one stands in meanwhile.
    for (int up = 1; up <= kFallbackLevels && level + up <= 20; ++up) {
      auto c = textures_.find(key(level + up, i >> up));
      if (c != textures_.end()) {
        c->second.last_used = frame_;
        draw_tile(c->second);
        break;
      }
    }
  }
  dl->AddCallback(ImDrawCallback_ResetRenderState, nullptr);
  dl->PopClipRect();
  // The playhead's tile first, then outwards; one tile ahead on the right for playing.
  const long ph = tiles->tile_range(level, playhead, playhead).first;
  std::stable_sort(wanted.begin(), wanted.end(), [&](const auto& x, const auto& y) {
    return std::labs(x.second - ph) < std::labs(y.second - ph);
  });
  const long next = i1 + 1;
  if (next <= tiles->tile_range(level, dur, dur).first && !textures_.count(key(level, next)))
    wanted.push_back({level, next});
  {
    std::lock_guard<std::mutex> lock(mu_);
    wanted_ = std::move(wanted);
  }
  cv_.notify_all();
}

}  // namespace upperface::viewer
