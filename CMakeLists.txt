# upperface: speech-driven upper-face and head gesture generation (build root).
cmake_minimum_required(VERSION 3.25)
project(upperface VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
# A separate build (tools/fuzz.sh): the libFuzzer harnesses of tests/fuzz/ and only the core and
# render sources they call, with ASan+UBSan at -O1, instead of the programs and test suites. Needs clang.
option(UPPERFACE_FUZZ "Build the libFuzzer harnesses with clang, ASan and UBSan" OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES AND NOT UPPERFACE_FUZZ)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(UPPERFACE_WERROR "Treat compiler warnings as errors" OFF)
option(UPPERFACE_BUILD_VIEWER "Build the GLFW/ImGui viewer (needs libGL)" ON)
option(UPPERFACE_BUILD_TESTS "Build the doctest suites" ON)
if(UPPERFACE_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "UPPERFACE_FUZZ needs clang: -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang")
  endif()
  if(CMAKE_BUILD_TYPE)
    message(FATAL_ERROR "UPPERFACE_FUZZ sets its own flags (-O1 -g): configure with -DCMAKE_BUILD_TYPE=")
  endif()
  # -O1: quick to build, and the sanitizers' reports stay readable.
  add_compile_options(-O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined
                      -fno-sanitize-recover=undefined -fsanitize=fuzzer-no-link)
  add_link_options(-fsanitize=address,undefined)
  set(UPPERFACE_BUILD_VIEWER OFF CACHE BOOL "" FORCE)
  set(UPPERFACE_BUILD_TESTS OFF CACHE BOOL "" FORCE)
endif()

# Warnings for our own targets only (third-party headers come in as SYSTEM includes).
add_library(upperface_warnings INTERFACE)
target_compile_options(upperface_warnings INTERFACE -Wall -Wextra -Wpedantic $<$<CXX_COMPILER_ID:GNU>:-Wshadow=local>
                       -Wno-missing-field-initializers $<$<BOOL:${UPPERFACE_WERROR}>:-Werror>)

# ---- Debian packages (no downloads in the build) ----
find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
pkg_check_modules(SNDFILE REQUIRED IMPORTED_TARGET sndfile)
pkg_check_modules(SAMPLERATE REQUIRED IMPORTED_TARGET samplerate)
find_library(ESPEAK_NG_LIBRARY espeak-ng REQUIRED)
find_path(ESPEAK_NG_INCLUDE_DIR espeak-ng/speak_lib.h REQUIRED)
add_library(espeak_ng::espeak_ng UNKNOWN IMPORTED)
set_target_properties(espeak_ng::espeak_ng PROPERTIES IMPORTED_LOCATION ${ESPEAK_NG_LIBRARY}
                      INTERFACE_INCLUDE_DIRECTORIES ${ESPEAK_NG_INCLUDE_DIR})
find_package(MPI REQUIRED COMPONENTS C)  # Open MPI: train, corpus build and eval across ranks (app/ only)
find_package(Boost 1.74 REQUIRED)  # header-only Boost.Math for the study statistics
find_package(glm REQUIRED)
find_package(TinyGLTF REQUIRED)
find_package(meshoptimizer REQUIRED)  # level-of-detail heads (render/, Debian libmeshoptimizer-dev)
find_package(pugixml REQUIRED)  # ELAN .eaf (XML)
# OpenCV from the per-module -dev packages (libopencv-dev would pull in VTK and the rest).
find_path(OpenCV_INCLUDE_DIR opencv2/core.hpp PATH_SUFFIXES opencv4 REQUIRED)
set(OpenCV_LIBS "")
foreach(m core imgproc imgcodecs videoio)
  find_library(OpenCV_${m}_LIBRARY opencv_${m} REQUIRED)
  add_library(OpenCV::${m} UNKNOWN IMPORTED)
  set_target_properties(OpenCV::${m} PROPERTIES IMPORTED_LOCATION ${OpenCV_${m}_LIBRARY}
                        INTERFACE_INCLUDE_DIRECTORIES ${OpenCV_INCLUDE_DIR})
  list(APPEND OpenCV_LIBS OpenCV::${m})
endforeach()
pkg_check_modules(OSMESA REQUIRED IMPORTED_TARGET osmesa)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)  # `upperface serve` (Debian libcpp-httplib-dev)
if(UPPERFACE_BUILD_VIEWER)
  find_package(glfw3 REQUIRED)
  find_package(OpenGL REQUIRED COMPONENTS OpenGL)
  pkg_check_modules(IMGUI REQUIRED IMPORTED_TARGET imgui)
  find_package(SDL2 REQUIRED)
endif()

set(UPPERFACE_SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR})
set(UPPERFACE_SHARED_DIR ${CMAKE_CURRENT_SOURCE_DIR}/../shared CACHE PATH
    "Folder with the shared real data and fixtures (tests skip what is absent)")

add_subdirectory(core)     # pure computation and file formats (Eigen, audio, JSON, espeak-ng)
if(UPPERFACE_FUZZ)
  add_subdirectory(tests/fuzz)  # the harnesses, and the render sources they parse with
  return()
endif()
add_subdirectory(shaders)  # GLSL embedded into the binary at build time
add_subdirectory(render)   # CPU frame state, glTF heads, the OpenGL renderer
add_subdirectory(app)      # the `upperface` CLI (OSMesa) and the viewer (GLFW + libGL)

if(UPPERFACE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
