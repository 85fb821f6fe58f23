# upperface_text: word embeddings (tables, precomputed, the ARCTIC prompts) and IPU segmentation of
# the word tier.
upperface_core_library(text)
target_link_libraries(upperface_text PUBLIC upperface_base)
