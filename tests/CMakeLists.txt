# Test suites: doctest executables per layer, discovered into CTest, plus a layering check.
find_package(doctest REQUIRED)
include(doctest)

set(UPPERFACE_TEST_DEFS
  UPPERFACE_SHARED_DIR="${UPPERFACE_SHARED_DIR}"
  UPPERFACE_SOURCE_DIR="${UPPERFACE_SOURCE_DIR}"
  UPPERFACE_TEST_TMP="${CMAKE_CURRENT_BINARY_DIR}/tmp")
file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/tmp)

# Core: links only upperface_core. tests/core/<stage>/ mirrors core/<stage>/.
file(GLOB_RECURSE UPPERFACE_CORE_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/core/*.cpp)
add_executable(upperface_core_tests doctest_main.cpp ${UPPERFACE_CORE_TESTS})
target_link_libraries(upperface_core_tests PRIVATE upperface_warnings upperface_core doctest::doctest)
target_include_directories(upperface_core_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(upperface_core_tests PRIVATE ${UPPERFACE_TEST_DEFS})
doctest_discover_tests(upperface_core_tests TEST_PREFIX "core: " PROPERTIES TIMEOUT 600
                       SKIP_REGULAR_EXPRESSION "UPPERFACE-SKIPPED: ")

# Render: offscreen through OSMesa (no libGL in this binary).
file(GLOB UPPERFACE_RENDER_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/render/*.cpp)
if(UPPERFACE_RENDER_TESTS)
  add_executable(upperface_render_tests doctest_main.cpp ${UPPERFACE_RENDER_TESTS})
  target_link_libraries(upperface_render_tests PRIVATE upperface_warnings upperface_render
                        upperface_core PkgConfig::OSMESA ${OpenCV_LIBS} TinyGLTF::TinyGLTF doctest::doctest)
  target_include_directories(upperface_render_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(upperface_render_tests PRIVATE ${UPPERFACE_TEST_DEFS})
  doctest_discover_tests(upperface_render_tests TEST_PREFIX "render: " PROPERTIES TIMEOUT 600
                         SKIP_REGULAR_EXPRESSION "UPPERFACE-SKIPPED: ")
endif()

# App: runs the real `upperface` binary (and the viewer on a private Xvfb, tests/app/xvfb.hpp) as a user would.
file(GLOB UPPERFACE_APP_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/app/*.cpp)
add_executable(upperface_app_tests doctest_main.cpp ${UPPERFACE_APP_TESTS})
target_link_libraries(upperface_app_tests PRIVATE upperface_warnings upperface_core PkgConfig::HTTPLIB
                      doctest::doctest)
target_include_directories(upperface_app_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${UPPERFACE_SOURCE_DIR}/app/serve)
target_compile_definitions(upperface_app_tests PRIVATE ${UPPERFACE_TEST_DEFS}
  UPPERFACE_CLI="$<TARGET_FILE:upperface>"
  UPPERFACE_VIEWER="$<$<TARGET_EXISTS:upperface-view>:$<TARGET_FILE:upperface-view>>")
add_dependencies(upperface_app_tests upperface)
doctest_discover_tests(upperface_app_tests TEST_PREFIX "app: " PROPERTIES TIMEOUT 900
                       SKIP_REGULAR_EXPRESSION "UPPERFACE-SKIPPED: ")

# Fuzz inputs: the committed seed and regression corpora of tests/fuzz/, replayed through the
# same harnesses the libFuzzer build runs (tools/fuzz.sh).
add_subdirectory(fuzz)

# Serve: the prediction service in-process on a free port, through cpp-httplib's client.
file(GLOB UPPERFACE_SERVE_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/serve/*.cpp)
add_executable(upperface_serve_tests doctest_main.cpp ${UPPERFACE_SERVE_TESTS})
target_link_libraries(upperface_serve_tests PRIVATE upperface_warnings upperface_serve doctest::doctest)
target_include_directories(upperface_serve_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(upperface_serve_tests PRIVATE ${UPPERFACE_TEST_DEFS})
doctest_discover_tests(upperface_serve_tests TEST_PREFIX "app: " PROPERTIES TIMEOUT 600
                       SKIP_REGULAR_EXPRESSION "UPPERFACE-SKIPPED: ")

# Layering: core has no GL/GLFW/ImGui/GLM/tinygltf/OpenCV includes, link deps or symbols, and each
# stage includes only its own headers and those of the stages it links (the table below comes from
# the targets' own link lines, so it cannot drift from them).
set(stage_deps "")
foreach(stage IN LISTS UPPERFACE_CORE_STAGES)
  get_target_property(deps upperface_${stage} LINK_LIBRARIES)
  list(FILTER deps INCLUDE REGEX "^upperface_")
  list(REMOVE_ITEM deps upperface_warnings)
  list(TRANSFORM deps REPLACE "^upperface_" "")
  string(REPLACE ";" "," deps "${deps}")
  list(APPEND stage_deps "${stage}:${deps}")
endforeach()
string(REPLACE ";" "|" stage_deps "${stage_deps}")
set(stage_libs "")
foreach(stage IN LISTS UPPERFACE_CORE_STAGES)
  list(APPEND stage_libs "$<TARGET_FILE:upperface_${stage}>")
endforeach()
string(REPLACE ";" "|" stage_libs "${stage_libs}")
string(REPLACE ";" "|" stage_order "${UPPERFACE_CORE_STAGES}")
add_test(NAME "layering: core has no graphics dependency"
  COMMAND ${CMAKE_COMMAND} -DCORE_DIR=${UPPERFACE_SOURCE_DIR}/core "-DCORE_LIBS=${stage_libs}"
          "-DSTAGE_DEPS=${stage_deps}" "-DSTAGE_ORDER=${stage_order}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/core_deps.cmake)

# Layering, enforced by the build: a source in one stage that includes a header of a stage it does
# not link does not compile. Each probe is one include compiled with a stage's own flags (an object
# library outside `all`); the test builds it and expects the compiler's "No such file".
function(upperface_layering_probe name stage header expect_ok)
  set(probe upperface_probe_${stage}_${name})
  add_library(${probe} OBJECT EXCLUDE_FROM_ALL layering/probe.cpp)
  target_link_libraries(${probe} PRIVATE upperface_${stage})
  target_compile_definitions(${probe} PRIVATE UPPERFACE_PROBE_HEADER="${header}")
  set(test "layering: ${stage} ${name}")
  add_test(NAME "${test}" COMMAND ${CMAKE_COMMAND} --build ${CMAKE_BINARY_DIR} --target ${probe})
  set_tests_properties("${test}" PROPERTIES RESOURCE_LOCK upperface_build_tree)
  if(NOT expect_ok)
    set_tests_properties("${test}" PROPERTIES PASS_REGULAR_EXPRESSION "${header}: No such file")
  endif()
endfunction()
upperface_layering_probe(sees_its_dependencies model upperface/nn/layers.hpp TRUE)  # the control
upperface_layering_probe(cannot_include_model base upperface/model/model.hpp FALSE)
upperface_layering_probe(cannot_include_speech formats upperface/speech/audio.hpp FALSE)
upperface_layering_probe(cannot_include_train nn upperface/train/layers.hpp FALSE)
upperface_layering_probe(cannot_include_train model upperface/train/lstm_model.hpp FALSE)
upperface_layering_probe(cannot_include_model prosody upperface/model/predictor.hpp FALSE)

# Documentation: docs/cli.md is what the programs' --help print now (regenerated into the build
# dir and compared; fails with the diff, or when a binary is missing; skipped only when the viewer
# is not built by configuration), README.md stays a front door, and no product text tells
# development history (that goes to CHANGELOG.md).
if(TARGET upperface-view)
  set(UPPERFACE_CLI_DOC_VIEWER $<TARGET_FILE:upperface-view>)
else()
  set(UPPERFACE_CLI_DOC_VIEWER -)
endif()
add_test(NAME "docs: cli.md is current"
  COMMAND bash ${UPPERFACE_SOURCE_DIR}/tools/cli-doc.sh --check ${UPPERFACE_SOURCE_DIR}/docs/cli.md
          ${CMAKE_CURRENT_BINARY_DIR}/cli.md $<TARGET_FILE:upperface> ${UPPERFACE_CLI_DOC_VIEWER})
set_tests_properties("docs: cli.md is current" PROPERTIES SKIP_RETURN_CODE 77)
add_test(NAME "docs: README.md is at most 25 KB"
  COMMAND ${CMAKE_COMMAND} -DREADME=${UPPERFACE_SOURCE_DIR}/README.md -DMAX_BYTES=25600
          -P ${CMAKE_CURRENT_SOURCE_DIR}/docs_size.cmake)
add_test(NAME "docs: no development history outside CHANGELOG.md"
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/docs_history.sh ${UPPERFACE_SOURCE_DIR})
