// Level-of-detail heads through meshoptimizer: the simplified index list of each primitive, then
// every per-vertex array (attributes and morph targets) gathered at the kept vertices.
#include "upperface/render/lod.hpp"

#include <meshoptimizer.h>
#include <tiny_gltf.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "gltf_node.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

namespace upperface::render {

namespace {
std::string num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}
}  // namespace

void check_lod_options(const LodOptions& o) {
  if (!(o.ratio > 0 && o.ratio <= 1))
    throw UsageError("the LOD ratio must be in (0, 1] (the share of triangles kept), got " + num(o.ratio));
  if (!(o.max_error >= 0 && o.max_error <= 1))
    throw UsageError("the LOD error must be in 0..1 (a share of the mesh's extent), got " + num(o.max_error));
}

SimplifiedIndices simplify_indices(const std::vector<glm::vec3>& position,
                                   const std::vector<uint32_t>& indices, const LodOptions& o) {
  check_lod_options(o);
  SimplifiedIndices s;
  const size_t nv = position.size(), ni = indices.size() / 3 * 3;
  std::vector<uint32_t> out(ni);
  size_t n = ni;
  float err = 0;
  if (o.ratio < 1 && ni >= 3 && nv > 0) {
    const size_t target = std::max<size_t>(3, size_t(std::lround(double(ni / 3) * o.ratio)) * 3);
    n = meshopt_simplify(out.data(), indices.data(), ni, &position[0].x, nv, sizeof(glm::vec3), target,
                         float(o.max_error), 0, &err);
  }
  // Nothing left (a tiny part whose every collapse stays within the error): keep it whole, since
  // a missing eye or lid is worse than a few extra triangles.
  if (n == 0 || o.ratio >= 1) {
    out.assign(indices.begin(), indices.begin() + long(ni));
    n = ni;
    err = 0;
  }
  out.resize(n);
  meshopt_optimizeVertexCache(out.data(), out.data(), n, nv);
  // The kept vertices in their source order, then the triangles in their indices.
  std::vector<uint32_t> to_new(nv, std::numeric_limits<uint32_t>::max());
  for (uint32_t v : out) to_new[v] = 0;
  for (uint32_t v = 0; v < nv; ++v)
    if (to_new[v] == 0) {
      to_new[v] = uint32_t(s.kept.size());
      s.kept.push_back(v);
    }
  s.indices.resize(n);
  for (size_t k = 0; k < n; ++k) s.indices[k] = to_new[out[k]];
  s.error = double(err);
  return s;
}

Primitive remap_primitive(const Primitive& p, const SimplifiedIndices& s) {
  auto gather = [&](const auto& v) {
    std::remove_cvref_t<decltype(v)> r(s.kept.size());
    for (size_t i = 0; i < s.kept.size(); ++i) r[i] = v[s.kept[i]];
    return r;
  };
  Primitive q;
  q.position = gather(p.position);
  q.normal = gather(p.normal);
  q.color = gather(p.color);
  q.indices = s.indices;
  q.roughness = p.roughness;
  q.double_sided = p.double_sided;
  for (const auto& t : p.targets) {
    MorphTarget u;
    u.blendshape = t.blendshape;
    u.dpos = gather(t.dpos);
    u.dnormal = gather(t.dnormal);
    q.targets.push_back(std::move(u));
  }
  return q;
}

Head simplify_head(const Head& head, const LodOptions& o, LodStats* stats) {
  check_lod_options(o);
  Head lod = head;
  LodStats st;
  for (auto& node : lod.nodes)
    for (auto& p : node.primitives) {
      const SimplifiedIndices s = simplify_indices(p.position, p.indices, o);
      st.vertices_before += long(p.position.size());
      st.triangles_before += long(p.indices.size() / 3);
      p = remap_primitive(p, s);
      st.vertices_after += long(p.position.size());
      st.triangles_after += long(p.indices.size() / 3);
      st.max_error = std::max(st.max_error, s.error);
    }
  if (stats) *stats = st;
  return lod;
}

namespace {

// The glTF model being rewritten: new accessors' bytes go to `fresh` (one bufferView each) until
// compact() packs every referenced view into a single buffer.
struct Rewriter {
  tinygltf::Model& m;
  const std::filesystem::path& path;

  size_t element_size(const tinygltf::Accessor& a) const {
    return size_t(tinygltf::GetComponentSizeInBytes(uint32_t(a.componentType))) *
           size_t(tinygltf::GetNumComponentsInType(uint32_t(a.type)));
  }

  // Accessor `ai` as count * element-size bytes, tightly packed, sparse values applied. Its bounds
  // were checked when the loader read the head (load_head before this).
  std::vector<unsigned char> dense_bytes(int ai) const {
    const auto& a = m.accessors.at(size_t(ai));
    const size_t es = element_size(a);
    std::vector<unsigned char> out(a.count * es, 0);
    auto view = [&](int bv, size_t offset, size_t es_, size_t& stride) {
      const auto& v = m.bufferViews.at(size_t(bv));
      stride = v.byteStride ? v.byteStride : es_;
      return m.buffers.at(size_t(v.buffer)).data.data() + v.byteOffset + offset;
    };
    if (a.bufferView >= 0) {
      size_t stride = 0;
      const unsigned char* p = view(a.bufferView, a.byteOffset, es, stride);
      for (size_t i = 0; i < a.count; ++i) std::memcpy(&out[i * es], p + i * stride, es);
    }
    if (a.sparse.isSparse) {
      const auto& sp = a.sparse;
      const size_t is = size_t(tinygltf::GetComponentSizeInBytes(uint32_t(sp.indices.componentType)));
      size_t istride = 0, vstride = 0;
      const unsigned char* ip = view(sp.indices.bufferView, size_t(sp.indices.byteOffset), is, istride);
      const unsigned char* vp = view(sp.values.bufferView, size_t(sp.values.byteOffset), es, vstride);
      for (size_t k = 0; k < size_t(sp.count); ++k) {
        uint32_t idx = 0;
        if (is == 1) idx = ip[k * istride];
        if (is == 2) {
          uint16_t v;
          std::memcpy(&v, ip + k * istride, 2);
          idx = v;
        }
        if (is == 4) std::memcpy(&idx, ip + k * istride, 4);
        if (idx >= a.count) throw FileError(path, "a sparse accessor index is out of range");
        std::memcpy(&out[idx * es], vp + k * vstride, es);
      }
    }
    return out;
  }

  // A new bufferView over `bytes` (elements padded to `stride`, a multiple of 4 for vertex data).
  int add_view(const std::vector<unsigned char>& bytes, size_t es, size_t stride, int target) {
    tinygltf::Buffer b;
    const size_t count = es ? bytes.size() / es : 0;
    b.data.assign(count * stride, 0);
    for (size_t i = 0; i < count; ++i) std::memcpy(&b.data[i * stride], &bytes[i * es], es);
    m.buffers.push_back(std::move(b));
    tinygltf::BufferView v;
    v.buffer = int(m.buffers.size()) - 1;
    v.byteLength = m.buffers.back().data.size();
    v.byteStride = stride != es ? stride : 0;
    v.target = target;
    m.bufferViews.push_back(v);
    return int(m.bufferViews.size()) - 1;
  }

  // A new accessor: `ai`'s elements at `kept`, same type, bounds recomputed for floats.
  int gather(int ai, const std::vector<uint32_t>& kept) {
    const tinygltf::Accessor src = m.accessors.at(size_t(ai));
    const size_t es = element_size(src);
    const std::vector<unsigned char> all = dense_bytes(ai);
    std::vector<unsigned char> bytes(kept.size() * es);
    for (size_t i = 0; i < kept.size(); ++i) std::memcpy(&bytes[i * es], &all[size_t(kept[i]) * es], es);
    tinygltf::Accessor a;
    a.name = src.name;
    a.componentType = src.componentType;
    a.type = src.type;
    a.normalized = src.normalized;
    a.count = kept.size();
    a.bufferView = add_view(bytes, es, (es + 3) / 4 * 4, TINYGLTF_TARGET_ARRAY_BUFFER);
    if (src.componentType == TINYGLTF_COMPONENT_TYPE_FLOAT && !src.minValues.empty() && !kept.empty()) {
      const size_t nc = es / 4;
      a.minValues.assign(nc, std::numeric_limits<double>::infinity());
      a.maxValues.assign(nc, -std::numeric_limits<double>::infinity());
      for (size_t i = 0; i < kept.size(); ++i)
        for (size_t c = 0; c < nc; ++c) {
          float f;
          std::memcpy(&f, &bytes[i * es + c * 4], 4);
          a.minValues[c] = std::min(a.minValues[c], double(f));
          a.maxValues[c] = std::max(a.maxValues[c], double(f));
        }
    }
    m.accessors.push_back(a);
    return int(m.accessors.size()) - 1;
  }

  int add_indices(const std::vector<uint32_t>& idx, size_t vertices) {
    tinygltf::Accessor a;
    a.type = TINYGLTF_TYPE_SCALAR;
    a.count = idx.size();
    std::vector<unsigned char> bytes;
    if (vertices <= 65535) {
      a.componentType = TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT;
      bytes.resize(idx.size() * 2);
      for (size_t k = 0; k < idx.size(); ++k) {
        const uint16_t v = uint16_t(idx[k]);
        std::memcpy(&bytes[k * 2], &v, 2);
      }
      a.bufferView = add_view(bytes, 2, 2, TINYGLTF_TARGET_ELEMENT_ARRAY_BUFFER);
    } else {
      a.componentType = TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT;
      bytes.resize(idx.size() * 4);
      std::memcpy(bytes.data(), idx.data(), bytes.size());
      a.bufferView = add_view(bytes, 4, 4, TINYGLTF_TARGET_ELEMENT_ARRAY_BUFFER);
    }
    m.accessors.push_back(a);
    return int(m.accessors.size()) - 1;
  }

  // Drops the accessors no mesh, skin or animation refers to any more (the replaced ones), then
  // packs every bufferView still used (by an accessor, a sparse accessor or an image) into one
  // buffer, 4-byte aligned, in their order.
  void compact(const std::set<int>& replaced) {
    std::vector<int*> refs;
    for (auto& mesh : m.meshes)
      for (auto& pr : mesh.primitives) {
        for (auto& [name, ai] : pr.attributes) refs.push_back(&ai);
        if (pr.indices >= 0) refs.push_back(&pr.indices);
        for (auto& t : pr.targets)
          for (auto& [name, ai] : t) refs.push_back(&ai);
      }
    for (auto& sk : m.skins)
      if (sk.inverseBindMatrices >= 0) refs.push_back(&sk.inverseBindMatrices);
    for (auto& an : m.animations)
      for (auto& s : an.samplers) {
        refs.push_back(&s.input);
        refs.push_back(&s.output);
      }
    std::vector<char> used(m.accessors.size(), 0);
    for (int* r : refs)
      if (*r >= 0 && size_t(*r) < used.size()) used[size_t(*r)] = 1;
    std::vector<int> acc_map(m.accessors.size(), -1);
    std::vector<tinygltf::Accessor> accessors;
    for (size_t i = 0; i < m.accessors.size(); ++i)
      if (used[i] || !replaced.count(int(i))) {
        acc_map[i] = int(accessors.size());
        accessors.push_back(std::move(m.accessors[i]));
      }
    m.accessors = std::move(accessors);
    for (int* r : refs)
      if (*r >= 0 && size_t(*r) < acc_map.size()) *r = acc_map[size_t(*r)];

    std::vector<int*> vrefs;
    for (auto& a : m.accessors) {
      if (a.bufferView >= 0) vrefs.push_back(&a.bufferView);
      if (a.sparse.isSparse) {
        vrefs.push_back(&a.sparse.indices.bufferView);
        vrefs.push_back(&a.sparse.values.bufferView);
      }
    }
    for (auto& im : m.images)
      if (im.bufferView >= 0) vrefs.push_back(&im.bufferView);
    std::vector<int> view_map(m.bufferViews.size(), -1);
    for (int* r : vrefs)
      if (*r >= 0 && size_t(*r) < view_map.size()) view_map[size_t(*r)] = 0;
    tinygltf::Buffer packed;
    std::vector<tinygltf::BufferView> views;
    for (size_t i = 0; i < m.bufferViews.size(); ++i) {
      if (view_map[i] < 0) continue;
      tinygltf::BufferView v = m.bufferViews[i];
      const auto& src = m.buffers.at(size_t(v.buffer)).data;
      if (v.byteOffset + v.byteLength > src.size())
        throw FileError(path, "bufferView " + std::to_string(i) + " reads past the end of its buffer");
      packed.data.resize((packed.data.size() + 3) / 4 * 4, 0);
      const size_t at = packed.data.size();
      packed.data.insert(packed.data.end(), src.begin() + long(v.byteOffset),
                         src.begin() + long(v.byteOffset + v.byteLength));
      v.buffer = 0;
      v.byteOffset = at;
      view_map[i] = int(views.size());
      views.push_back(std::move(v));
    }
    packed.data.resize((packed.data.size() + 3) / 4 * 4, 0);
    m.bufferViews = std::move(views);
    for (int* r : vrefs) *r = view_map[size_t(*r)];
    m.buffers.clear();
    m.buffers.push_back(std::move(packed));
  }
};

}  // namespace

LodStats write_head_lod(const std::filesystem::path& in, const std::filesystem::path& out,
                        const LodOptions& o) {
  check_lod_options(o);
  const std::string ext = [&] {
    std::string e = out.extension().string();
    for (auto& c : e) c = char(std::tolower(static_cast<unsigned char>(c)));
    return e;
  }();
  if (ext != ".glb" && ext != ".gltf")
    throw UsageError("the LOD is written as .glb or .gltf, got '" + out.string() + "'");
  (void)load_head(in);  // every check the loader makes (accessor bounds, indices, a drawable mesh)
  tinygltf::Model m = gltf_read_model(in);
  Rewriter rw{m, in};
  LodStats st;
  std::set<int> replaced;
  for (size_t mi = 0; mi < m.meshes.size(); ++mi)
    for (auto& pr : m.meshes[mi].primitives) {
      if (pr.mode != -1 && pr.mode != TINYGLTF_MODE_TRIANGLES) continue;
      const auto pos = pr.attributes.find("POSITION");
      if (pos == pr.attributes.end()) continue;
      const auto pf = gltf_read_accessor(m, pos->second, 3, in);
      std::vector<glm::vec3> p(pf.size() / 3);
      for (size_t i = 0; i < p.size(); ++i) p[i] = {pf[3 * i], pf[3 * i + 1], pf[3 * i + 2]};
      std::vector<uint32_t> idx;
      if (pr.indices >= 0) {
        for (float f : gltf_read_accessor(m, pr.indices, 1, in)) idx.push_back(uint32_t(f));
        replaced.insert(pr.indices);
      } else {
        for (uint32_t k = 0; k < p.size(); ++k) idx.push_back(k);
      }
      idx.resize(idx.size() / 3 * 3);
      if (idx.empty()) continue;
      const SimplifiedIndices s = simplify_indices(p, idx, o);
      st.vertices_before += long(p.size());
      st.triangles_before += long(idx.size() / 3);
      st.vertices_after += long(s.kept.size());
      st.triangles_after += long(s.indices.size() / 3);
      st.max_error = std::max(st.max_error, s.error);
      for (auto& [name, ai] : pr.attributes) {
        replaced.insert(ai);
        ai = rw.gather(ai, s.kept);
      }
      for (auto& t : pr.targets)
        for (auto& [name, ai] : t) {
          replaced.insert(ai);
          ai = rw.gather(ai, s.kept);
        }
      pr.indices = rw.add_indices(s.indices, s.kept.size());
    }
  rw.compact(replaced);
  m.asset.generator = "upperface head-lod";
  std::error_code ec;
  if (!out.parent_path().empty()) std::filesystem::create_directories(out.parent_path(), ec);
  // In memory first: write_file_atomic checks every write, tinygltf's file writer does not.
  tinygltf::TinyGLTF writer;
  std::ostringstream bytes;
  const bool glb = ext == ".glb";
  if (!writer.WriteGltfSceneToStream(&m, bytes, !glb, glb))
    throw FileError(out, "cannot serialise the LOD head");
  write_file_atomic(out, bytes.str());
  return st;
}

}  // namespace upperface::render
