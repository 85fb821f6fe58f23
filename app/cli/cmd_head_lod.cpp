// `upperface head-lod`: writes a level-of-detail copy of a glTF head (meshoptimizer), morph targets kept.
#include <cstdio>

#include "command.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/lod.hpp"

namespace upperface::cli {
namespace {

int run_head_lod(Args& args) {
  const std::string out = args.required({"-o", "--output"});
  render::LodOptions o;
  o.ratio = args.number({"--ratio"}, o.ratio);
  o.max_error = args.number({"--max-error"}, o.max_error);
  const auto in = args.positionals(1, 1);
  render::check_lod_options(o);
  const render::LodStats st = render::write_head_lod(in[0], out, o);
  const render::Head h = render::load_head(out);  // read it back: what we write must load
  std::printf("%s: %ld -> %ld vertices, %ld -> %ld triangles (%.1f%%), %zu blendshapes, largest error %.4f\n",
              out.c_str(), st.vertices_before, st.vertices_after, st.triangles_before, st.triangles_after,
              st.triangles_before ? 100.0 * double(st.triangles_after) / double(st.triangles_before) : 0.0,
              h.blendshapes.size(), st.max_error);
  return 0;
}

const Registration reg{
    {"head-lod", "write a lighter copy of a glTF head (fewer triangles, same morph targets and nodes)",
     "usage: upperface head-lod IN.glb -o OUT.glb [--ratio R] [--max-error E]\n"
     "  Simplifies every triangle mesh of the head with meshoptimizer's edge collapse on the\n"
     "  rest shape, then keeps, for each remaining vertex, its attributes (normals, colours,\n"
     "  texture coordinates, joints, weights) and every morph target's deltas byte for byte.\n"
     "  Nodes, transforms, skins, animations, materials and morph target names are unchanged.\n"
     "  A part that cannot shrink within the error keeps all its triangles.\n"
     "  -o FILE          output, .glb (binary) or .gltf (JSON with the buffer embedded)\n"
     "  --ratio R        share of each mesh's triangles to keep, in (0, 1] (default 0.3)\n"
     "  --max-error E    largest surface deviation, as a share of each mesh's extent (default 0.005)\n",
     &run_head_lod}};
}  // namespace
}  // namespace upperface::cli
