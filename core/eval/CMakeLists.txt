# upperface_eval: evaluation of checkpoints on a corpus split, and its metrics.
upperface_core_library(eval)
target_link_libraries(upperface_eval PUBLIC upperface_train)
