# upperface_core: pure computation and file formats. No OpenGL, GLFW, ImGui, GLM, tinygltf or
# OpenCV here; tests/core_deps.cmake checks the sources and the link line.
# (Transitional: the stage folders are still one library; the next commits give each its own.)
file(GLOB_RECURSE UPPERFACE_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/src/*.cpp)
add_library(upperface_core STATIC ${UPPERFACE_CORE_SOURCES})
foreach(stage base formats speech text nn model prosody train eval study edit)
  target_include_directories(upperface_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/include
                             PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/src)
endforeach()
target_link_libraries(upperface_core
  PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json Threads::Threads
  PRIVATE upperface_warnings PkgConfig::SNDFILE PkgConfig::SAMPLERATE espeak_ng::espeak_ng
          Boost::headers)
target_compile_definitions(upperface_core PUBLIC EIGEN_MPL2_ONLY)
target_compile_options(upperface_core PRIVATE $<$<CONFIG:Release>:-O3>)
