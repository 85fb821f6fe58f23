// Audio file reading (libsndfile), mono mixing, resampling (libsamplerate) and atomic WAV writing.
#include "upperface/speech/audio.hpp"

#include <samplerate.h>
#include <sndfile.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <string>
#include <system_error>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

namespace upperface {

namespace {

namespace fs = std::filesystem;

struct SndCloser {
  SNDFILE* f = nullptr;
  ~SndCloser() {
    if (f) sf_close(f);
  }
};

std::string human_duration(double s) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.1f s (%.2f h)", s, s / 3600.0);
  return buf;
}

uint32_t le32(const unsigned char* p) {
  return uint32_t(p[0]) | uint32_t(p[1]) << 8 | uint32_t(p[2]) << 16 | uint32_t(p[3]) << 24;
}
uint32_t be32(const unsigned char* p) {
  return uint32_t(p[3]) | uint32_t(p[2]) << 8 | uint32_t(p[1]) << 16 | uint32_t(p[0]) << 24;
}
uint64_t le64(const unsigned char* p) { return uint64_t(le32(p)) | uint64_t(le32(p + 4)) << 32; }

// Reads n bytes at offset pos into dst; false when fewer are there.
using ByteReader = std::function<bool(uint64_t pos, unsigned char* dst, size_t n)>;

// libsndfile quietly shortens a WAV whose data chunk claims more bytes than the file holds, so
// we walk the RIFF chunks ourselves and compare the declared data size with what is there.
// Returns an error text, or empty when the file is not RIFF/RF64 or is consistent.
std::string riff_truncation(const ByteReader& read, uint64_t file_size) {
  std::array<unsigned char, 12> head{};
  if (!read(0, head.data(), 12)) return {};
  const std::string id(reinterpret_cast<char*>(head.data()), 4);
  const std::string form(reinterpret_cast<char*>(head.data() + 8), 4);
  if (form != "WAVE" || (id != "RIFF" && id != "RIFX" && id != "RF64" && id != "BW64")) return {};
  const bool big = id == "RIFX";
  uint64_t ds64_data = 0;
  uint64_t pos = 12;
  while (pos + 8 <= file_size) {
    std::array<unsigned char, 8> ch{};
    if (!read(pos, ch.data(), 8)) break;
    const std::string cid(reinterpret_cast<char*>(ch.data()), 4);
    uint64_t size = big ? be32(ch.data() + 4) : le32(ch.data() + 4);
    if (cid == "ds64") {
      std::array<unsigned char, 16> ds{};
      if (read(pos + 8, ds.data(), 16)) ds64_data = le64(ds.data() + 8);
    }
    if (cid == "data") {
      if (size == 0xFFFFFFFFu && ds64_data > 0) size = ds64_data;
      if (size == 0xFFFFFFFFu || size == 0) return {};  // streamed: length unknown, read to the end
      const uint64_t have = file_size - (pos + 8);
      if (size > have)
        return "truncated: the header declares " + std::to_string(size) +
               " bytes of audio but the file holds " + std::to_string(have);
      return {};
    }
    pos += 8 + size + (size & 1);
  }
  return {};
}

// The checks and the decoding shared by files and bytes in memory: `f` is open, `name` names the
// source in errors.
Audio decode_open(SNDFILE* f, const SF_INFO& info, const fs::path& path, const std::string& truncation,
                  const AudioReadOptions& options) {
  if (info.samplerate <= 0 || info.samplerate > 1'000'000)
    throw FileError(path, "implausible sample rate " + std::to_string(info.samplerate) + " Hz");
  if (info.channels <= 0 || info.channels > 1024)
    throw FileError(path, "implausible channel count " + std::to_string(info.channels));
  if (!truncation.empty()) throw FileError(path, truncation);
  if (info.frames == 0) throw FileError(path, "holds no audio samples (zero-length stream)");
  // FLAC without a total in STREAMINFO reports an unknown (huge) length: read to the end then.
  const bool length_known = info.frames > 0 && info.frames < SF_COUNT_MAX / 2;
  const double max_frames = options.max_duration_s * info.samplerate;
  if (length_known && double(info.frames) > max_frames)
    throw AudioTooLong(path, "too long: " + human_duration(double(info.frames) / info.samplerate) +
                                 ", the limit is " + human_duration(options.max_duration_s));

  Audio out;
  out.sample_rate = info.samplerate;
  if (length_known) out.samples.reserve(size_t(info.frames));
  const int ch = info.channels;
  const sf_count_t block = 8192;
  std::vector<float> buf(size_t(block) * size_t(ch));
  const float inv = 1.0f / float(ch);
  for (;;) {
    const sf_count_t got = sf_readf_float(f, buf.data(), block);
    if (got <= 0) break;
    for (sf_count_t i = 0; i < got; ++i) {
      float s = 0;
      for (int c = 0; c < ch; ++c) s += buf[size_t(i) * size_t(ch) + size_t(c)];
      out.samples.push_back(s * inv);
    }
    if (double(out.samples.size()) > max_frames)
      throw AudioTooLong(path, "too long: more than the limit of " + human_duration(options.max_duration_s));
  }
  if (sf_error(f) != SF_ERR_NO_ERROR)
    throw FileError(path, std::string("decoding failed: ") + sf_strerror(f));
  if (length_known && sf_count_t(out.samples.size()) < info.frames)
    throw FileError(path, "truncated: the header declares " + std::to_string(info.frames) +
                              " sample frames but only " + std::to_string(out.samples.size()) +
                              " could be read");
  if (out.samples.empty()) throw FileError(path, "holds no audio samples (zero-length stream)");
  for (float s : out.samples)
    if (!std::isfinite(s)) throw FileError(path, "contains non-finite (NaN or infinite) samples");
  return out;
}

// libsndfile's virtual I/O over a byte buffer (read only).
struct MemFile {
  std::string_view bytes;
  sf_count_t pos = 0;
};
sf_count_t mem_length(void* u) { return sf_count_t(static_cast<MemFile*>(u)->bytes.size()); }
sf_count_t mem_seek(sf_count_t off, int whence, void* u) {
  auto* m = static_cast<MemFile*>(u);
  const sf_count_t n = sf_count_t(m->bytes.size());
  const sf_count_t base = whence == SEEK_SET ? 0 : whence == SEEK_CUR ? m->pos : n;
  m->pos = std::clamp<sf_count_t>(base + off, 0, n);
  return m->pos;
}
sf_count_t mem_read(void* dst, sf_count_t count, void* u) {
  auto* m = static_cast<MemFile*>(u);
  const sf_count_t n = std::clamp<sf_count_t>(count, 0, sf_count_t(m->bytes.size()) - m->pos);
  std::memcpy(dst, m->bytes.data() + m->pos, size_t(n));
  m->pos += n;
  return n;
}
sf_count_t mem_write(const void*, sf_count_t, void*) { return 0; }
sf_count_t mem_tell(void* u) { return static_cast<MemFile*>(u)->pos; }

}  // namespace

Audio read_audio(const fs::path& path, const AudioReadOptions& options) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw FileError(path, "no such file");
  if (fs::is_directory(path, ec)) throw FileError(path, "is a directory, not an audio file");
  const uint64_t file_size = fs::file_size(path, ec);
  if (ec) throw FileError(path, "cannot read its size: " + ec.message());
  if (file_size == 0) throw FileError(path, "empty file (0 bytes)");

  SF_INFO info{};
  SndCloser f{sf_open(path.c_str(), SFM_READ, &info)};
  if (!f.f)
    throw FileError(path, std::string("unsupported or unreadable audio format (libsndfile: ") +
                              sf_strerror(nullptr) + ")");
  std::ifstream in(path, std::ios::binary);
  const ByteReader read = [&](uint64_t pos, unsigned char* dst, size_t n) {
    in.clear();
    in.seekg(std::streamoff(pos));
    return bool(in.read(reinterpret_cast<char*>(dst), std::streamsize(n)));
  };
  return decode_open(f.f, info, path, riff_truncation(read, file_size), options);
}

Audio decode_audio(std::string_view bytes, const fs::path& name, const AudioReadOptions& options) {
  if (bytes.empty()) throw FileError(name, "empty file (0 bytes)");
  MemFile mem{bytes, 0};
  SF_VIRTUAL_IO io{&mem_length, &mem_seek, &mem_read, &mem_write, &mem_tell};
  SF_INFO info{};
  SndCloser f{sf_open_virtual(&io, SFM_READ, &info, &mem)};
  if (!f.f)
    throw FileError(name, std::string("unsupported or unreadable audio format (libsndfile: ") +
                              sf_strerror(nullptr) + ")");
  const ByteReader read = [&](uint64_t pos, unsigned char* dst, size_t n) {
    if (pos > bytes.size() || bytes.size() - pos < n) return false;
    std::memcpy(dst, bytes.data() + pos, n);
    return true;
  };
  return decode_open(f.f, info, name, riff_truncation(read, bytes.size()), options);
}

std::string wav_bytes(const Audio& audio) {
  if (audio.sample_rate <= 0) throw Error("wav_bytes: the audio has no sample rate");
  const uint32_t n = uint32_t(audio.samples.size()), data = n * 2;
  std::string out;
  out.reserve(44 + data);
  auto u32 = [&](uint32_t v) {
    for (int i = 0; i < 4; ++i) out += char((v >> (8 * i)) & 0xff);
  };
  auto u16 = [&](uint32_t v) {
    out += char(v & 0xff);
    out += char((v >> 8) & 0xff);
  };
  out += "RIFF";
  u32(36 + data);
  out += "WAVEfmt ";
  u32(16);
  u16(1);  // PCM
  u16(1);  // mono
  u32(uint32_t(audio.sample_rate));
  u32(uint32_t(audio.sample_rate) * 2);
  u16(2);
  u16(16);
  out += "data";
  u32(data);
  for (float s : audio.samples) {
    const float c = std::isfinite(s) ? std::clamp(s, -1.0f, 1.0f) : 0.0f;
    u16(uint32_t(uint16_t(int16_t(std::lround(c * 32767.0f)))));
  }
  return out;
}

Audio resample(const Audio& audio, int rate, ResampleQuality quality) {
  if (rate <= 0 || rate > 1'000'000) throw Error("resample: bad target rate " + std::to_string(rate));
  if (audio.sample_rate <= 0) throw Error("resample: the input has no sample rate");
  if (rate == audio.sample_rate || audio.samples.empty()) {
    Audio copy = audio;
    copy.sample_rate = rate;
    return copy;
  }
  const double ratio = double(rate) / audio.sample_rate;
  const size_t n_out = size_t(std::llround(double(audio.samples.size()) * ratio));
  Audio out;
  out.sample_rate = rate;
  // A little headroom: the converter may emit a few samples more than the rounded length.
  out.samples.assign(n_out + 16, 0.0f);
  const int type = quality == ResampleQuality::kBest     ? SRC_SINC_BEST_QUALITY
                   : quality == ResampleQuality::kMedium ? SRC_SINC_MEDIUM_QUALITY
                                                         : SRC_SINC_FASTEST;
  int err = 0;
  SRC_STATE* st = src_new(type, 1, &err);
  if (!st) throw Error(std::string("resample: ") + src_strerror(err));
  SRC_DATA d{};
  d.data_in = audio.samples.data();
  d.input_frames = long(audio.samples.size());
  d.data_out = out.samples.data();
  d.output_frames = long(out.samples.size());
  d.src_ratio = ratio;
  d.end_of_input = 1;
  size_t produced = 0;
  // One call with end_of_input flushes the filter tail; loop in case the output fills early.
  while (true) {
    err = src_process(st, &d);
    if (err) break;
    produced += size_t(d.output_frames_gen);
    d.data_in += d.input_frames_used;
    d.input_frames -= d.input_frames_used;
    d.data_out += d.output_frames_gen;
    d.output_frames -= d.output_frames_gen;
    if (d.output_frames_gen == 0 || d.output_frames <= 0) break;
  }
  src_delete(st);
  if (err) throw Error(std::string("resample: ") + src_strerror(err));
  out.samples.resize(std::min(produced, n_out));
  out.samples.resize(n_out, 0.0f);  // exact length: round(n * ratio)
  return out;
}

void write_wav(const fs::path& path, const Audio& audio) {
  if (audio.sample_rate <= 0) throw FileError(path, "cannot write audio without a sample rate");
  for (float s : audio.samples)
    if (!std::isfinite(s)) throw FileError(path, "cannot write non-finite (NaN or infinite) samples");
  write_atomic(path, [&](const fs::path& tmp) {
    SF_INFO info{};
    info.samplerate = audio.sample_rate;
    info.channels = 1;
    info.format = SF_FORMAT_WAV | SF_FORMAT_PCM_16;
    SNDFILE* f = sf_open(tmp.c_str(), SFM_WRITE, &info);
    if (!f) throw FileError(path, std::string("cannot create the file: ") + sf_strerror(nullptr));
    sf_command(f, SFC_SET_CLIPPING, nullptr, SF_TRUE);  // clip rather than wrap around
    const sf_count_t n = sf_count_t(audio.samples.size());
    const sf_count_t wrote = n > 0 ? sf_writef_float(f, audio.samples.data(), n) : 0;
    const std::string werr = sf_strerror(f);
    const int cerr = sf_close(f);
    if (wrote != n || cerr != 0) throw FileError(path, "writing failed (" + werr + ")");
  });
}

}  // namespace upperface
