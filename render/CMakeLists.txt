# upperface_render: CPU frame state, glTF heads, and the OpenGL 3.3 renderer. It calls gl* directly
# but links no GL library: the executable chooses (OSMesa for the headless CLI, libGL for the
# viewer), because a binary that links both sends every gl* call to libGL.
file(GLOB UPPERFACE_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(upperface_render STATIC ${UPPERFACE_RENDER_SOURCES} ${CMAKE_CURRENT_SOURCE_DIR}/include/upperface/render/render.hpp)
set_target_properties(upperface_render PROPERTIES LINKER_LANGUAGE CXX)
target_include_directories(upperface_render PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_definitions(upperface_render PUBLIC GL_GLEXT_PROTOTYPES GLM_FORCE_RADIANS)
target_link_libraries(upperface_render
  PUBLIC upperface_core glm::glm
  PRIVATE upperface_warnings upperface_shaders TinyGLTF::TinyGLTF meshoptimizer::meshoptimizer)
