# upperface_formats: TextGrid, ELAN .eaf (pugixml), curves CSV, OpenFace CSV, session JSON, safetensors.
upperface_core_library(formats)
target_link_libraries(upperface_formats PUBLIC upperface_base PRIVATE pugixml::pugixml)
