// A small SYNTHETIC training corpus for quick tests: 3 speakers x 2 recordings, 8 bins, 8 F0 frames per
// word, 4-dimensional text, at most 30 frames per IPU, split with 2 speakers per SD/SI role.
#pragma once
#include <filesystem>

#include "upperface/train/corpus.hpp"

namespace test {

// Writes the corpus to `corpus_dir` (its manifest and shards) with `ipus_per_recording` IPUs each.
inline void write_small_corpus(const std::filesystem::path& corpus_dir, int ipus_per_recording = 10) {
  upperface::train::CorpusConfig cfg;
  cfg.bins = 8;
  cfg.f0_frames_per_word = 8;
  cfg.text_dim = 4;
  cfg.max_frames = 30;
  upperface::train::write_corpus(corpus_dir, cfg,
                                 upperface::train::synthetic_recordings(cfg, 3, 2, ipus_per_recording, 4), {},
                                 upperface::train::SplitOptions{2, {}, {}});
}

}  // namespace test
