// espeak-ng synthesis: samples and word events collected from the synchronous callback.
#include "upperface/speech/synth.hpp"

#include <espeak-ng/speak_lib.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <mutex>

#include "upperface/base/error.hpp"

namespace upperface {

namespace {

std::mutex& engine_mutex() {
  static std::mutex m;
  return m;
}

// Call with the mutex held. espeak-ng keeps global state, so initialise once per process.
void ensure_initialised() {
  static bool done = false;
  if (done) return;
  int rate = espeak_Initialize(AUDIO_OUTPUT_SYNCHRONOUS, 0, nullptr, espeakINITIALIZE_DONT_EXIT);
  if (rate <= 0) throw Error("espeak-ng: cannot initialise (is espeak-ng-data installed?)");
  if (rate != kSynthSampleRate)
    throw Error("espeak-ng: unexpected sample rate " + std::to_string(rate) + " (expected 22050)");
  done = true;
}

struct WordEvent {
  int char_pos = 0;  // 0-based character (code point) index into the text
  long sample = 0;
};

struct Collector {
  std::vector<short> samples;
  std::vector<WordEvent> words;
};

int on_synth(short* wav, int n, espeak_EVENT* ev) {
  Collector* c = nullptr;
  for (espeak_EVENT* e = ev; e && e->type != espeakEVENT_LIST_TERMINATED; ++e) {
    c = static_cast<Collector*>(e->user_data);
    if (e->type == espeakEVENT_WORD && c) c->words.push_back({e->text_position - 1, long(e->sample)});
  }
  if (!c && ev) c = static_cast<Collector*>(ev->user_data);
  if (c && wav && n > 0) c->samples.insert(c->samples.end(), wav, wav + n);
  return 0;
}

// espeak-ng selects a voice by its file name (gmw/en-GB-scotland -> "en-GB-scotland"; en-gb's file is
// "en"), not by its language code: map one to the other.
std::string voice_file(const std::string& language) {
  const espeak_VOICE** v = espeak_ListVoices(nullptr);
  for (; v && *v; ++v) {
    const char* lang = (*v)->languages ? (*v)->languages + 1 : "";
    if (language == lang && (*v)->identifier) {
      std::string id = (*v)->identifier;
      auto slash = id.rfind('/');
      return slash == std::string::npos ? id : id.substr(slash + 1);
    }
  }
  return language;
}

std::vector<std::string> list_voices(const char* languages) {
  espeak_VOICE spec{};
  spec.languages = languages;
  const espeak_VOICE** v = espeak_ListVoices(languages ? &spec : nullptr);
  std::vector<std::string> out;
  for (; v && *v; ++v) {
    if (!languages) {
      // English voices: their first language entry (after the priority byte) starts with "en".
      const char* lang = (*v)->languages ? (*v)->languages + 1 : "";
      if (std::strncmp(lang, "en", 2) == 0) out.emplace_back(lang);
    } else {
      std::string id = (*v)->identifier ? (*v)->identifier : "";
      auto slash = id.rfind('/');
      out.push_back(slash == std::string::npos ? id : id.substr(slash + 1));
    }
  }
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

std::string joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

bool is_edge_punct(unsigned char c) { return c < 0x80 && (std::ispunct(c) != 0); }

struct Token {
  size_t byte_begin = 0, byte_end = 0;
  int char_begin = 0, char_end = 0;
  std::string label;
  int letters = 0;
};

// Whitespace-separated tokens with edge punctuation stripped; tokens that are all punctuation
// (dashes, ellipses) are not words. Typographic quotes and apostrophes are stripped at the edges.
std::vector<Token> tokenize(std::string_view text) {
  std::vector<Token> out;
  int chars = 0;
  size_t i = 0;
  auto is_space = [](unsigned char c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\f' || c == '\v';
  };
  while (i < text.size()) {
    if (is_space((unsigned char)text[i])) {
      ++i;
      ++chars;
      continue;
    }
    Token t;
    t.byte_begin = i;
    t.char_begin = chars;
    while (i < text.size() && !is_space((unsigned char)text[i])) {
      if (((unsigned char)text[i] & 0xC0) != 0x80) ++chars;  // count code points
      ++i;
    }
    t.byte_end = i;
    t.char_end = chars;
    std::string w(text.substr(t.byte_begin, t.byte_end - t.byte_begin));
    for (bool changed = true; changed;) {
      changed = false;
      for (const char* q : {"\u2018", "\u2019", "\u201c", "\u201d", "\u2014", "\u2013", "\u2026"}) {
        size_t n = std::strlen(q);
        if (w.size() >= n && w.compare(0, n, q) == 0) w.erase(0, n), changed = true;
        if (w.size() >= n && w.compare(w.size() - n, n, q) == 0) w.erase(w.size() - n), changed = true;
      }
      while (!w.empty() && is_edge_punct((unsigned char)w.front())) w.erase(0, 1), changed = true;
      while (!w.empty() && is_edge_punct((unsigned char)w.back())) w.pop_back(), changed = true;
    }
    if (w.empty()) continue;
    for (unsigned char c : w)
      if (std::isalnum(c) || c >= 0x80) ++t.letters;
    t.letters = std::max(1, t.letters);
    t.label = w;
    out.push_back(std::move(t));
  }
  return out;
}

// Call with the mutex held (or in a child process of its own).
Collector run_espeak(const std::string& name, const Voice& voice, std::string_view text) {
  Collector col;
  ensure_initialised();
  espeak_SetSynthCallback(on_synth);
  if (espeak_SetVoiceByName(name.c_str()) != EE_OK)
    throw Error("espeak-ng: cannot select voice '" + voice.spec() + "'");
  espeak_SetParameter(espeakRATE, voice.rate, 0);
  espeak_SetParameter(espeakPITCH, voice.pitch, 0);
  espeak_SetParameter(espeakRANGE, voice.range, 0);
  std::string buf(text);
  if (espeak_Synth(buf.c_str(), buf.size() + 1, 0, POS_CHARACTER, 0, espeakCHARS_UTF8, nullptr, &col) !=
      EE_OK)
    throw Error("espeak-ng: synthesis failed");
  espeak_Synchronize();
  return col;
}

std::string voice_file_locked(const std::string& language) {
  std::lock_guard lock(engine_mutex());
  ensure_initialised();
  return voice_file(language);
}

bool write_all(int fd, const void* data, size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t k = ::write(fd, p, n);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return false;
    p += k;
    n -= size_t(k);
  }
  return true;
}

// espeak-ng keeps state across calls in function statics (the pitch-flutter phase of its wave
// generator), so in-process output depends on everything synthesised before. A child forked from
// a parent that never synthesises starts from the same state every time, and several children can
// run at once. Child -> parent on a pipe: u8 ok, then (ok) u64 samples, shorts, u64 events, events
// or (failed) the error text.
Collector run_espeak_isolated(const std::string& name, const Voice& voice, std::string_view text) {
  int fds[2];
  pid_t pid;
  {
    // No parent thread is inside espeak-ng while the child is made.
    std::lock_guard lock(engine_mutex());
    ensure_initialised();
    if (::pipe(fds) != 0)
      throw Error(std::string("espeak-ng: cannot create a pipe: ") + std::strerror(errno));
    pid = ::fork();
    if (pid < 0) {
      ::close(fds[0]);
      ::close(fds[1]);
      throw Error(std::string("espeak-ng: cannot fork: ") + std::strerror(errno));
    }
    if (pid == 0) {  // the child: single-threaded, never returns
      ::close(fds[0]);
      const int fd = fds[1];
      uint8_t ok = 0;
      std::string msg;
      Collector col;
      try {
        col = run_espeak(name, voice, text);
        ok = 1;
      } catch (const std::exception& e) {
        msg = e.what();
      } catch (...) {
        msg = "espeak-ng: unknown failure";
      }
      bool good = write_all(fd, &ok, 1);
      if (ok) {
        const uint64_t ns = col.samples.size(), ne = col.words.size();
        good = good && write_all(fd, &ns, 8) && write_all(fd, col.samples.data(), ns * sizeof(short)) &&
               write_all(fd, &ne, 8) && write_all(fd, col.words.data(), ne * sizeof(WordEvent));
      } else {
        good = good && write_all(fd, msg.data(), msg.size());
      }
      ::_exit(good ? 0 : 1);
    }
  }
  ::close(fds[1]);
  std::string bytes;
  char buf[65536];
  for (;;) {
    const ssize_t k = ::read(fds[0], buf, sizeof buf);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) break;
    bytes.append(buf, size_t(k));
  }
  ::close(fds[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (bytes.empty() || !WIFEXITED(status))
    throw Error("espeak-ng: the synthesis process " +
                std::string(WIFSIGNALED(status) ? "was killed by signal " + std::to_string(WTERMSIG(status))
                                                : "ended without a result"));
  if (bytes[0] != 1) throw Error(bytes.substr(1));
  Collector col;
  size_t at = 1;
  auto take = [&](void* dst, size_t n) {
    if (bytes.size() - at < n) throw Error("espeak-ng: the synthesis process sent a truncated result");
    std::memcpy(dst, bytes.data() + at, n);
    at += n;
  };
  uint64_t ns = 0, ne = 0;
  take(&ns, 8);
  if (ns > (bytes.size() - at) / sizeof(short))
    throw Error("espeak-ng: the synthesis process sent a truncated result");
  col.samples.resize(ns);
  take(col.samples.data(), ns * sizeof(short));
  take(&ne, 8);
  if (ne > (bytes.size() - at) / sizeof(WordEvent))
    throw Error("espeak-ng: the synthesis process sent a truncated result");
  col.words.resize(ne);
  take(col.words.data(), ne * sizeof(WordEvent));
  return col;
}

}  // namespace

Voice Voice::parse(std::string_view spec) {
  Voice v;
  std::string s(spec);
  auto plus = s.find('+');
  v.language = s.substr(0, plus);
  if (plus != std::string::npos) v.variant = s.substr(plus + 1);
  for (auto& c : v.language) c = char(std::tolower((unsigned char)c));
  if (v.language == "en-sc") v.language = "en-gb-scotland";
  if (v.language == "en") v.language = "en-gb";
  auto langs = synth_languages();
  if (std::find(langs.begin(), langs.end(), v.language) == langs.end())
    throw Error("unknown voice language '" + v.language + "' (English voices: " + joined(langs) + ", en-sc)");
  if (!v.variant.empty()) {
    auto vars = synth_variants();
    if (std::find(vars.begin(), vars.end(), v.variant) == vars.end())
      throw Error("unknown voice variant '" + v.variant + "' (variants: " + joined(vars) + ")");
  }
  return v;
}

std::string Voice::spec() const { return variant.empty() ? language : language + "+" + variant; }

std::vector<std::string> synth_languages() {
  std::lock_guard lock(engine_mutex());
  ensure_initialised();
  return list_voices(nullptr);
}

std::vector<std::string> synth_variants() {
  std::lock_guard lock(engine_mutex());
  ensure_initialised();
  return list_voices("variant");
}

Speech synthesize(std::string_view text, const Voice& voice, const SynthOptions& options) {
  if (text.size() > 20000)
    throw Error("text of " + std::to_string(text.size()) + " bytes is too long (at most 20000)");
  auto tokens = tokenize(text);
  if (tokens.empty()) throw Error("nothing to say: the text has no word");
  if (voice.pitch < 0 || voice.pitch > 100) throw Error("voice pitch must be 0..100");
  if (voice.range < 0 || voice.range > 100) throw Error("voice pitch range must be 0..100");
  if (voice.rate < espeakRATE_MINIMUM || voice.rate > espeakRATE_MAXIMUM)
    throw Error("voice rate must be 80..450 words per minute");

  const std::string name =
      voice_file_locked(voice.language) + (voice.variant.empty() ? "" : "+" + voice.variant);
  Collector col = options.isolated ? run_espeak_isolated(name, voice, text) : [&] {
    std::lock_guard lock(engine_mutex());
    return run_espeak(name, voice, text);
  }();
  if (col.samples.empty()) throw Error("espeak-ng produced no audio");

  Speech sp;
  sp.text = std::string(text);
  sp.voice = voice;
  const int sr = kSynthSampleRate;
  const long lead = std::lround(options.lead_silence_s * sr), tail = std::lround(options.tail_silence_s * sr);
  const long n_speech = long(col.samples.size());
  sp.audio.sample_rate = sr;
  sp.audio.samples.assign(size_t(lead + n_speech + tail), 0.0f);
  for (long i = 0; i < n_speech; ++i)
    sp.audio.samples[size_t(lead + i)] = float(col.samples[size_t(i)]) / 32768.0f;

  // Each token's first word event (espeak may speak "1996" as three words, or "do not" as one).
  std::vector<long> start(tokens.size(), -1);
  for (const auto& e : col.words) {
    for (size_t k = 0; k < tokens.size(); ++k) {
      if (e.char_pos < tokens[k].char_end) {  // the token containing it, or the next one
        if (start[k] < 0) start[k] = std::clamp(e.sample, 0L, n_speech);
        break;
      }
    }
  }
  if (std::none_of(start.begin(), start.end(), [](long s) { return s >= 0; }))
    throw Error("espeak-ng reported no word timings");
  // Tokens without an event share the span of the preceding (or, at the start, following)
  // timed token, divided in proportion to their letters.
  std::vector<long> end(tokens.size(), n_speech);
  const size_t n = tokens.size();
  for (size_t k = 0; k < n;) {
    size_t a = k;  // the group's timed token; k < a only for untimed tokens at the very start
    while (a < n && start[a] < 0) ++a;
    size_t b = a + 1;
    while (b < n && start[b] < 0) ++b;
    const long s0 = (k < a) ? 0 : start[a], s1 = (b < n) ? start[b] : n_speech;
    int letters = 0, acc = 0;
    for (size_t j = k; j < b; ++j) letters += tokens[j].letters;
    for (size_t j = k; j < b; ++j) {
      start[j] = s0 + long(double(s1 - s0) * acc / letters);
      acc += tokens[j].letters;
      end[j] = s0 + long(double(s1 - s0) * acc / letters);
    }
    k = b;
  }

  // Trim the silent end of a span when it is long enough to be a pause.
  const long hop = sr / 200;  // 5 ms frames
  auto silent = [&](long a) {
    double s = 0;
    long b = std::min(a + hop, n_speech);
    for (long i = a; i < b; ++i) s += double(col.samples[size_t(i)]) * col.samples[size_t(i)];
    double rms = b > a ? std::sqrt(s / double(b - a)) / 32768.0 : 0.0;
    return rms < options.silence_rms;
  };
  const long min_pause = std::lround(options.min_pause_s * sr);
  for (size_t k = 0; k < tokens.size(); ++k) {
    long e = end[k];
    while (e - hop >= start[k] && silent(e - hop)) e -= hop;
    if (end[k] - e >= min_pause || k + 1 == tokens.size())
      end[k] = std::max(e, std::min(start[k] + hop, end[k]));
  }
  for (size_t k = 0; k < tokens.size(); ++k)
    sp.words.push_back({double(lead + start[k]) / sr, double(lead + end[k]) / sr, tokens[k].label});
  return sp;
}

}  // namespace upperface
