# The `upperface` command-line program (headless; renders through OSMesa, never links libGL)
# and `upperface-view`, the GLFW + Dear ImGui viewer (links libGL).
# `upperface bench` (app/bench/) is compiled into the same program: each benchmark registers itself
# from a static object, which a static library would drop at link time.
# The prediction service behind `upperface serve`: a library of its own so the tests run it in-process.
add_library(upperface_serve STATIC ${CMAKE_CURRENT_SOURCE_DIR}/serve/serve.cpp)
target_include_directories(upperface_serve PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/serve)
target_link_libraries(upperface_serve PUBLIC upperface_core upperface_render PkgConfig::HTTPLIB
                      PRIVATE upperface_warnings)
# Source videos (OpenCV's VideoCapture): shared by the CLI and the viewer.
add_library(upperface_video STATIC ${CMAKE_CURRENT_SOURCE_DIR}/video/video_source.cpp)
target_include_directories(upperface_video PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/video)
target_link_libraries(upperface_video PUBLIC upperface_base OpenCV::core OpenCV::imgproc OpenCV::videoio
                      PRIVATE upperface_warnings)

file(GLOB UPPERFACE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cpp)
file(GLOB UPPERFACE_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/*.cpp)
add_executable(upperface ${UPPERFACE_CLI_SOURCES} ${UPPERFACE_BENCH_SOURCES})
target_link_libraries(upperface PRIVATE upperface_warnings upperface_core upperface_render upperface_serve
                      upperface_video PkgConfig::OSMESA ${OpenCV_LIBS} MPI::MPI_C)
target_include_directories(upperface PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/cli ${CMAKE_CURRENT_SOURCE_DIR}/bench)
target_compile_definitions(upperface PRIVATE
  UPPERFACE_ASSETS_DIR="${UPPERFACE_SOURCE_DIR}/assets" UPPERFACE_VERSION="${PROJECT_VERSION}")

if(UPPERFACE_BUILD_VIEWER)
  file(GLOB UPPERFACE_VIEWER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/viewer/*.cpp)
  if(UPPERFACE_VIEWER_SOURCES)
    add_executable(upperface-view ${UPPERFACE_VIEWER_SOURCES})
    target_include_directories(upperface-view PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/viewer
                               /usr/include/imgui/backends)
    target_link_libraries(upperface-view PRIVATE upperface_warnings upperface_core upperface_render
                          upperface_video glfw OpenGL::GL PkgConfig::IMGUI SDL2::SDL2)
    target_compile_definitions(upperface-view PRIVATE
      UPPERFACE_ASSETS_DIR="${UPPERFACE_SOURCE_DIR}/assets")
  endif()
endif()
