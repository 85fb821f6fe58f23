# upperface_prosody: rule-based gesture curves from prosody, and `say` (synthesis plus those curves).
upperface_core_library(prosody)
target_link_libraries(upperface_prosody PUBLIC upperface_speech upperface_formats)
