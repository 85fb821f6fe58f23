// Level-of-detail heads: fewer triangles and vertices (meshoptimizer's edge-collapse simplifier on
// the rest shape) with every morph target, attribute and node kept, for drawing while playing.
//
//   Head lod = simplify_head(load_head("head.glb"), {.ratio = 0.3});      // in memory, for the viewer
//   write_head_lod("head.glb", "head-lod.glb", {.ratio = 0.3});           // a glTF file (head-lod)
#pragma once
#include <cstdint>
#include <filesystem>
#include <vector>

#include "upperface/render/head.hpp"

namespace upperface::render {

struct LodOptions {
  double ratio = 0.3;        // target share of each primitive's triangles kept, in (0, 1]
  double max_error = 0.005;  // largest surface deviation allowed, as a share of the primitive's extent
};

// Throws UsageError when ratio is outside (0, 1] or max_error outside [0, 1].
void check_lod_options(const LodOptions& o);

// What simplifying kept: vertex and triangle counts before and after, over every primitive.
struct LodStats {
  long vertices_before = 0, vertices_after = 0;
  long triangles_before = 0, triangles_after = 0;
  double max_error = 0;  // the largest deviation reached, as a share of a primitive's extent
};

// The simplified triangle list of one primitive. `kept` lists the source vertices the new ones
// are, in their source order (new vertex i is source vertex kept[i]); `indices` index the kept
// vertices. A primitive the simplifier cannot shrink within the error keeps every triangle it has.
struct SimplifiedIndices {
  std::vector<uint32_t> kept;
  std::vector<uint32_t> indices;  // [triangles * 3]
  double error = 0;               // as a share of the primitive's extent
};
SimplifiedIndices simplify_indices(const std::vector<glm::vec3>& position,
                                   const std::vector<uint32_t>& indices, const LodOptions& o);

// `p` with only the kept vertices: positions, normals, colours and every morph target's position
// and normal deltas are those of the source vertices, unchanged.
Primitive remap_primitive(const Primitive& p, const SimplifiedIndices& s);

// The head with every primitive simplified. Nodes, transforms, blendshape names, the pivot, the
// mouth and the bounds are the source head's (so a LOD frames and turns exactly like it).
Head simplify_head(const Head& head, const LodOptions& o, LodStats* stats = nullptr);

// Reads the glTF head `in`, simplifies each triangle primitive of every mesh and writes `out`
// (.glb binary, .gltf with the buffer embedded) through a temporary file. Every vertex attribute
// (normals, colours, texture coordinates, joints and weights) and morph target of a kept vertex is
// copied byte for byte; nodes, skins, animations, materials and images are kept as they are.
// Throws FileError naming `in` when it is not a glTF head we can draw, UsageError on bad options.
LodStats write_head_lod(const std::filesystem::path& in, const std::filesystem::path& out,
                        const LodOptions& o);

}  // namespace upperface::render
