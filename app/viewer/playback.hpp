// Audio playback through SDL2 whose sample clock drives the viewer's time (or a silent clock).
#pragma once
#include <SDL2/SDL.h>

#include <atomic>
#include <mutex>
#include <string>
#include <vector>

#include "upperface/base/types.hpp"

namespace upperface::viewer {

// Plays mono audio at a speed of 0.25x..2x (by resampling: the pitch changes with the speed).
// time_s() is the playhead: while playing it is derived from the sample position the audio
// device consumed, so the head and the sound never drift apart. Without a sound device, or
// with a manual clock (scripted runs), it advances by wall-clock or by step() instead.
class Playback {
 public:
  enum class ClockMode { kDevice, kManual };
  explicit Playback(ClockMode mode);
  ~Playback();
  Playback(const Playback&) = delete;
  Playback& operator=(const Playback&) = delete;

  void set_audio(const Audio* audio);  // not owned; must outlive playback or be reset
  bool has_device() const { return device_ != 0; }
  const std::string& status() const { return status_; }

  void play();
  void pause();
  bool playing() const { return playing_.load(); }
  void seek(double t_s);
  double time_s() const;
  void set_speed(double speed);  // clamped to [0.25, 2]
  double speed() const { return speed_.load(); }
  // Loop [a, b] (e.g. the current IPU); b <= a turns looping off.
  void set_loop(double a_s, double b_s);
  bool looping() const { return loop_b_ > loop_a_; }
  // Manual clock: advance the playhead by dt seconds of playback (times the speed).
  void step(double dt_s);
  // Called once per UI frame: stops at the end, applies the loop for the silent clock.
  void update();

 private:
  static void callback(void* self, Uint8* stream, int len);
  void fill(float* out, int n);
  double duration_s() const;

  ClockMode mode_;
  SDL_AudioDeviceID device_ = 0;
  int device_rate_ = 0;
  std::string status_;
  const Audio* audio_ = nullptr;
  mutable std::mutex mu_;                   // guards pos_, cb_pos_, cb_time_, loop_
  double pos_ = 0;                          // source position in seconds at the end of the last callback
  double cb_pos_ = 0;                       // position at the start of the last callback's buffer
  double cb_time_ = 0;                      // wall clock (s) when the last callback ran
  double silent_t0_ = 0, silent_pos0_ = 0;  // silent clock origin
  double loop_a_ = 0, loop_b_ = 0;
  std::atomic<bool> playing_{false};
  std::atomic<double> speed_{1.0};
};

double wall_seconds();

}  // namespace upperface::viewer
