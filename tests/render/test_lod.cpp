// Level-of-detail heads: fewer vertices, the same morph targets moving the kept vertices exactly as
// in the full head, skins and attributes carried over, a frame close to the full head's, and one
// clear error for each bad input.
#include <doctest/doctest.h>
#include <tiny_gltf.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <tuple>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/lod.hpp"
#include "upperface/render/osmesa_context.hpp"
#include "upperface/render/renderer.hpp"

using namespace upperface;
using namespace upperface::render;

namespace {

const std::filesystem::path kHead = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets/head.glb";

OsmesaContext& gl() {
  static OsmesaContext ctx;
  return ctx;
}

using Key = std::tuple<float, float, float, float, float, float>;
Key key(const glm::vec3& p, const glm::vec3& n) { return {p.x, p.y, p.z, n.x, n.y, n.z}; }

// Every vertex of `lod` is a vertex of `full` (same position and normal) whose every morph target
// moves it by the same position and normal deltas; returns the number of LOD vertices checked.
long check_same_morphs(const Head& full, const Head& lod) {
  REQUIRE(full.nodes.size() == lod.nodes.size());
  long checked = 0;
  for (size_t n = 0; n < full.nodes.size(); ++n) {
    REQUIRE(full.nodes[n].primitives.size() == lod.nodes[n].primitives.size());
    CHECK(full.nodes[n].name == lod.nodes[n].name);
    for (size_t k = 0; k < full.nodes[n].primitives.size(); ++k) {
      const Primitive& f = full.nodes[n].primitives[k];
      const Primitive& l = lod.nodes[n].primitives[k];
      REQUIRE(f.targets.size() == l.targets.size());
      std::multimap<Key, size_t> at;
      for (size_t i = 0; i < f.position.size(); ++i) at.emplace(key(f.position[i], f.normal[i]), i);
      for (size_t i = 0; i < l.position.size(); ++i) {
        auto [b, e] = at.equal_range(key(l.position[i], l.normal[i]));
        bool same = false;
        for (auto it = b; it != e && !same; ++it) {
          same = true;
          for (size_t t = 0; t < f.targets.size(); ++t)
            same = same && f.targets[t].blendshape == l.targets[t].blendshape &&
                   f.targets[t].dpos[it->second] == l.targets[t].dpos[i] &&
                   f.targets[t].dnormal[it->second] == l.targets[t].dnormal[i];
        }
        if (!same)
          FAIL_CHECK("LOD vertex " << i << " of " << lod.nodes[n].name << " moves unlike the full head's");
        ++checked;
      }
    }
  }
  return checked;
}

std::array<float, kNumChannels> pose(std::initializer_list<std::pair<Channel, float>> kv) {
  std::array<float, kNumChannels> v{};
  for (auto [c, x] : kv) v[size_t(index(c))] = x;
  return v;
}

// RGB frame of `head` at `v`, framed by `frame_of`'s default camera.
std::vector<unsigned char> shoot(const Head& head, const Head& frame_of, std::array<float, kNumChannels> v,
                                 int w, int h) {
  gl();
  Renderer r(head);
  OffscreenTarget target(w, h, 4);
  FrameBuilder b(head, resolve_mapping(head, default_mapping()));
  target.bind();
  r.draw(b.from_values(v.data(), 0.0, default_camera(frame_of, float(w) / float(h))), 0, 0, w, h);
  std::vector<unsigned char> rgb(size_t(w) * size_t(h) * 3);
  target.read_rgb(rgb.data());
  return rgb;
}

double mean_abs_diff(const std::vector<unsigned char>& a, const std::vector<unsigned char>& b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += std::abs(int(a[i]) - int(b[i]));
  return s / double(a.size());
}

// The pixels of `a` and `b` differing by more than 24 in a channel, as a set of indices.
std::vector<char> changed(const std::vector<unsigned char>& a, const std::vector<unsigned char>& b) {
  std::vector<char> c(a.size() / 3, 0);
  for (size_t p = 0; p < c.size(); ++p)
    for (int k = 0; k < 3; ++k)
      c[p] = c[p] || std::abs(int(a[p * 3 + size_t(k)]) - int(b[p * 3 + size_t(k)])) > 24;
  return c;
}

// A skinned, morphing 24 x 24 grid (a flat sheet, so it simplifies well) with TEXCOORD_0,
// JOINTS_0 (bytes) and WEIGHTS_0, two joints under a `neck_pivot`, and one sparse morph target.
void write_skinned_grid(const std::filesystem::path& out) {
  const int n = 24;
  std::vector<float> pos, nrm, uv, wts, dpos_sparse;
  std::vector<uint8_t> joints;
  std::vector<uint32_t> idx, sparse_idx;
  for (int y = 0; y < n; ++y)
    for (int x = 0; x < n; ++x) {
      const float u = float(x) / float(n - 1), v = float(y) / float(n - 1);
      pos.insert(pos.end(), {u - 0.5f, v - 0.5f, 0.0f});
      nrm.insert(nrm.end(), {0, 0, 1});
      uv.insert(uv.end(), {u, v});
      joints.insert(joints.end(), {0, 1, 0, 0});
      wts.insert(wts.end(), {1 - v, v, 0, 0});
      if (y == n / 2) {
        sparse_idx.push_back(uint32_t(y * n + x));
        dpos_sparse.insert(dpos_sparse.end(), {0, 0.01f * float(x), 0});
      }
    }
  for (int y = 0; y + 1 < n; ++y)
    for (int x = 0; x + 1 < n; ++x) {
      const uint32_t a = uint32_t(y * n + x), b = a + 1, c = a + uint32_t(n), d = c + 1;
      idx.insert(idx.end(), {a, b, d, a, d, c});
    }
  const float ibm[32] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0,     0, 1,
                         1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, -0.2f, 0, 1};
  tinygltf::Model m;
  m.asset.version = "2.0";
  m.buffers.emplace_back();
  auto& buf = m.buffers[0].data;
  auto add = [&](const void* data, size_t bytes, int ctype, int type, size_t count, int target) {
    buf.resize((buf.size() + 3) / 4 * 4);
    tinygltf::BufferView bv;
    bv.buffer = 0;
    bv.byteOffset = buf.size();
    bv.byteLength = bytes;
    bv.target = target;
    const auto* p = static_cast<const unsigned char*>(data);
    buf.insert(buf.end(), p, p + bytes);
    m.bufferViews.push_back(bv);
    tinygltf::Accessor a;
    a.bufferView = int(m.bufferViews.size()) - 1;
    a.componentType = ctype;
    a.type = type;
    a.count = count;
    m.accessors.push_back(a);
    return int(m.accessors.size()) - 1;
  };
  const size_t nv = size_t(n * n);
  const int ap =
      add(pos.data(), pos.size() * 4, TINYGLTF_COMPONENT_TYPE_FLOAT, TINYGLTF_TYPE_VEC3, nv, 34962);
  m.accessors[size_t(ap)].minValues = {-0.5, -0.5, 0};
  m.accessors[size_t(ap)].maxValues = {0.5, 0.5, 0};
  tinygltf::Primitive pr;
  pr.mode = TINYGLTF_MODE_TRIANGLES;
  pr.attributes["POSITION"] = ap;
  pr.attributes["NORMAL"] =
      add(nrm.data(), nrm.size() * 4, TINYGLTF_COMPONENT_TYPE_FLOAT, TINYGLTF_TYPE_VEC3, nv, 34962);
  pr.attributes["TEXCOORD_0"] =
      add(uv.data(), uv.size() * 4, TINYGLTF_COMPONENT_TYPE_FLOAT, TINYGLTF_TYPE_VEC2, nv, 34962);
  pr.attributes["JOINTS_0"] =
      add(joints.data(), joints.size(), TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE, TINYGLTF_TYPE_VEC4, nv, 34962);
  pr.attributes["WEIGHTS_0"] =
      add(wts.data(), wts.size() * 4, TINYGLTF_COMPONENT_TYPE_FLOAT, TINYGLTF_TYPE_VEC4, nv, 34962);
  pr.indices = add(idx.data(), idx.size() * 4, TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT, TINYGLTF_TYPE_SCALAR,
                   idx.size(), 34963);
  // The morph target: sparse over a zero base (no bufferView), as exporters write small targets.
  tinygltf::Accessor t;
  t.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
  t.type = TINYGLTF_TYPE_VEC3;
  t.count = nv;
  t.minValues = {0, 0, 0};
  t.maxValues = {0, 0.01 * (n - 1), 0};
  t.sparse.isSparse = true;
  t.sparse.count = int(sparse_idx.size());
  const int si = add(sparse_idx.data(), sparse_idx.size() * 4, TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT,
                     TINYGLTF_TYPE_SCALAR, sparse_idx.size(), 0);
  const int sv = add(dpos_sparse.data(), dpos_sparse.size() * 4, TINYGLTF_COMPONENT_TYPE_FLOAT,
                     TINYGLTF_TYPE_VEC3, sparse_idx.size(), 0);
  t.sparse.indices.bufferView = m.accessors[size_t(si)].bufferView;
  t.sparse.indices.byteOffset = 0;  // tinygltf leaves both offsets uninitialised
  t.sparse.values.byteOffset = 0;
  t.sparse.indices.componentType = TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT;
  t.sparse.values.bufferView = m.accessors[size_t(sv)].bufferView;
  m.accessors.push_back(t);
  pr.targets.push_back({{"POSITION", int(m.accessors.size()) - 1}});
  tinygltf::Mesh mesh;
  mesh.name = "sheet";
  mesh.primitives.push_back(pr);
  tinygltf::Value::Array names{tinygltf::Value(std::string("browInnerUp"))};
  tinygltf::Value::Object extras;
  extras["targetNames"] = tinygltf::Value(names);
  mesh.extras = tinygltf::Value(extras);
  m.meshes.push_back(mesh);
  const int ib = add(ibm, sizeof ibm, TINYGLTF_COMPONENT_TYPE_FLOAT, TINYGLTF_TYPE_MAT4, 2, 0);
  tinygltf::Node sheet, neck, j0, j1;
  sheet.name = "sheet";
  sheet.mesh = 0;
  sheet.skin = 0;
  neck.name = "neck_pivot";
  neck.translation = {0, -0.4, 0};
  j0.name = "joint0";
  j1.name = "joint1";
  j1.translation = {0, 0.2, 0};
  m.nodes = {sheet, neck, j0, j1};
  m.nodes[1].children = {0, 2};
  m.nodes[2].children = {3};
  tinygltf::Skin skin;
  skin.name = "rig";
  skin.joints = {2, 3};
  skin.inverseBindMatrices = ib;
  m.skins.push_back(skin);
  tinygltf::Scene sc;
  sc.nodes = {1};
  m.scenes.push_back(sc);
  m.defaultScene = 0;
  tinygltf::TinyGLTF w;
  REQUIRE(w.WriteGltfSceneToFile(&m, out.string(), false, true, false, true));
}

tinygltf::Model read_gltf(const std::filesystem::path& p) {
  tinygltf::TinyGLTF r;
  tinygltf::Model m;
  std::string err, warn;
  REQUIRE(r.LoadBinaryFromFile(&m, &err, &warn, p.string()));
  return m;
}

template <typename T>
std::vector<T> elements(const tinygltf::Model& m, int ai, int ncomp) {
  const auto& a = m.accessors[size_t(ai)];
  const auto& bv = m.bufferViews[size_t(a.bufferView)];
  const size_t es = sizeof(T) * size_t(ncomp), stride = bv.byteStride ? bv.byteStride : es;
  std::vector<T> out(a.count * size_t(ncomp));
  for (size_t i = 0; i < a.count; ++i)
    std::memcpy(&out[i * size_t(ncomp)],
                m.buffers[size_t(bv.buffer)].data.data() + bv.byteOffset + a.byteOffset + i * stride, es);
  return out;
}

}  // namespace

TEST_CASE(
    "a LOD of the bundled head has fewer vertices and the same morph targets, moving the same vertices") {
  const Head full = load_head(kHead);
  LodStats st;
  const Head lod = simplify_head(full, {.ratio = 0.3}, &st);
  CHECK(st.vertices_before == full.vertex_count());
  CHECK(lod.vertex_count() == st.vertices_after);
  CHECK(lod.vertex_count() < full.vertex_count() / 2);
  CHECK(st.triangles_after < st.triangles_before / 2);
  CHECK(lod.blendshapes == full.blendshapes);
  CHECK(lod.pivot == full.pivot);
  CHECK(check_same_morphs(full, lod) == lod.vertex_count());
}

TEST_CASE("head-lod's glTF keeps every morph target name and the deltas of kept vertices, and loads") {
  const auto dir = test::scratch("lod_gltf");
  const Head full = load_head(kHead);
  const LodStats st = write_head_lod(kHead, dir / "lod.glb", {.ratio = 0.3});
  const Head lod = load_head(dir / "lod.glb");
  CHECK(lod.vertex_count() == st.vertices_after);
  CHECK(lod.vertex_count() < full.vertex_count() / 2);
  CHECK(lod.blendshapes == full.blendshapes);
  CHECK(lod.pivot_node == full.pivot_node);
  CHECK(glm::length(lod.pivot - full.pivot) < 1e-6f);
  CHECK(check_same_morphs(full, lod) == lod.vertex_count());
  CHECK(std::filesystem::file_size(dir / "lod.glb") < std::filesystem::file_size(kHead));
  // The in-memory LOD the viewer draws is the same mesh.
  CHECK(simplify_head(full, {.ratio = 0.3}).vertex_count() == lod.vertex_count());
  // .gltf: the same head as JSON with the buffer embedded.
  write_head_lod(kHead, dir / "lod.gltf", {.ratio = 0.3});
  CHECK(load_head(dir / "lod.gltf").vertex_count() == lod.vertex_count());
}

TEST_CASE("head-lod keeps a skin, its joints and weights, texture coordinates and a sparse morph target") {
  const auto dir = test::scratch("lod_skin");
  write_skinned_grid(dir / "grid.glb");
  const LodStats st = write_head_lod(dir / "grid.glb", dir / "grid-lod.glb", {.ratio = 0.2});
  CHECK(st.vertices_after < st.vertices_before / 2);
  const tinygltf::Model src = read_gltf(dir / "grid.glb"), m = read_gltf(dir / "grid-lod.glb");
  REQUIRE(m.skins.size() == 1);
  CHECK(m.skins[0].joints == src.skins[0].joints);
  CHECK(elements<float>(m, m.skins[0].inverseBindMatrices, 16) ==
        elements<float>(src, src.skins[0].inverseBindMatrices, 16));
  CHECK(m.nodes.size() == src.nodes.size());
  CHECK(m.nodes[0].skin == 0);
  CHECK(m.nodes[1].translation == src.nodes[1].translation);
  REQUIRE(m.buffers.size() == 1);
  const auto& pr = m.meshes[0].primitives[0];
  const auto& sp = src.meshes[0].primitives[0];
  const auto pos = elements<float>(m, pr.attributes.at("POSITION"), 3);
  const auto spos = elements<float>(src, sp.attributes.at("POSITION"), 3);
  const auto uv = elements<float>(m, pr.attributes.at("TEXCOORD_0"), 2);
  const auto j = elements<uint8_t>(m, pr.attributes.at("JOINTS_0"), 4);
  const auto w = elements<float>(m, pr.attributes.at("WEIGHTS_0"), 4);
  const size_t nv = pos.size() / 3;
  CHECK(long(nv) == st.vertices_after);
  REQUIRE(uv.size() == nv * 2);
  REQUIRE(j.size() == nv * 4);
  REQUIRE(w.size() == nv * 4);
  CHECK(m.accessors[size_t(pr.attributes.at("POSITION"))].minValues.size() == 3);
  // The LOD's morph target is dense; the source's sparse one decoded by the loader.
  const Head grid = load_head(dir / "grid.glb");
  const auto& gp = grid.nodes[0].primitives[0];
  REQUIRE(pr.targets.size() == 1);
  const auto dpos = elements<float>(m, pr.targets[0].at("POSITION"), 3);
  REQUIRE(dpos.size() == nv * 3);
  for (size_t i = 0; i < nv; ++i) {
    // The source vertex at this position: a grid vertex, so its (x, y) gives its index.
    size_t s = spos.size();
    for (size_t k = 0; k < spos.size() / 3; ++k)
      if (spos[k * 3] == pos[i * 3] && spos[k * 3 + 1] == pos[i * 3 + 1]) s = k;
    REQUIRE(s < spos.size());
    const size_t gx = s % 24, gy = s / 24;
    CHECK(uv[i * 2] == doctest::Approx(float(gx) / 23.0f));
    CHECK(j[i * 4 + 1] == 1);
    CHECK(w[i * 4 + 1] == doctest::Approx(float(gy) / 23.0f));
    CHECK(dpos[i * 3 + 1] == gp.targets[0].dpos[s].y);
  }
  CHECK(load_head(dir / "grid-lod.glb").blendshapes == std::vector<std::string>{"browInnerUp"});
}

TEST_CASE("a LOD renders a frame close to the full head's, and its brows move where the full head's do") {
  gl();
  const Head full = load_head(kHead);
  const Head lod = simplify_head(full, {.ratio = 0.3});
  const int w = 320, h = 320;
  const auto rest = pose({}), brows = pose({{Channel::AU01, 4}, {Channel::AU02, 4}, {Channel::RY, 0.3f}});
  const auto f0 = shoot(full, full, rest, w, h), l0 = shoot(lod, full, rest, w, h);
  const auto f1 = shoot(full, full, brows, w, h), l1 = shoot(lod, full, brows, w, h);
  const double d0 = mean_abs_diff(f0, l0), d1 = mean_abs_diff(f1, l1);
  MESSAGE("mean |full - LOD| per channel: rest " << d0 << ", brows raised and turned " << d1);
  CHECK(d0 < 2.0);
  CHECK(d1 < 2.0);
  // The brow raise changes the same pixels on both heads (intersection over union of the changes).
  const auto cf = changed(f0, f1), cl = changed(l0, l1);
  long both = 0, either = 0;
  for (size_t p = 0; p < cf.size(); ++p) {
    both += cf[p] && cl[p];
    either += cf[p] || cl[p];
  }
  REQUIRE(either > 500);
  MESSAGE("pixels changed by the pose: " << either << ", on both heads " << both);
  CHECK(double(both) / double(either) > 0.8);
  // A frame of a different pose differs by far more than the LOD does.
  CHECK(mean_abs_diff(f0, f1) > 2 * d1);
}

TEST_CASE("head-lod refuses bad input with one clear error") {
  const auto dir = test::scratch("lod_bad");
  { std::ofstream(dir / "notes.glb") << "these are not the droids"; }
  { std::ofstream(dir / "empty.gltf") << R"({"asset": {"version": "2.0"}, "nodes": [{"name": "x"}]})"; }
  auto message = [](auto&& f) {
    try {
      f();
    } catch (const std::exception& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  const std::string not_gltf = message([&] { write_head_lod(dir / "notes.glb", dir / "o.glb", {}); });
  CHECK(not_gltf.find("notes.glb") != std::string::npos);
  CHECK(not_gltf.find("glTF") != std::string::npos);
  const std::string no_mesh = message([&] { write_head_lod(dir / "empty.gltf", dir / "o.glb", {}); });
  CHECK(no_mesh.find("empty.gltf") != std::string::npos);
  CHECK(no_mesh.find("no triangle meshes") != std::string::npos);
  CHECK(message([&] { write_head_lod(dir / "missing.glb", dir / "o.glb", {}); }).find("missing.glb") !=
        std::string::npos);
  CHECK_THROWS_AS(write_head_lod(kHead, dir / "o.glb", {.ratio = 0}), UsageError);
  CHECK_THROWS_AS(write_head_lod(kHead, dir / "o.glb", {.ratio = 1.5}), UsageError);
  CHECK_THROWS_AS(write_head_lod(kHead, dir / "o.glb", {.ratio = std::nan("")}), UsageError);
  CHECK_THROWS_AS(write_head_lod(kHead, dir / "o.glb", {.ratio = 0.3, .max_error = -1}), UsageError);
  CHECK_THROWS_AS(write_head_lod(kHead, dir / "o.obj", {}), UsageError);
  CHECK(!std::filesystem::exists(dir / "o.glb"));
  // Ratio 1 keeps every triangle.
  const LodStats same = write_head_lod(kHead, dir / "same.glb", {.ratio = 1});
  CHECK(same.triangles_after == same.triangles_before);
  CHECK(same.vertices_after == same.vertices_before);
}
