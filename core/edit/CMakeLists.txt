# upperface_edit: the viewer's editing model (a document of tiers and curves, undoable commands).
upperface_core_library(edit)
target_link_libraries(upperface_edit PUBLIC upperface_base)
