// Loads any glTF 2.0 head through tinygltf: triangle primitives, morph targets, rest transforms,
// the neck pivot and the mouth region; resolves an AU mapping against the head's blendshapes.
#include "upperface/render/head.hpp"

#include <tiny_gltf.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <map>
#include <optional>

#include "gltf_node.hpp"
#include "upperface/base/checked.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/render/blendshapes.hpp"

namespace upperface::render {

int Head::find_blendshape(std::string_view name) const {
  const std::string key = canonical_blendshape(name);
  for (size_t i = 0; i < blendshapes.size(); ++i)
    if (canonical_blendshape(blendshapes[i]) == key) return int(i);
  return -1;
}

long Head::vertex_count() const {
  long n = 0;
  for (const auto& nd : nodes)
    for (const auto& p : nd.primitives) n += long(p.position.size());
  return n;
}

namespace {

// More elements than any head has (16 M vertices); refused before anything is allocated.
constexpr size_t kMaxAccessorCount = size_t(1) << 24;

std::string lower(std::string s) {
  for (auto& c : s) c = char(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// Reads accessor `ai` as `ncomp` floats per element (normalised integers scaled to 0..1 / -1..1),
// honouring byteStride and sparse storage. Throws FileError when it points outside its buffer.
std::vector<float> read_accessor(const tinygltf::Model& m, int ai, int ncomp,
                                 const std::filesystem::path& path) {
  if (ai < 0 || size_t(ai) >= m.accessors.size())
    throw FileError(path, "accessor " + std::to_string(ai) + " does not exist");
  const auto& a = m.accessors[size_t(ai)];
  const int have = tinygltf::GetNumComponentsInType(uint32_t(a.type));
  if (have != ncomp)
    throw FileError(path, "accessor " + std::to_string(ai) + " has " + std::to_string(have) +
                              " components, expected " + std::to_string(ncomp));
  const int csize = tinygltf::GetComponentSizeInBytes(uint32_t(a.componentType));
  if (csize <= 0) throw FileError(path, "accessor " + std::to_string(ai) + " has an unknown component type");
  auto decode = [&](const unsigned char* p) -> float {
    switch (a.componentType) {
      case TINYGLTF_COMPONENT_TYPE_FLOAT: {
        float f;
        std::memcpy(&f, p, 4);
        return f;
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE:
        return a.normalized ? float(*p) / 255.0f : float(*p);
      case TINYGLTF_COMPONENT_TYPE_BYTE: {
        float v = float(int8_t(*p));
        return a.normalized ? std::max(v / 127.0f, -1.0f) : v;
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: {
        uint16_t v;
        std::memcpy(&v, p, 2);
        return a.normalized ? float(v) / 65535.0f : float(v);
      }
      case TINYGLTF_COMPONENT_TYPE_SHORT: {
        int16_t v;
        std::memcpy(&v, p, 2);
        return a.normalized ? std::max(float(v) / 32767.0f, -1.0f) : float(v);
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: {
        uint32_t v;
        std::memcpy(&v, p, 4);
        return float(v);
      }
      default:
        throw FileError(path, "accessor " + std::to_string(ai) + ": unsupported component type");
    }
  };
  // Checks that `count` elements of `elem_size` bytes, `stride` apart from `offset`, lie inside
  // the bufferView and the view inside its buffer, all in overflow-safe arithmetic.
  auto view_data = [&](int bv_index, size_t offset, size_t count, size_t elem_size,
                       size_t& stride) -> const unsigned char* {
    if (bv_index < 0 || size_t(bv_index) >= m.bufferViews.size())
      throw FileError(path, "accessor " + std::to_string(ai) + " has no valid bufferView");
    const auto& bv = m.bufferViews[size_t(bv_index)];
    if (bv.buffer < 0 || size_t(bv.buffer) >= m.buffers.size())
      throw FileError(path, "bufferView has no buffer");
    const auto& buf = m.buffers[size_t(bv.buffer)].data;
    stride = bv.byteStride ? bv.byteStride : elem_size;
    const auto view_end = checked_add(bv.byteOffset, bv.byteLength);
    std::optional<uint64_t> need = 0;
    if (count) {
      const auto span = checked_mul(count - 1, stride);
      need = span ? checked_add(*span, elem_size) : std::nullopt;
      need = need ? checked_add(*need, offset) : std::nullopt;
    }
    if (!view_end || *view_end > buf.size() || !need || *need > bv.byteLength)
      throw FileError(path, "accessor " + std::to_string(ai) + " with count " + std::to_string(count) +
                                " reads past the end of its buffer (truncated file?)");
    return buf.data() + bv.byteOffset + offset;
  };
  // Everything the accessor reads is checked before its output is allocated.
  if (a.count > kMaxAccessorCount)
    throw FileError(path, "accessor " + std::to_string(ai) + " has count " + std::to_string(a.count) +
                              ", more than a head has (" + std::to_string(kMaxAccessorCount) + ")");
  const unsigned char* base = nullptr;
  size_t stride = 0;
  if (a.bufferView >= 0) base = view_data(a.bufferView, a.byteOffset, a.count, size_t(csize * ncomp), stride);
  const unsigned char *ip = nullptr, *vp = nullptr;
  size_t istride = 0, vstride = 0, n_sparse = 0;
  int isize = 0;
  if (a.sparse.isSparse) {
    const auto& sp = a.sparse;
    if (sp.count < 0 || size_t(sp.count) > a.count)
      throw FileError(path, "accessor " + std::to_string(ai) + ": sparse count " + std::to_string(sp.count) +
                                " is outside 0.." + std::to_string(a.count));
    isize = tinygltf::GetComponentSizeInBytes(uint32_t(sp.indices.componentType));
    if (isize != 1 && isize != 2 && isize != 4)
      throw FileError(path, "accessor " + std::to_string(ai) + ": sparse indices are not unsigned integers");
    n_sparse = size_t(sp.count);
    ip = view_data(sp.indices.bufferView, size_t(sp.indices.byteOffset), n_sparse, size_t(isize), istride);
    vp = view_data(sp.values.bufferView, size_t(sp.values.byteOffset), n_sparse, size_t(csize * ncomp),
                   vstride);
  }
  std::vector<float> out(a.count * size_t(ncomp), 0.0f);
  if (base)
    for (size_t i = 0; i < a.count; ++i)
      for (int c = 0; c < ncomp; ++c)
        out[i * size_t(ncomp) + size_t(c)] = decode(base + i * stride + size_t(c * csize));
  for (size_t k = 0; k < n_sparse; ++k) {
    uint32_t idx = 0;
    if (isize == 1) {
      idx = ip[k * istride];
    } else if (isize == 2) {
      uint16_t v;
      std::memcpy(&v, ip + k * istride, 2);
      idx = v;
    } else {
      std::memcpy(&idx, ip + k * istride, 4);
    }
    if (idx >= a.count) throw FileError(path, "sparse accessor index out of range");
    for (int c = 0; c < ncomp; ++c)
      out[idx * size_t(ncomp) + size_t(c)] = decode(vp + k * vstride + size_t(c * csize));
  }
  return out;
}

std::vector<glm::vec3> to_vec3(const std::vector<float>& f) {
  std::vector<glm::vec3> v(f.size() / 3);
  for (size_t i = 0; i < v.size(); ++i) v[i] = {f[3 * i], f[3 * i + 1], f[3 * i + 2]};
  return v;
}

std::vector<glm::vec3> face_normals(const std::vector<glm::vec3>& p, const std::vector<uint32_t>& idx) {
  std::vector<glm::vec3> n(p.size(), glm::vec3(0));
  for (size_t t = 0; t + 2 < idx.size(); t += 3) {
    glm::vec3 fn = glm::cross(p[idx[t + 1]] - p[idx[t]], p[idx[t + 2]] - p[idx[t]]);
    for (int k = 0; k < 3; ++k) n[idx[t + size_t(k)]] += fn;
  }
  for (auto& v : n) v = glm::length(v) > 0 ? glm::normalize(v) : glm::vec3(0, 0, 1);
  return n;
}

void grow(Bounds& b, bool& empty, const glm::vec3& p) {
  if (empty) {
    b.min = b.max = p;
    empty = false;
  } else {
    b.min = glm::min(b.min, p);
    b.max = glm::max(b.max, p);
  }
}

tinygltf::Model read_model(const std::filesystem::path& path) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw FileError(path, "no such file");
  const auto size = std::filesystem::file_size(path, ec);
  if (ec || size == 0) throw FileError(path, "the file is empty");
  if (size > (size_t(1) << 31)) throw FileError(path, "the file is larger than 2 GiB; not a head");
  char magic[4] = {};
  {
    // tinygltf's JSON parser recurses once per nesting level: a deep file is refused before it.
    std::ifstream f(path, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    if (!f.eof() && f.fail()) throw FileError(path, "read error");
    if (bytes.size() >= 4) std::memcpy(magic, bytes.data(), 4);
    std::string_view json = bytes;
    if (std::string_view(magic, 4) == "glTF") {  // GLB: 12-byte header, then the JSON chunk
      uint32_t chunk = 0;
      if (bytes.size() >= 20) std::memcpy(&chunk, bytes.data() + 12, 4);
      json = bytes.size() >= 20 ? json.substr(20, chunk) : std::string_view();
    }
    check_json_depth(json, path);
  }
  tinygltf::TinyGLTF loader;
  tinygltf::Model model;
  std::string err, warn;
  bool ok = (std::string_view(magic, 4) == "glTF")
                ? loader.LoadBinaryFromFile(&model, &err, &warn, path.string())
                : loader.LoadASCIIFromFile(&model, &err, &warn, path.string());
  if (!ok) {
    while (!err.empty() && (err.back() == '\n' || err.back() == ' ')) err.pop_back();
    throw FileError(
        path, "not a readable glTF 2.0 file: " + (err.empty() ? std::string("unknown tinygltf error") : err));
  }
  for (const auto& ext : model.extensionsRequired)
    if (ext != "KHR_materials_unlit" && ext != "KHR_texture_transform")
      throw FileError(path, "requires the glTF extension " + ext + ", which upperface does not decode");
  return model;
}

}  // namespace

// Declared in gltf_node.hpp, for the LOD writer: the loader's checked readers.
std::vector<float> gltf_read_accessor(const tinygltf::Model& m, int accessor, int ncomp,
                                      const std::filesystem::path& path) {
  return read_accessor(m, accessor, ncomp, path);
}
tinygltf::Model gltf_read_model(const std::filesystem::path& path) { return read_model(path); }

// Declared in gltf_node.hpp: the node's local transform (matrix, or T * R * S).
glm::mat4 gltf_local_matrix(const tinygltf::Node& n) {
  if (n.matrix.size() == 16) {
    glm::mat4 m;
    for (int i = 0; i < 16; ++i) glm::value_ptr(m)[i] = float(n.matrix[size_t(i)]);
    return m;
  }
  glm::mat4 m(1.0f);
  if (n.translation.size() == 3)
    m = glm::translate(m, glm::vec3(n.translation[0], n.translation[1], n.translation[2]));
  if (n.rotation.size() == 4)
    m *= glm::mat4_cast(
        glm::quat(float(n.rotation[3]), float(n.rotation[0]), float(n.rotation[1]), float(n.rotation[2])));
  if (n.scale.size() == 3) m = glm::scale(m, glm::vec3(n.scale[0], n.scale[1], n.scale[2]));
  return m;
}

namespace {

// The nodes of the default scene (or of every root) in depth-first order, with their parents and
// world matrices.
struct SceneGraph {
  std::vector<int> parent;
  std::vector<glm::mat4> world;
  std::vector<int> order;
};

SceneGraph scene_graph(const tinygltf::Model& model, const std::filesystem::path& path) {
  const size_t nn = model.nodes.size();
  SceneGraph g;
  g.parent.assign(nn, -1);
  for (size_t i = 0; i < nn; ++i)
    for (int c : model.nodes[i].children) {
      if (c < 0 || size_t(c) >= nn)
        throw FileError(path, "node " + std::to_string(i) + " has an invalid child");
      g.parent[size_t(c)] = int(i);
    }
  std::vector<int> roots;
  if (!model.scenes.empty()) {
    const auto& sc = model.scenes[size_t(std::clamp(model.defaultScene, 0, int(model.scenes.size()) - 1))];
    roots = sc.nodes;
  } else {
    for (size_t i = 0; i < nn; ++i)
      if (g.parent[i] < 0) roots.push_back(int(i));
  }
  g.world.assign(nn, glm::mat4(1.0f));
  std::vector<int> stack(roots.rbegin(), roots.rend());
  std::vector<char> seen(nn, 0);
  while (!stack.empty()) {
    int i = stack.back();
    stack.pop_back();
    if (i < 0 || size_t(i) >= nn || seen[size_t(i)])
      throw FileError(path, "the node hierarchy has a cycle or a bad index");
    seen[size_t(i)] = 1;
    g.world[size_t(i)] = (g.parent[size_t(i)] >= 0 ? g.world[size_t(g.parent[size_t(i)])] : glm::mat4(1.0f)) *
                         gltf_local_matrix(model.nodes[size_t(i)]);
    g.order.push_back(i);
    for (auto it = model.nodes[size_t(i)].children.rbegin(); it != model.nodes[size_t(i)].children.rend();
         ++it)
      stack.push_back(*it);
  }
  return g;
}

// The neck pivot node: "neck_pivot" exactly, else the first whose name contains "neck"; -1 if none.
int find_pivot_node(const tinygltf::Model& model, const std::vector<int>& order) {
  int pivot_node = -1;
  for (int i : order)
    if (lower(model.nodes[size_t(i)].name) == "neck_pivot") pivot_node = i;
  if (pivot_node < 0)
    for (int i : order)
      if (pivot_node < 0 && lower(model.nodes[size_t(i)].name).find("neck") != std::string::npos)
        pivot_node = i;
  return pivot_node;
}

// The base colour of every vertex: the material's factor (an untextured white material without
// vertex colours, e.g. Face Cap's, is drawn as clay skin) times COLOR_0; also roughness and sidedness.
void read_colours(const tinygltf::Model& model, const tinygltf::Primitive& pr, const tinygltf::Mesh& mesh,
                  const std::filesystem::path& path, Primitive& p) {
  const size_t nv = p.position.size();
  auto cit = pr.attributes.find("COLOR_0");
  glm::vec4 base = cit == pr.attributes.end() ? glm::vec4(0.62f, 0.42f, 0.33f, 1.0f) : glm::vec4(1.0f);
  if (pr.material >= 0 && size_t(pr.material) < model.materials.size()) {
    const auto& mat = model.materials[size_t(pr.material)];
    const auto& f = mat.pbrMetallicRoughness.baseColorFactor;
    if (f.size() == 4 && !(f[0] == 1 && f[1] == 1 && f[2] == 1)) base = glm::vec4(f[0], f[1], f[2], f[3]);
    p.roughness = float(mat.pbrMetallicRoughness.roughnessFactor);
    p.double_sided = mat.doubleSided;
  }
  p.color.assign(nv, base);
  if (cit == pr.attributes.end()) return;
  if (cit->second < 0 || size_t(cit->second) >= model.accessors.size())
    throw FileError(path, "mesh '" + mesh.name + "': COLOR_0 names accessor " + std::to_string(cit->second) +
                              ", which does not exist");
  const int nc = tinygltf::GetNumComponentsInType(uint32_t(model.accessors[size_t(cit->second)].type));
  if (nc != 3 && nc != 4) throw FileError(path, "mesh '" + mesh.name + "': COLOR_0 is neither VEC3 nor VEC4");
  auto c = read_accessor(model, cit->second, nc, path);
  if (c.size() != nv * size_t(nc))
    throw FileError(path, "mesh '" + mesh.name + "': COLOR_0 and POSITION counts differ");
  for (size_t k = 0; k < nv; ++k)
    p.color[k] *= glm::vec4(c[k * size_t(nc)], c[k * size_t(nc) + 1], c[k * size_t(nc) + 2],
                            nc == 4 ? c[k * 4 + 3] : 1.0f);
}

// The morph targets of one primitive, each bound to its blendshape in `head` (added when new).
void read_targets(const tinygltf::Model& model, const tinygltf::Primitive& pr, const tinygltf::Mesh& mesh,
                  const std::string& node_name, const std::vector<std::string>& target_names,
                  const std::filesystem::path& path, Head& head, Primitive& p) {
  const size_t nv = p.position.size();
  for (size_t t = 0; t < pr.targets.size(); ++t) {
    std::string tname = t < target_names.size() && !target_names[t].empty()
                            ? target_names[t]
                            : (mesh.name.empty() ? node_name : mesh.name) + ".target" + std::to_string(t);
    MorphTarget mt;
    int bi = head.find_blendshape(tname);
    if (bi < 0) {
      head.blendshapes.push_back(tname);
      bi = int(head.blendshapes.size()) - 1;
    }
    mt.blendshape = bi;
    const auto& tg = pr.targets[t];
    auto tp = tg.find("POSITION");
    mt.dpos = tp != tg.end() ? to_vec3(read_accessor(model, tp->second, 3, path))
                             : std::vector<glm::vec3>(nv, glm::vec3(0));
    auto tnm = tg.find("NORMAL");
    mt.dnormal = tnm != tg.end() ? to_vec3(read_accessor(model, tnm->second, 3, path))
                                 : std::vector<glm::vec3>(nv, glm::vec3(0));
    if (mt.dpos.size() != nv || mt.dnormal.size() != nv)
      throw FileError(path,
                      "mesh '" + mesh.name + "': morph target '" + tname + "' has a different vertex count");
    p.targets.push_back(std::move(mt));
  }
}

// One triangle primitive: positions, indices (checked), normals (computed when absent), colours and
// morph targets. False for what is not a surface we shade (points, lines, strips, no triangles).
bool read_primitive(const tinygltf::Model& model, const tinygltf::Primitive& pr, const tinygltf::Mesh& mesh,
                    const std::string& node_name, const std::vector<std::string>& target_names,
                    const std::filesystem::path& path, Head& head, Primitive& p) {
  if (pr.mode != -1 && pr.mode != TINYGLTF_MODE_TRIANGLES) return false;
  auto pos_it = pr.attributes.find("POSITION");
  if (pos_it == pr.attributes.end())
    throw FileError(path, "mesh '" + mesh.name + "' has a primitive without POSITION");
  p.position = to_vec3(read_accessor(model, pos_it->second, 3, path));
  const size_t nv = p.position.size();
  if (pr.indices >= 0) {
    auto idx = read_accessor(model, pr.indices, 1, path);
    p.indices.reserve(idx.size());
    for (float f : idx) {
      if (!(f >= 0) || size_t(f) >= nv)
        throw FileError(path, "mesh '" + mesh.name + "' has an index past its vertices");
      p.indices.push_back(uint32_t(f));
    }
  } else {
    for (uint32_t k = 0; k < nv; ++k) p.indices.push_back(k);
  }
  p.indices.resize(p.indices.size() / 3 * 3);
  if (p.indices.empty()) return false;
  auto nit = pr.attributes.find("NORMAL");
  p.normal = nit != pr.attributes.end() ? to_vec3(read_accessor(model, nit->second, 3, path))
                                        : face_normals(p.position, p.indices);
  if (p.normal.size() != nv)
    throw FileError(path, "mesh '" + mesh.name + "': NORMAL and POSITION counts differ");
  read_colours(model, pr, mesh, path, p);
  read_targets(model, pr, mesh, node_name, target_names, path, head, p);
  return true;
}

// The mesh's morph target names (extras.targetNames, the glTF convention), "" where absent.
std::vector<std::string> target_names_of(const tinygltf::Mesh& mesh) {
  std::vector<std::string> names;
  if (mesh.extras.IsObject() && mesh.extras.Has("targetNames")) {
    const auto& tn = mesh.extras.Get("targetNames");
    for (size_t k = 0; tn.IsArray() && k < tn.ArrayLen(); ++k)
      names.push_back(tn.Get(int(k)).IsString() ? tn.Get(int(k)).Get<std::string>() : std::string());
  }
  return names;
}

// Where the head turns and where its mouth is, from the pivot node (or the head's bounds) and the
// bounds of the mouth's meshes.
void place_pivot_and_mouth(const tinygltf::Model& model, const SceneGraph& g, int pivot_node,
                           const Bounds& hb, const Bounds& mouth, bool mouth_empty, Head& head) {
  head.head_bounds = hb;
  if (pivot_node >= 0) {
    head.pivot = glm::vec3(g.world[size_t(pivot_node)][3]);
    head.pivot_node = model.nodes[size_t(pivot_node)].name;
  } else {
    // No neck node: turn about the neck's centre, a fifth of the way up from the lowest point.
    head.pivot = glm::vec3(hb.centre().x, hb.min.y + 0.2f * hb.size().y, hb.centre().z);
  }
  if (!mouth_empty) {
    // The centre of the lips' bounds, not their front: the corners lie behind the front, so a
    // front point swings further than the visible mouth when the head turns.
    head.mouth_centre = mouth.centre();
    head.mouth_radius = 0.62f * std::max(mouth.size().x, mouth.size().y);
  } else {
    head.mouth_centre = glm::vec3(hb.centre().x, hb.min.y + 0.3f * hb.size().y, hb.max.z);
    head.mouth_radius = 0.18f * hb.size().x;
  }
}

}  // namespace

Head load_head(const std::filesystem::path& path) {
  const tinygltf::Model model = read_model(path);
  Head head;
  head.source = path;
  const SceneGraph g = scene_graph(model, path);
  const int pivot_node = find_pivot_node(model, g.order);
  auto under_pivot = [&](int i) {
    if (pivot_node < 0) return true;
    for (; i >= 0; i = g.parent[size_t(i)])
      if (i == pivot_node) return true;
    return false;
  };

  Bounds all, hb, mouth;
  bool all_empty = true, hb_empty = true, mouth_empty = true;
  for (int i : g.order) {
    const auto& n = model.nodes[size_t(i)];
    if (n.mesh < 0) continue;
    if (size_t(n.mesh) >= model.meshes.size())
      throw FileError(path, "node " + std::to_string(i) + " has an invalid mesh");
    const auto& mesh = model.meshes[size_t(n.mesh)];
    const std::vector<std::string> target_names = target_names_of(mesh);
    MeshNode node;
    node.name = n.name.empty() ? (mesh.name.empty() ? "node" + std::to_string(i) : mesh.name) : n.name;
    node.world = g.world[size_t(i)];
    node.follows_head = under_pivot(i);
    // Own names plus the parent's (Face Cap puts an unnamed mesh node under "teeth").
    std::string lname = lower(node.name + " " + mesh.name);
    if (g.parent[size_t(i)] >= 0) lname += " " + lower(model.nodes[size_t(g.parent[size_t(i)])].name);
    const bool is_mouth = lname.find("mouth") != std::string::npos ||
                          lname.find("lip") != std::string::npos || lname.find("teeth") != std::string::npos;
    for (const auto& pr : mesh.primitives) {
      Primitive p;
      if (!read_primitive(model, pr, mesh, node.name, target_names, path, head, p)) continue;
      for (const auto& v : p.position) {
        glm::vec3 w = glm::vec3(node.world * glm::vec4(v, 1.0f));
        grow(all, all_empty, w);
        if (node.follows_head) grow(hb, hb_empty, w);
        if (is_mouth) grow(mouth, mouth_empty, w);
      }
      node.primitives.push_back(std::move(p));
    }
    if (!node.primitives.empty()) head.nodes.push_back(std::move(node));
  }
  if (head.nodes.empty()) throw FileError(path, "has no triangle meshes to draw");
  if (hb_empty) hb = all;
  place_pivot_and_mouth(model, g, pivot_node, hb, mouth, mouth_empty, head);
  return head;
}

ResolvedMapping resolve_mapping(const Head& head, const AuMapping& m) {
  ResolvedMapping r;
  r.mapping = m;
  r.per_au.resize(kNumAUs);
  for (int a = 0; a < kNumAUs; ++a)
    for (const auto& b : m.aus[size_t(a)].blendshapes) {
      int i = head.find_blendshape(b.name);
      if (i < 0) {
        std::string have;
        for (size_t k = 0; k < head.blendshapes.size() && k < 12; ++k)
          have += (k ? ", " : "") + head.blendshapes[k];
        if (head.blendshapes.size() > 12) have += ", ...";
        throw FileError(head.source,
                        "has no blendshape '" + b.name + "' for " + std::string(name(channel_at(a))) +
                            " (it has: " + (have.empty() ? "none" : have) + "); edit the --mapping file");
      }
      r.per_au[size_t(a)].push_back({i, m.aus[size_t(a)].gain * b.weight});
    }
  return r;
}

glm::mat3 openface_rotation_to_gltf(float rx, float ry, float rz) {
  // OpenFace's Euler2RotationMatrix: R = Rx * Ry * Rz, right-handed rotations in camera axes.
  const float s1 = std::sin(rx), s2 = std::sin(ry), s3 = std::sin(rz);
  const float c1 = std::cos(rx), c2 = std::cos(ry), c3 = std::cos(rz);
  glm::mat3 R;  // glm is column-major: R[col][row]
  R[0][0] = c2 * c3;
  R[1][0] = -c2 * s3;
  R[2][0] = s2;
  R[0][1] = c1 * s3 + c3 * s1 * s2;
  R[1][1] = c1 * c3 - s1 * s2 * s3;
  R[2][1] = -c2 * s1;
  R[0][2] = s1 * s3 - c1 * c3 * s2;
  R[1][2] = c3 * s1 + c1 * s2 * s3;
  R[2][2] = c1 * c2;
  // Change of frame C = diag(1, -1, -1) (y down, z away -> y up, z towards the viewer): C R C.
  const glm::mat3 C(glm::vec3(1, 0, 0), glm::vec3(0, -1, 0), glm::vec3(0, 0, -1));
  return C * R * C;
}

}  // namespace upperface::render
