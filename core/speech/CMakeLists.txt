# upperface_speech: audio decoding and resampling, F0 tracking, speech synthesis (espeak-ng).
upperface_core_library(speech)
target_link_libraries(upperface_speech
  PUBLIC upperface_base
  PRIVATE PkgConfig::SNDFILE PkgConfig::SAMPLERATE espeak_ng::espeak_ng)
