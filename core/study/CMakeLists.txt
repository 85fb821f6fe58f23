# upperface_study: the perception-study kit (plan, pairings, presentation orders, stimuli) and its analysis.
upperface_core_library(study)
target_link_libraries(upperface_study PUBLIC upperface_text upperface_formats)
