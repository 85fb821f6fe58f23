// The spectrogram panel: core tiles (upperface/speech/spectrogram.hpp) computed and shaded as Praat
// paints them on a worker thread for the visible time range and zoom level, uploaded as GL textures
// and drawn tile by tile (a coarser tile stands in while a finer one is computed).
#pragma once
#include <imgui.h>

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "upperface/speech/spectrogram.hpp"

namespace upperface::viewer {

struct TimeAxis;

enum class SpectrogramBand { kOff, kWide, kNarrow };
const char* spectrogram_band_name(SpectrogramBand b);  // "off", "wide", "narrow"

class SpectrogramView {
 public:
  SpectrogramView();
  ~SpectrogramView();  // stops the worker; call release_gl() first while the GL context lives
  SpectrogramView(const SpectrogramView&) = delete;
  SpectrogramView& operator=(const SpectrogramView&) = delete;

  // The recording (kept by reference until the next call; nullptr: none). Drops every tile.
  void set_audio(const Audio* audio);
  // Band, Praat's dynamic range (dB) and maximum frequency (Hz). A new band or maximum frequency
  // recomputes the tiles; a new dynamic range only reshades them.
  void configure(SpectrogramBand band, float dynamic_range_db, double max_hz);
  SpectrogramBand band() const { return band_; }
  float dynamic_range_db() const { return range_db_; }
  double max_hz() const { return max_hz_; }
  float max_db() const { return max_db_; }  // the autoscaled maximum (Praat's), once known

  // UI thread, once per frame before drawing: uploads the tiles the worker finished.
  void poll();
  // Draws the visible part of the spectrogram over [a, b] on the axis and asks the worker for the
  // tiles it lacks (nearest the playhead first).
  void draw(ImDrawList* dl, ImVec2 a, ImVec2 b, const TimeAxis& axis, double playhead);
  // Visible tiles still missing at the last draw (0: the panel is complete).
  int missing() const { return missing_; }
  // Changes whenever what draw() would show changes (new tiles, new shading): for cache keys.
  unsigned long revision() const { return revision_; }
  long tiles_computed() const;
  void release_gl();

 private:
  struct Texture {
    unsigned id = 0;
    std::shared_ptr<const SpectrogramTile> tile;
    unsigned long last_used = 0;
  };
  struct Done {
    unsigned long generation = 0;
    std::shared_ptr<const SpectrogramTile> tile;
    std::vector<unsigned char> rgba;  // shaded with range_db
    float range_db = 0;
  };
  void restart();
  void worker();
  void upload(const std::shared_ptr<const SpectrogramTile>& tile, const std::vector<unsigned char>& rgba);
  // RGBA of the tile as Praat paints it (white: nothing, black: the maximum). Any thread.
  static void shade(const SpectrogramTile& tile, const SpectrogramTiles& tiles, float max_db, float range_db,
                    std::vector<unsigned char>& rgba);

  const Audio* audio_ = nullptr;
  SpectrogramBand band_ = SpectrogramBand::kWide;
  float range_db_ = 50.0f;
  double max_hz_ = 5000.0;
  float max_db_ = 0;
  bool max_known_ = false;
  std::map<std::int64_t, Texture> textures_;
  unsigned long frame_ = 0, revision_ = 1;
  int missing_ = 0;

  // Shared with the worker (mu_).
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::shared_ptr<SpectrogramTiles> tiles_;
  unsigned long generation_ = 0;
  std::vector<std::pair<int, long>> wanted_;  // level, index: the worker takes the first not done
  std::deque<Done> done_;
  std::deque<std::pair<unsigned long, float>> max_done_;
  float worker_max_db_ = 0, worker_range_db_ = 50.0f;  // the shading the worker applies
  bool need_max_ = false, stop_ = false;
  // The worker reads the audio (and tiles made from it) outside the lock while busy_; restart()
  // waits for it to finish, so that the audio may be freed once set_audio(nullptr) returns.
  bool busy_ = false;
  const Audio* worker_audio_ = nullptr;  // audio_ as of the last restart()
  std::thread thread_;
};

}  // namespace upperface::viewer
