# upperface_nn: llm.c-style layers over plain buffers, forward and backward side by side.
upperface_core_library(nn)
target_link_libraries(upperface_nn PUBLIC upperface_base)
