// glTF helpers shared by the head loader, the animation exporter and the LOD writer.
#pragma once
#include <tiny_gltf.h>

#include <filesystem>
#include <glm/glm.hpp>
#include <vector>

namespace upperface::render {
// A node's local transform: its matrix when given, otherwise translation * rotation * scale.
glm::mat4 gltf_local_matrix(const tinygltf::Node& n);
// Reads `path` (.glb or .gltf) after the loader's checks (size, JSON depth, required extensions).
// Throws FileError naming the file.
tinygltf::Model gltf_read_model(const std::filesystem::path& path);
// Accessor `accessor` as `ncomp` floats per element (normalised integers scaled, sparse applied),
// bounds-checked against its buffer. Throws FileError naming the file.
std::vector<float> gltf_read_accessor(const tinygltf::Model& m, int accessor, int ncomp,
                                      const std::filesystem::path& path);
}  // namespace upperface::render
