// Animation export: glTF with morph-weight and rotation channels, and Live Link Face CSV.
#include "upperface/render/interchange.hpp"

#include <tiny_gltf.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <sstream>

#include "gltf_node.hpp"
#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"
#include "upperface/render/blendshapes.hpp"

namespace upperface::render {

namespace {

int add_floats(tinygltf::Model& m, const std::vector<float>& v, int type, bool minmax) {
  if (m.buffers.empty()) m.buffers.emplace_back();
  auto& buf = m.buffers[0].data;
  while (buf.size() % 4) buf.push_back(0);
  tinygltf::BufferView bv;
  bv.buffer = 0;
  bv.byteOffset = buf.size();
  bv.byteLength = v.size() * 4;
  const auto* p = reinterpret_cast<const unsigned char*>(v.data());
  buf.insert(buf.end(), p, p + v.size() * 4);
  m.bufferViews.push_back(bv);
  tinygltf::Accessor a;
  a.bufferView = int(m.bufferViews.size()) - 1;
  a.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
  a.type = type;
  const int nc = tinygltf::GetNumComponentsInType(uint32_t(type));
  a.count = v.size() / size_t(nc);
  if (minmax && !v.empty()) {
    a.minValues.assign(size_t(nc), 1e300);
    a.maxValues.assign(size_t(nc), -1e300);
    for (size_t i = 0; i < v.size(); ++i) {
      a.minValues[i % size_t(nc)] = std::min(a.minValues[i % size_t(nc)], double(v[i]));
      a.maxValues[i % size_t(nc)] = std::max(a.maxValues[i % size_t(nc)], double(v[i]));
    }
  }
  m.accessors.push_back(a);
  return int(m.accessors.size()) - 1;
}

}  // namespace

void export_gltf_animation(const Head& head, const ResolvedMapping& mapping, const Curves& curves,
                           const std::filesystem::path& out) {
  if (curves.frames() <= 0 || !(curves.fps > 0)) throw Error("nothing to export: the curves have no frames");
  tinygltf::TinyGLTF io;
  tinygltf::Model model;
  std::string err, warn;
  const bool glb = head.source.extension() == ".glb" || head.source.extension() == ".GLB";
  const bool ok = glb ? io.LoadBinaryFromFile(&model, &err, &warn, head.source.string())
                      : io.LoadASCIIFromFile(&model, &err, &warn, head.source.string());
  if (!ok) throw FileError(head.source, "cannot re-read the head for export: " + err);
  model.animations.clear();

  const size_t nn = model.nodes.size();
  std::vector<int> parent(nn, -1);
  for (size_t i = 0; i < nn; ++i)
    for (int c : model.nodes[i].children) parent[size_t(c)] = int(i);
  int pivot = -1;
  for (size_t i = 0; i < nn; ++i)
    if (!head.pivot_node.empty() && model.nodes[i].name == head.pivot_node) pivot = int(i);

  // Insert P (at the pivot, animated rotation) -> Q (back by the pivot) above the turning subtree.
  glm::mat4 parent_world(1.0f);
  if (pivot >= 0)
    for (int p = parent[size_t(pivot)]; p >= 0; p = parent[size_t(p)])
      parent_world = gltf_local_matrix(model.nodes[size_t(p)]) * parent_world;
  const glm::vec3 p_local = glm::vec3(glm::inverse(parent_world) * glm::vec4(head.pivot, 1.0f));
  glm::mat3 L = glm::mat3(parent_world);
  for (int c = 0; c < 3; ++c) L[c] = glm::normalize(L[c]);
  tinygltf::Node P, Q;
  P.name = "upperface_neck_rotation";
  P.translation = {p_local.x, p_local.y, p_local.z};
  Q.name = "upperface_neck_offset";
  Q.translation = {-p_local.x, -p_local.y, -p_local.z};
  const int qi = int(nn), pi = int(nn) + 1;
  if (pivot >= 0) {
    Q.children = {pivot};
    P.children = {qi};
    if (int par = parent[size_t(pivot)]; par >= 0) {
      for (auto& c : model.nodes[size_t(par)].children)
        if (c == pivot) c = pi;
    } else {
      for (auto& sc : model.scenes)
        for (auto& r : sc.nodes)
          if (r == pivot) r = pi;
    }
  } else {
    if (model.scenes.empty()) throw FileError(head.source, "has no scene to animate");
    auto& sc = model.scenes[size_t(std::max(0, model.defaultScene))];
    Q.children = sc.nodes;
    P.children = {qi};
    sc.nodes = {pi};
  }
  model.nodes.push_back(Q);
  model.nodes.push_back(P);

  const long n = curves.frames();
  FrameBuilder fb(head, mapping);
  std::vector<float> times(static_cast<size_t>(n)), quats;
  std::vector<FrameState> states;
  states.reserve(size_t(n));
  for (long k = 0; k < n; ++k) {
    times[size_t(k)] = float(double(k) / curves.fps);
    std::array<float, kNumChannels> row;
    for (int c = 0; c < kNumChannels; ++c) row[size_t(c)] = curves.values(k, c);
    states.push_back(fb.from_values(row.data(), times[size_t(k)], Camera{}));
    const auto& r = states.back().rotation;
    const glm::mat3 Rw = openface_rotation_to_gltf(r.x, r.y, r.z);
    const glm::quat q = glm::normalize(glm::quat_cast(glm::transpose(L) * Rw * L));
    quats.insert(quats.end(), {q.x, q.y, q.z, q.w});
  }
  tinygltf::Animation anim;
  anim.name = "upperface";
  const int t_acc = add_floats(model, times, TINYGLTF_TYPE_SCALAR, true);
  auto channel = [&](int node, const char* path, int out_acc) {
    tinygltf::AnimationSampler s;
    s.input = t_acc;
    s.output = out_acc;
    s.interpolation = "LINEAR";
    anim.samplers.push_back(s);
    tinygltf::AnimationChannel ch;
    ch.sampler = int(anim.samplers.size()) - 1;
    ch.target_node = node;
    ch.target_path = path;
    anim.channels.push_back(ch);
  };
  channel(pi, "rotation", add_floats(model, quats, TINYGLTF_TYPE_VEC4, false));
  for (size_t i = 0; i < nn; ++i) {
    const auto& node = model.nodes[i];
    if (node.mesh < 0) continue;
    const auto& mesh = model.meshes[size_t(node.mesh)];
    if (mesh.primitives.empty() || mesh.primitives[0].targets.empty()) continue;
    const size_t nt = mesh.primitives[0].targets.size();
    std::vector<int> bs(nt, -1);
    if (mesh.extras.IsObject() && mesh.extras.Has("targetNames")) {
      const auto& tn = mesh.extras.Get("targetNames");
      for (size_t t = 0; t < nt && t < tn.ArrayLen(); ++t)
        if (tn.Get(int(t)).IsString()) bs[t] = head.find_blendshape(tn.Get(int(t)).Get<std::string>());
    }
    std::vector<float> w;
    w.reserve(size_t(n) * nt);
    for (const auto& s : states)
      for (size_t t = 0; t < nt; ++t) w.push_back(bs[t] >= 0 ? s.weights[size_t(bs[t])] : 0.0f);
    channel(int(i), "weights", add_floats(model, w, TINYGLTF_TYPE_SCALAR, false));
  }
  model.animations.push_back(anim);
  model.asset.generator = "upperface export-anim (from " +
                          (model.asset.generator.empty() ? std::string("unknown") : model.asset.generator) +
                          ")";

  const bool out_glb = out.extension() == ".glb";
  // Serialised in memory, then saved by write_file_atomic, which checks every write (tinygltf's
  // file writer does not: a full disk would leave a truncated file in place).
  std::ostringstream bytes;
  if (!io.WriteGltfSceneToStream(&model, bytes, !out_glb, out_glb))
    throw FileError(out, "cannot serialise the animated glTF");
  write_file_atomic(out, bytes.str());
}

std::vector<std::string> livelink_value_columns() {
  std::vector<std::string> c;
  for (const auto& s : kArkitShapes) c.emplace_back(s.livelink);
  for (const char* n : {"HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
                        "RightEyeYaw", "RightEyePitch", "RightEyeRoll"})
    c.emplace_back(n);
  return c;
}

std::array<float, kLivelinkValues> livelink_values(const AuMapping& mapping, const Curves& curves, long k) {
  std::array<float, kLivelinkValues> v{};
  float au[kNumAUs];
  for (int a = 0; a < kNumAUs; ++a) au[a] = curves.values(k, a);
  const auto w = arkit_weights(mapping, au);
  std::copy(w.begin(), w.end(), v.begin());
  v[kNumArkitShapes + 0] = curves.at(k, Channel::RY) * mapping.rotation_gain[1];  // yaw
  v[kNumArkitShapes + 1] = curves.at(k, Channel::RX) * mapping.rotation_gain[0];  // pitch
  v[kNumArkitShapes + 2] = curves.at(k, Channel::RZ) * mapping.rotation_gain[2];  // roll
  return v;
}

std::string livelink_timecode(long k, double fps) {
  const double t = double(k) / fps;
  const long whole = long(std::floor(t));
  const double in_second = double(k) - double(whole) * fps;  // frames into this second
  const long ff = long(std::floor(in_second + 1e-9));
  const long sub = std::lround((in_second - double(ff)) * 1000.0);
  char buf[64];
  std::snprintf(buf, sizeof buf, "%02ld:%02ld:%02ld:%02ld.%03ld", whole / 3600, (whole / 60) % 60, whole % 60,
                ff, std::min(sub, 999L));
  return buf;
}

std::string livelink_csv_text(const AuMapping& mapping, const Curves& curves) {
  if (curves.frames() <= 0 || !(curves.fps > 0)) throw Error("nothing to export: the curves have no frames");
  std::string f = "Timecode,BlendShapeCount";
  for (const auto& c : livelink_value_columns()) f += ',' + c;
  f += '\n';
  char buf[64];
  for (long k = 0; k < curves.frames(); ++k) {
    f += livelink_timecode(k, curves.fps);
    f += ',' + std::to_string(kLivelinkValues);
    for (float x : livelink_values(mapping, curves, k)) {
      std::snprintf(buf, sizeof buf, ",%.6g", double(x));
      f += buf;
    }
    f += '\n';
  }
  return f;
}

void export_livelink_csv(const AuMapping& mapping, const Curves& curves, const std::filesystem::path& out) {
  write_file_atomic(out, livelink_csv_text(mapping, curves));
}

}  // namespace upperface::render
