// Audio reading, mono mixing, resampling and WAV writing, on real recordings and hand-made files.
// Crafted WAVs are written byte by byte here (independent of libsndfile); FLAC comes from ffmpeg.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <numbers>
#include <string>
#include <vector>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/speech/audio.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {

void put16(std::string& s, uint32_t v) {
  s += char(v & 0xFF);
  s += char((v >> 8) & 0xFF);
}
void put32(std::string& s, uint32_t v) {
  put16(s, v & 0xFFFF);
  put16(s, v >> 16);
}

// A canonical 44-byte-header WAV. format 1 = PCM, 3 = IEEE float. `declared` overrides the data size.
void write_raw_wav(const fs::path& p, int format, int channels, int rate, int bits, const std::string& data,
                   long declared = -1) {
  std::string s = "RIFF";
  const uint32_t dsize = declared >= 0 ? uint32_t(declared) : uint32_t(data.size());
  put32(s, 36 + dsize);
  s += "WAVEfmt ";
  put32(s, 16);
  put16(s, uint32_t(format));
  put16(s, uint32_t(channels));
  put32(s, uint32_t(rate));
  put32(s, uint32_t(rate * channels * bits / 8));
  put16(s, uint32_t(channels * bits / 8));
  put16(s, uint32_t(bits));
  s += "data";
  put32(s, dsize);
  s += data;
  std::ofstream(p, std::ios::binary) << s;
}

std::string pcm16(const std::vector<double>& x) {
  std::string s;
  for (double v : x) put16(s, uint32_t(uint16_t(int16_t(std::lround(v * 32767.0)))));
  return s;
}

std::vector<double> sine(double hz, int rate, int n, double amp = 0.5) {
  std::vector<double> x(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) x[size_t(i)] = amp * std::sin(2 * std::numbers::pi * hz * i / rate);
  return x;
}

// The exception message of read_audio on `p`, or "" when it did not throw.
std::string read_error(const fs::path& p, AudioReadOptions o = {}) {
  try {
    read_audio(p, o);
  } catch (const FileError& e) {
    CHECK(e.path() == p);
    return e.what();
  }
  return "";
}

bool has(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

std::string test_slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

// Raw little-endian 16-bit samples of a canonical PCM WAV's data chunk, found by walking chunks.
std::vector<int16_t> raw_pcm16(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::string b((std::istreambuf_iterator<char>(in)), {});
  size_t pos = 12;
  while (pos + 8 <= b.size()) {
    auto u = [&](size_t k) { return uint32_t(uint8_t(b[k])); };
    uint32_t size = u(pos + 4) | u(pos + 5) << 8 | u(pos + 6) << 16 | u(pos + 7) << 24;
    if (b.compare(pos, 4, "data") == 0) {
      std::vector<int16_t> out(size / 2);
      for (size_t i = 0; i < out.size(); ++i)
        out[i] = int16_t(uint16_t(u(pos + 8 + 2 * i) | u(pos + 9 + 2 * i) << 8));
      return out;
    }
    pos += 8 + size + (size & 1);
  }
  return {};
}

}  // namespace

TEST_CASE("real WAVs at 16, 20 and 44.1 kHz read with their rate, length and exact samples") {
  REQUIRE_SHARED("data/pitch/fda_ue/rl001.wav");
  REQUIRE_SHARED("data/speech/mfa/acoustic_corpus.wav");
  REQUIRE_SHARED("data/speech/parselmouth/the_north_wind_and_the_sun.wav");
  struct Case {
    const char* rel;
    int rate;
    double approx_s;
  };
  for (const Case& c : {Case{"data/speech/mfa/acoustic_corpus.wav", 16000, 26.7},
                        Case{"data/pitch/fda_ue/rl001.wav", 20000, 1.5},
                        Case{"data/speech/parselmouth/the_north_wind_and_the_sun.wav", 44100, 1.28}}) {
    CAPTURE(c.rel);
    const Audio a = read_audio(test::shared(c.rel));
    CHECK(a.sample_rate == c.rate);
    CHECK(a.duration_s() == doctest::Approx(c.approx_s).epsilon(0.01));
    const auto raw = raw_pcm16(test::shared(c.rel));
    REQUIRE(raw.size() == a.samples.size());
    double max_diff = 0;
    for (size_t i = 0; i < raw.size(); ++i)
      max_diff = std::max(max_diff, std::abs(a.samples[i] - raw[i] / 32768.0));
    CHECK(max_diff < 1e-7);
  }
}

TEST_CASE("float, 24-bit and stereo WAVs are decoded and mixed to mono") {
  const auto dir = test::scratch("audio_formats");
  const int rate = 22050, n = 2205;
  const auto x = sine(220, rate, n, 0.6);

  SUBCASE("32-bit float stereo: mono is the channel average") {
    std::string d;
    for (int i = 0; i < n; ++i) {
      float l = float(x[size_t(i)]), r = float(-0.2 * x[size_t(i)] + 0.1);
      uint32_t bl, br;
      std::memcpy(&bl, &l, 4);
      std::memcpy(&br, &r, 4);
      put32(d, bl);
      put32(d, br);
    }
    write_raw_wav(dir / "f32.wav", 3, 2, rate, 32, d);
    const Audio a = read_audio(dir / "f32.wav");
    CHECK(a.sample_rate == rate);
    REQUIRE(a.samples.size() == size_t(n));
    double md = 0;
    for (int i = 0; i < n; ++i)
      md = std::max(md, std::abs(a.samples[size_t(i)] - (0.8 * x[size_t(i)] + 0.1) / 2));
    CHECK(md < 1e-6);
  }
  SUBCASE("24-bit PCM mono") {
    std::string d;
    for (int i = 0; i < n; ++i) {
      const int32_t v = int32_t(std::lround(x[size_t(i)] * 8388607.0));
      const uint32_t u = uint32_t(v);
      d += char(u & 0xFF);
      d += char((u >> 8) & 0xFF);
      d += char((u >> 16) & 0xFF);
    }
    write_raw_wav(dir / "i24.wav", 1, 1, rate, 24, d);
    const Audio a = read_audio(dir / "i24.wav");
    REQUIRE(a.samples.size() == size_t(n));
    double md = 0;
    for (int i = 0; i < n; ++i) md = std::max(md, std::abs(a.samples[size_t(i)] - x[size_t(i)]));
    CHECK(md < 1e-6);
  }
  SUBCASE("16-bit PCM with three channels at 48 kHz") {
    std::string d;
    for (int i = 0; i < n; ++i)
      for (int c = 0; c < 3; ++c) put16(d, uint32_t(uint16_t(int16_t(c == 0 ? 3000 : c == 1 ? -600 : 0))));
    write_raw_wav(dir / "i16x3.wav", 1, 3, 48000, 16, d);
    const Audio a = read_audio(dir / "i16x3.wav");
    CHECK(a.sample_rate == 48000);
    CHECK(a.samples.at(100) == doctest::Approx(2400.0 / 3 / 32768).epsilon(1e-5));
  }
}

TEST_CASE("FLAC (made by ffmpeg) decodes to the same samples as its WAV source, a cut FLAC is an error") {
  REQUIRE_SHARED("data/pitch/fda_ue/sb001.wav");
  if (std::system("ffmpeg -version >/dev/null 2>&1") != 0) {
    UPPERFACE_SKIP("ffmpeg is not installed");
  }
  const auto dir = test::scratch("audio_flac");
  const auto wav = test::shared("data/pitch/fda_ue/sb001.wav");
  const auto flac = dir / "sb001.flac";
  const std::string cmd =
      "ffmpeg -nostdin -loglevel error -y -i '" + wav.string() + "' '" + flac.string() + "'";
  REQUIRE(std::system(cmd.c_str()) == 0);
  const Audio w = read_audio(wav), f = read_audio(flac);
  CHECK(f.sample_rate == 20000);
  REQUIRE(f.samples.size() == w.samples.size());
  CHECK(f.samples == w.samples);

  // Keep the first 40 % of the FLAC: its STREAMINFO still promises every sample.
  std::ifstream in(flac, std::ios::binary);
  std::string b((std::istreambuf_iterator<char>(in)), {});
  std::ofstream(dir / "cut.flac", std::ios::binary) << b.substr(0, b.size() * 2 / 5);
  CHECK(has(read_error(dir / "cut.flac"), "truncated"));
}

TEST_CASE("bad audio files each get one clear FileError naming the file") {
  const auto dir = test::scratch("audio_bad");
  CHECK(has(read_error(dir / "missing.wav"), "no such file"));
  CHECK(has(read_error(dir), "is a directory"));

  std::ofstream(dir / "empty.wav").close();
  CHECK(has(read_error(dir / "empty.wav"), "empty file"));

  std::ofstream(dir / "text.wav") << "this is not audio, just some words in a file\n";
  CHECK(has(read_error(dir / "text.wav"), "unsupported or unreadable audio format"));
  CHECK(has(read_error(dir / "text.wav"), (dir / "text.wav").string()));

  const auto x = pcm16(sine(200, 16000, 16000));
  write_raw_wav(dir / "trunc.wav", 1, 1, 16000, 16, x.substr(0, 12000), long(x.size()));
  const auto t = read_error(dir / "trunc.wav");
  CHECK(has(t, "truncated"));
  CHECK(has(t, "32000"));

  write_raw_wav(dir / "zero.wav", 1, 1, 16000, 16, "");
  CHECK(has(read_error(dir / "zero.wav"), "no audio samples"));

  write_raw_wav(dir / "long.wav", 1, 1, 16000, 16, x);
  CHECK(read_error(dir / "long.wav").empty());
  AudioReadOptions o;
  o.max_duration_s = 0.5;
  CHECK(has(read_error(dir / "long.wav", o), "too long"));

  // A header claiming ~37 hours of 8-bit audio at 8 kHz (the data itself is 4 bytes).
  write_raw_wav(dir / "huge.wav", 1, 1, 8000, 8, std::string(4, '\x80'), 0xFFFFFFF0L);
  const auto h = read_error(dir / "huge.wav");
  CHECK((has(h, "truncated") || has(h, "too long")));
}

TEST_CASE("resample keeps a tone in band, removes one above the new Nyquist, and gets the length right") {
  Audio a;
  a.sample_rate = 44100;
  for (double v : sine(1000, 44100, 44100, 0.5)) a.samples.push_back(float(v));
  const Audio b = resample(a, 16000);
  CHECK(b.sample_rate == 16000);
  CHECK(b.samples.size() == 16000);
  const auto ref = sine(1000, 16000, 16000, 0.5);
  double md = 0;
  for (size_t i = 1000; i < 15000; ++i) md = std::max(md, std::abs(b.samples[i] - ref[i]));
  CHECK(md < 2e-3);  // libsamplerate compensates its filter delay: in phase, same amplitude

  Audio hi;
  hi.sample_rate = 44100;
  for (double v : sine(10000, 44100, 44100, 0.5)) hi.samples.push_back(float(v));
  const Audio c = resample(hi, 16000);
  double e = 0;
  for (size_t i = 1000; i < 15000; ++i) e += double(c.samples[i]) * c.samples[i];
  CHECK(std::sqrt(e / 14000) < 0.005);  // a 10 kHz tone cannot exist at 16 kHz: filtered out

  const Audio up = resample(b, 48000, ResampleQuality::kFastest);
  CHECK(up.samples.size() == 48000);
  CHECK_THROWS_AS(resample(a, 0), Error);
}

TEST_CASE("write_wav writes 16-bit mono atomically and round-trips within one quantisation step") {
  const auto dir = test::scratch("audio_write");
  Audio a;
  a.sample_rate = 16000;
  for (double v : sine(300, 16000, 8000, 0.9)) a.samples.push_back(float(v));
  a.samples.push_back(1.7f);  // out of range: clipped, not wrapped
  const auto p = dir / "out.wav";
  std::ofstream(p) << "old contents";
  write_wav(p, a);
  const Audio b = read_audio(p);
  CHECK(b.sample_rate == 16000);
  REQUIRE(b.samples.size() == a.samples.size());
  double md = 0;
  for (size_t i = 0; i + 1 < a.samples.size(); ++i)
    md = std::max(md, double(std::abs(a.samples[i] - b.samples[i])));
  CHECK(md <= 1.0 / 32768 + 1e-6);
  CHECK(b.samples.back() > 0.99f);
  const auto raw = raw_pcm16(p);  // independently: really 16-bit PCM
  REQUIRE(raw.size() == a.samples.size());
  CHECK(raw[0] == 0);
  int files = 0;
  for (const auto& e : fs::directory_iterator(dir)) files += e.is_regular_file();
  CHECK(files == 1);  // no temporary file left behind

  Audio bad = a;
  bad.samples[10] = std::nanf("");
  CHECK_THROWS_AS(write_wav(dir / "nan.wav", bad), FileError);
  CHECK_FALSE(fs::exists(dir / "nan.wav"));

  bool threw = false;
  try {
    write_wav(dir / "no_such_dir" / "x.wav", a);
  } catch (const FileError& e) {
    threw = true;
    CHECK(has(e.what(), "no_such_dir"));
  }
  CHECK(threw);
}

TEST_CASE("decode_audio reads bytes in memory as read_audio reads the file, with the same checks") {
  const auto dir = test::scratch("audio_bytes");
  const auto x = pcm16(sine(220, 16000, 8000));
  write_raw_wav(dir / "a.wav", 1, 1, 16000, 16, x);
  const std::string bytes = test_slurp(dir / "a.wav");
  const Audio f = read_audio(dir / "a.wav"), m = decode_audio(bytes, "upload");
  CHECK(m.sample_rate == 16000);
  CHECK(m.samples == f.samples);
  // wav_bytes holds the samples write_wav writes.
  write_wav(dir / "b.wav", f);
  const Audio w = decode_audio(wav_bytes(f), "bytes");
  CHECK(w.sample_rate == 16000);
  CHECK(w.samples == read_audio(dir / "b.wav").samples);

  auto error = [](const std::string& b, AudioReadOptions o = {}) -> std::string {
    try {
      decode_audio(b, "upload", o);
    } catch (const FileError& e) {
      CHECK(e.path() == "upload");
      return e.what();
    }
    return "";
  };
  CHECK(has(error(""), "empty"));
  CHECK(has(error("not audio at all, only text"), "unsupported or unreadable"));
  write_raw_wav(dir / "trunc.wav", 1, 1, 16000, 16, x.substr(0, 4000), long(x.size()));
  CHECK(has(error(test_slurp(dir / "trunc.wav")), "truncated"));
  AudioReadOptions o;
  o.max_duration_s = 0.1;
  CHECK_THROWS_AS(decode_audio(bytes, "upload", o), AudioTooLong);
  CHECK_THROWS_AS(read_audio(dir / "a.wav", o), AudioTooLong);
}
