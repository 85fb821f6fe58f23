# core/: pure computation and file formats over Eigen, one static library per pipeline stage
# (core/<stage>/include/upperface/<stage>/*.hpp + core/<stage>/src/*.cpp). Each library exposes only
# its own include root; its dependencies' roots reach it only through target_link_libraries, so an
# include against the grain does not compile (tests/layering/ proves it). Lowest first:
#
#   base                      errors, progress, atomic files, RNG, channels, types, stats
#   formats, text, speech, nn  file formats; words and embeddings; audio, F0, synthesis; NN layers
#   model                     the transformer and the LSTM baseline for inference, prediction
#   prosody                   rule-based gestures and `say`
#   train, eval, study, edit  training and corpora; evaluation; listening studies; curve editing
#
# No OpenGL, GLFW, ImGui, GLM, tinygltf or OpenCV here; tests/core_deps.cmake checks the sources,
# the include edges and each library's symbols. upperface_core links every stage, for render/ and app/.

# upperface_<stage> from core/<stage>/src/*.cpp, exposing core/<stage>/include.
function(upperface_core_library stage)
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
  add_library(upperface_${stage} STATIC ${srcs})
  target_include_directories(upperface_${stage} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                             PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
  target_link_libraries(upperface_${stage} PRIVATE upperface_warnings)
  target_compile_options(upperface_${stage} PRIVATE $<$<CONFIG:Release>:-O3>)
endfunction()

set(UPPERFACE_CORE_STAGES base formats text speech nn model prosody train eval study edit)
foreach(stage IN LISTS UPPERFACE_CORE_STAGES)
  add_subdirectory(${stage})
endforeach()
set(UPPERFACE_CORE_STAGES ${UPPERFACE_CORE_STAGES} PARENT_SCOPE)

add_library(upperface_core INTERFACE)
foreach(stage IN LISTS UPPERFACE_CORE_STAGES)
  target_link_libraries(upperface_core INTERFACE upperface_${stage})
endforeach()
