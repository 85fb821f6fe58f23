// A head loaded from any glTF 2.0 file: triangle meshes with morph targets, node transforms at rest,
// the neck pivot and the mouth region. CPU data only; the Renderer uploads it.
#pragma once
#include <filesystem>
#include <glm/glm.hpp>
#include <optional>
#include <string>
#include <vector>

#include "upperface/render/mapping.hpp"

namespace upperface::render {

struct MorphTarget {
  int blendshape = -1;             // index into Head::blendshapes
  std::vector<glm::vec3> dpos;     // [vertices] position deltas
  std::vector<glm::vec3> dnormal;  // [vertices] normal deltas (zero when the file has none)
};

struct Primitive {
  std::vector<glm::vec3> position;  // [vertices]
  std::vector<glm::vec3> normal;    // [vertices]
  std::vector<glm::vec4> color;     // [vertices] linear RGBA (COLOR_0 times base colour)
  std::vector<uint32_t> indices;    // [triangles * 3]
  std::vector<MorphTarget> targets;
  float roughness = 0.6f;
  bool double_sided = false;  // glTF material.doubleSided (default false): else back faces are culled
};

struct MeshNode {
  std::string name;
  glm::mat4 world{1.0f};     // rest transform, model to world
  bool follows_head = true;  // rotated about the neck pivot with RX/RY/RZ
  std::vector<Primitive> primitives;
};

struct Bounds {
  glm::vec3 min{0}, max{0};
  glm::vec3 centre() const { return 0.5f * (min + max); }
  glm::vec3 size() const { return max - min; }
};

struct Head {
  std::filesystem::path source;
  std::vector<MeshNode> nodes;
  std::vector<std::string> blendshapes;  // names as spelled in the file, one per distinct shape
  glm::vec3 pivot{0};                    // world position of the neck pivot
  std::string pivot_node;                // the glTF node rotated at the pivot ("" = every mesh)
  Bounds head_bounds;                    // world bounds of what follows the head
  glm::vec3 mouth_centre{0};             // world position of the mouth (for --mouth blur)
  float mouth_radius = 0;                // world units

  // Index of a blendshape by any spelling; -1 if the head has none.
  int find_blendshape(std::string_view name) const;
  long vertex_count() const;
};

// Loads .glb or .gltf. Throws FileError for missing/truncated/invalid files and for heads with no
// triangles. The neck pivot is the origin of a node named `neck_pivot` (or containing "neck");
// otherwise every mesh turns about the bottom centre of the head's bounds. The mouth is a node
// named like "mouth"/"lips"/"teeth", else estimated from the bounds (docs/rendering.md).
Head load_head(const std::filesystem::path& path);

// Per AU: (blendshape index, gain * weight) pairs for this head. Throws Error naming the head and
// the missing shape when the mapping refers to a blendshape the head does not have.
struct ResolvedMapping {
  AuMapping mapping;
  std::vector<std::vector<std::pair<int, float>>> per_au;  // [kNumAUs][...]
};
ResolvedMapping resolve_mapping(const Head& head, const AuMapping& m);

// OpenFace head rotation (camera frame: x right, y down, z away from the camera; R = Rx*Ry*Rz,
// radians) as a rotation in the head's glTF frame (x right, y up, z towards the viewer).
glm::mat3 openface_rotation_to_gltf(float rx, float ry, float rz);

}  // namespace upperface::render
