# upperface_formats: TextGrid, curves CSV, OpenFace CSV, session JSON, safetensors.
upperface_core_library(formats)
target_link_libraries(upperface_formats PUBLIC upperface_base)
