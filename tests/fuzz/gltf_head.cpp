// Fuzz harness: glTF heads (.gltf text form: buffers as data URIs; the .glb form shares the code).
#include "fuzz.hpp"
#include "upperface/render/head.hpp"

UPPERFACE_FUZZER(gltf_head) {
  const bool glb = size >= 4 && std::string_view(reinterpret_cast<const char*>(data), 4) == "glTF";
  upperface::render::load_head(upperface::fuzz::write_input(data, size, glb ? "in.glb" : "in.gltf"));
}
