// Builds the bundled stylised head procedurally and writes it as binary glTF with tinygltf.
// Units are metres; the head faces +z with y up (glTF's convention); the subject's left is +x.
#include "upperface/render/default_head.hpp"

#include <tiny_gltf.h>

#include <cmath>
#include <cstring>
#include <functional>
#include <glm/glm.hpp>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "upperface/base/atomic_write.hpp"
#include "upperface/base/error.hpp"

namespace upperface::render {

namespace {

constexpr float kPi = 3.14159265358979f;
float rad(float deg) { return deg * kPi / 180.0f; }
float smooth(float e0, float e1, float x) {
  float t = std::clamp((x - e0) / (e1 - e0), 0.0f, 1.0f);
  return t * t * (3 - 2 * t);
}
float gauss(float dx, float dy, float sx, float sy) {
  return std::exp(-0.5f * (dx * dx / (sx * sx) + dy * dy / (sy * sy)));
}

// ---- [SECTION] the skin surface ----
// Half extents of the head ellipsoid and its shaping, as functions of the unit direction's y.
constexpr float kA = 0.076f;       // half width
constexpr float kBTop = 0.118f;    // crown height above the centre
constexpr float kBBot = 0.106f;    // chin depth below the centre
constexpr float kCFront = 0.094f;  // face depth
constexpr float kCBack = 0.104f;   // back of the skull

float width_scale(float dy) {  // the jaw narrows towards the chin
  float t = std::max(0.0f, -dy);
  return 1.0f - 0.30f * std::pow(t, 1.6f) + 0.03f * std::max(0.0f, dy);
}
float front_depth(float dy) { return kCFront * (1.0f - 0.10f * std::pow(std::max(0.0f, -dy), 2.0f)); }
float back_depth(float dy) {
  float t = std::max(0.0f, -dy);
  return kCBack * (1.0f - 0.45f * t * t) * (1.0f + 0.05f * std::max(0.0f, dy));
}

// Eye centres (left eye at +x) and feature heights, in head space (centre of the skull at 0).
constexpr float kEyeX = 0.032f, kEyeY = 0.010f, kEyeR = 0.0122f;
constexpr float kBrowY = 0.034f, kMouthY = -0.060f;

// Relief of the front of the face, added along +z: sockets, brow ridge, nose, cheekbones, lips, chin.
float relief(float x, float y) {
  const float ax = std::abs(x);
  float d = 0;
  d -= 0.0105f * gauss(ax - kEyeX, y - kEyeY + 0.001f, 0.016f, 0.011f);  // eye sockets
  d += 0.0040f * gauss(ax - 0.030f, y - 0.030f, 0.022f, 0.007f);         // brow ridge
  // Nose: grows from the bridge (between the eyes) to the tip, then drops to the upper lip.
  const float tip_y = -0.030f;
  float along = smooth(0.016f, tip_y, y);
  float below = y < tip_y ? std::exp(-std::pow((y - tip_y) / 0.0075f, 2.0f)) : 1.0f;
  float sx = 0.0055f + 0.0050f * smooth(0.0f, tip_y, y);
  d += 0.021f * std::pow(along, 1.3f) * below * std::exp(-0.5f * x * x / (sx * sx));
  d += 0.0060f * gauss(ax - 0.011f, y - tip_y + 0.004f, 0.0055f, 0.0050f);  // nostril wings
  d += 0.0040f * gauss(x, y - tip_y + 0.006f, 0.005f, 0.004f);              // tip
  d += 0.0055f * gauss(ax - 0.043f, y + 0.016f, 0.017f, 0.013f);            // cheekbones
  d += 0.0045f * gauss(x, y - kMouthY, 0.020f, 0.011f);                     // muzzle under the lips
  d -= 0.0015f * gauss(x, y - kMouthY + 0.012f, 0.004f, 0.006f);            // philtrum groove
  d -= 0.0025f * gauss(x, y + 0.080f, 0.020f, 0.005f);                      // fold above the chin
  d += 0.0060f * gauss(x, y + 0.096f, 0.017f, 0.010f);                      // chin
  return d;
}

// Extra relief driven by morph targets on the skin itself (wrinkles and creases).
struct SkinPose {
  float inner_up = 0, down_l = 0, down_r = 0, cheek_l = 0, cheek_r = 0;
};
float pose_relief(float x, float y, const SkinPose& p) {
  float d = 0;
  // browInnerUp: horizontal forehead wrinkles over the centre of the forehead.
  const float fw = gauss(x, y - 0.060f, 0.030f, 0.014f);
  d += p.inner_up * (0.0011f * std::sin((y - 0.045f) * 2 * kPi / 0.011f) * fw +
                     0.0015f * gauss(x, y - 0.044f, 0.016f, 0.008f));
  // browDown: vertical creases between the brows and skin bunched above the inner brow.
  for (int side = -1; side <= 1; side += 2) {
    const float w = side > 0 ? p.down_l : p.down_r;
    d -= w * 0.0016f * gauss(x - side * 0.0055f, y - 0.030f, 0.0018f, 0.007f);
    d += w * 0.0022f * gauss(x - side * 0.016f, y - 0.037f, 0.009f, 0.006f);
    const float c = side > 0 ? p.cheek_l : p.cheek_r;  // cheekSquint: the cheek bunches up under the eye
    d += c * 0.0040f * gauss(x - side * 0.040f, y + 0.006f, 0.014f, 0.009f);
  }
  return d;
}

float front_mask(float dz) { return smooth(0.15f, 0.55f, dz); }

// The skin point in direction (theta from the crown, phi from the front around y).
glm::vec3 skin_point(float theta, float phi, const SkinPose& pose) {
  const float dx = std::sin(theta) * std::sin(phi), dy = std::cos(theta),
              dz = std::sin(theta) * std::cos(phi);
  glm::vec3 p;
  p.x = kA * width_scale(dy) * dx;
  p.y = (dy > 0 ? kBTop : kBBot) * dy;
  p.z = (dz > 0 ? front_depth(dy) : back_depth(dy)) * dz;
  if (dz > 0) p.z += (relief(p.x, p.y) + pose_relief(p.x, p.y, pose)) * front_mask(dz);
  return p;
}

// z of the skin at a front point (x, y): the same surface solved for the direction.
float skin_front_z(float x, float y, const SkinPose& pose = {}) {
  const float dy = std::clamp(y / (y > 0 ? kBTop : kBBot), -0.999f, 0.999f);
  const float dx = x / (kA * width_scale(dy));
  const float dz = std::sqrt(std::max(0.0f, 1 - dx * dx - dy * dy));
  return front_depth(dy) * dz + (relief(x, y) + pose_relief(x, y, pose)) * front_mask(dz);
}

// ---- [SECTION] meshes with morph targets ----
struct Mesh {
  std::vector<glm::vec3> p;
  std::vector<glm::vec4> c;
  std::vector<uint32_t> idx;
  std::vector<std::pair<std::string, std::vector<glm::vec3>>> targets;  // absolute positions per target
  float roughness = 0.6f;
  bool double_sided = false;  // an open piece whose inside shows (the hair's rim, the lips' ends)
};

// Flips the triangles idx[first_index..] (all made from vertices p[first_vertex..]) if they face
// inwards. Outside is where sum(face normal . (centroid - C)) over the piece is positive, C the
// piece's own vertex centroid: for a closed surface that sum is 3 x its volume, positive for any C
// when the normals point out; for a shell or a dome (hair, lids, cheek pads) C lies on the concave
// side. A flat piece (the lips' seam) has no inside and faces the viewer (+z).
void orient_outward(Mesh& m, size_t first_vertex, size_t first_index) {
  glm::dvec3 centre(0);
  for (size_t k = first_vertex; k < m.p.size(); ++k) centre += glm::dvec3(m.p[k]);
  centre /= double(m.p.size() - first_vertex);
  double out = 0, scale = 0, towards_viewer = 0;
  for (size_t t = first_index; t + 2 < m.idx.size(); t += 3) {
    const glm::dvec3 a(m.p[m.idx[t]]), b(m.p[m.idx[t + 1]]), c(m.p[m.idx[t + 2]]);
    const glm::dvec3 n = glm::cross(b - a, c - a), r = (a + b + c) / 3.0 - centre;
    out += glm::dot(n, r);
    scale += glm::length(n) * glm::length(r);
    towards_viewer += n.z;
  }
  const bool flat = std::abs(out) < 0.05 * scale;
  if (flat ? towards_viewer >= 0 : out >= 0) return;
  for (size_t t = first_index; t + 2 < m.idx.size(); t += 3) std::swap(m.idx[t + 1], m.idx[t + 2]);
}

// A (nu x nv) grid of quads from f(u, v) for u, v in [0, 1]; wrap_u joins the last column to the first.
// The triangles are wound counter-clockwise seen from outside (see orient_outward), so that the
// renderer may cull their back faces (the materials are single-sided).
void grid(Mesh& m, int nu, int nv, bool wrap_u, const std::function<glm::vec3(float, float)>& f,
          const std::function<glm::vec4(float, float)>& col) {
  const uint32_t base = uint32_t(m.p.size());
  const size_t first_index = m.idx.size();
  const int cols = wrap_u ? nu : nu + 1;
  for (int j = 0; j <= nv; ++j)
    for (int i = 0; i < cols; ++i) {
      const float u = float(i) / float(nu), v = float(j) / float(nv);
      m.p.push_back(f(u, v));
      m.c.push_back(col(u, v));
    }
  for (int j = 0; j < nv; ++j)
    for (int i = 0; i < nu; ++i) {
      const uint32_t a = base + uint32_t(j * cols + i), b = base + uint32_t(j * cols + (i + 1) % cols);
      const uint32_t c = a + uint32_t(cols), d = b + uint32_t(cols);
      m.idx.insert(m.idx.end(), {a, c, b, b, c, d});
    }
  orient_outward(m, base, first_index);
}

// Adds a target by re-evaluating the same grid generator with posed parameters.
void pad_targets(Mesh& m) {  // targets added before later parts keep those parts at rest
  for (auto& t : m.targets)
    for (size_t k = t.second.size(); k < m.p.size(); ++k) t.second.push_back(m.p[k]);
}
void add_target(Mesh& m, size_t first_vertex, const std::string& name, const std::vector<glm::vec3>& posed) {
  pad_targets(m);
  for (auto& t : m.targets)
    if (t.first == name) {
      for (size_t k = 0; k < posed.size(); ++k) t.second[first_vertex + k] = posed[k];
      return;
    }
  std::vector<glm::vec3> all = m.p;
  for (size_t k = 0; k < posed.size(); ++k) all[first_vertex + k] = posed[k];
  m.targets.push_back({name, all});
}

std::vector<glm::vec3> positions_of(int nu, int nv, bool wrap_u,
                                    const std::function<glm::vec3(float, float)>& f) {
  std::vector<glm::vec3> out;
  const int cols = wrap_u ? nu : nu + 1;
  for (int j = 0; j <= nv; ++j)
    for (int i = 0; i < cols; ++i) out.push_back(f(float(i) / float(nu), float(j) / float(nv)));
  return out;
}

std::vector<glm::vec3> normals(const std::vector<glm::vec3>& p, const std::vector<uint32_t>& idx) {
  std::vector<glm::vec3> n(p.size(), glm::vec3(0));
  for (size_t t = 0; t + 2 < idx.size(); t += 3) {
    glm::vec3 fn = glm::cross(p[idx[t + 1]] - p[idx[t]], p[idx[t + 2]] - p[idx[t]]);
    for (int k = 0; k < 3; ++k) n[idx[t + size_t(k)]] += fn;
  }
  for (auto& v : n) v = glm::length(v) > 1e-20f ? glm::normalize(v) : glm::vec3(0, 0, 1);
  return n;
}

// Colours are linear RGB (glTF COLOR_0).
const glm::vec4 kSkin(0.60f, 0.36f, 0.26f, 1), kHair(0.055f, 0.035f, 0.024f, 1),
    kBrow(0.045f, 0.028f, 0.020f, 1), kLash(0.02f, 0.012f, 0.01f, 1), kLip(0.46f, 0.17f, 0.15f, 1),
    kShirt(0.07f, 0.10f, 0.17f, 1), kSclera(0.70f, 0.67f, 0.62f, 1), kIris(0.10f, 0.17f, 0.22f, 1),
    kPupil(0.01f, 0.01f, 0.012f, 1);

glm::vec4 skin_colour(const glm::vec3& p) {
  const float ax = std::abs(p.x);
  float red = 0.28f * gauss(ax - 0.045f, p.y + 0.030f, 0.016f, 0.014f) +
              0.35f * gauss(p.x, p.y + 0.030f, 0.008f, 0.008f);
  glm::vec4 c = kSkin;
  c.r += 0.06f * red;
  c.g -= 0.05f * red;
  c.b -= 0.03f * red;
  return c;
}

Mesh make_skin() {
  Mesh m;
  m.roughness = 0.55f;
  const int nu = 96, nv = 76;
  auto f = [](const SkinPose& pose) {
    return [pose](float u, float v) { return skin_point(v * kPi, u * 2 * kPi, pose); };
  };
  grid(m, nu, nv, true, f({}),
       [&](float u, float v) { return skin_colour(skin_point(v * kPi, u * 2 * kPi, {})); });
  auto posed = [&](SkinPose p) { return positions_of(nu, nv, true, f(p)); };
  add_target(m, 0, "browInnerUp", posed({1, 0, 0, 0, 0}));
  add_target(m, 0, "browDown_L", posed({0, 1, 0, 0, 0}));
  add_target(m, 0, "browDown_R", posed({0, 0, 1, 0, 0}));
  add_target(m, 0, "cheekSquint_L", posed({0, 0, 0, 1, 0}));
  add_target(m, 0, "cheekSquint_R", posed({0, 0, 0, 0, 1}));
  // Ears: flattened ellipsoids on the sides, tilted back.
  for (int side = -1; side <= 1; side += 2) {
    const glm::vec3 c(float(side) * 0.071f, 0.0f, -0.012f);
    grid(
        m, 24, 16, true,
        [&](float u, float v) {
          const float th = v * kPi, ph = u * 2 * kPi;
          glm::vec3 q(0.010f * std::sin(th) * std::cos(ph), 0.029f * std::cos(th),
                      0.017f * std::sin(th) * std::sin(ph));
          q.z -= 0.15f * q.y;  // tilt
          q.x += float(side) * 0.004f * std::max(0.0f, std::sin(th) * std::cos(ph) * float(side));
          return c + q;
        },
        [&](float, float) { return kSkin * glm::vec4(0.93f, 0.9f, 0.9f, 1); });
  }
  return m;
}

// Hair: a shell over the skull from the crown down to a hairline that is high on the forehead and
// low at the back, thin at the hairline and fuller on top.
float hairline(float phi) {
  const float a = std::abs(std::remainder(phi, 2 * kPi));
  float y = 0.068f + 0.010f * smooth(0.0f, 0.5f, a);
  y = y + (0.030f - y) * smooth(0.6f, 1.35f, a);
  y = y + (-0.072f - y) * smooth(1.75f, 2.7f, a);
  return y;
}
Mesh make_hair() {
  Mesh m;
  m.roughness = 0.45f;
  m.double_sided = true;  // looking up, the inside of the rim shows below the hairline
  grid(
      m, 80, 18, true,
      [](float u, float v) {
        const float phi = u * 2 * kPi, hy = hairline(phi);
        const float th_edge = std::acos(std::clamp(hy / (hy > 0 ? kBTop : kBBot), -1.0f, 1.0f));
        const float th = th_edge * std::sqrt(v);
        const glm::vec3 p = skin_point(std::max(th, 1e-4f), phi, {});
        const glm::vec3 n =
            glm::normalize(glm::vec3(p.x / (kA * kA), p.y / (kBTop * kBTop), p.z / (kCBack * kCBack)));
        const float t = smooth(0.0f, 0.35f, 1 - v);
        return p + n * (0.0012f + 0.0105f * t);
      },
      [](float, float v) { return kHair * (1.0f - 0.15f * v); });
  return m;
}

// An eye, in its own frame (centre at 0, looking down +z): sclera, iris and pupil.
Mesh make_eye() {
  Mesh m;
  m.roughness = 0.25f;
  auto cap = [&](float r, float from_deg, float to_deg, glm::vec4 col) {
    grid(
        m, 28, 6, true,
        [&](float u, float v) {
          const float a = rad(from_deg + (to_deg - from_deg) * v), b = u * 2 * kPi;
          return glm::vec3(r * std::sin(a) * std::cos(b), r * std::sin(a) * std::sin(b), r * std::cos(a));
        },
        [&](float, float) { return col; });
  };
  cap(kEyeR, 26, 180, kSclera);
  cap(kEyeR * 1.006f, 0, 27.5f, kIris);
  cap(kEyeR * 1.012f, 0, 11.5f, kPupil);
  return m;
}

// Lids in the eye's frame: the upper lid edge at elevation e_up, the lower at e_lo (degrees; 0 = the
// pupil's height). A lid is a shell just outside the eyeball with a dark lash line on its edge.
struct LidPose {
  float e_up = 12, e_lo = -22;
};
constexpr int kLidNu = 36, kLidNv = 10;
glm::vec3 lid_point(bool upper, float u, float v, const LidPose& pose, int side) {
  const float lam = rad(-78 + 156 * u);  // around the eye, 0 = front
  const float corner = std::pow(std::abs(lam) / rad(78), 2.0f);
  const float edge = upper ? pose.e_up - 22 * corner : pose.e_lo + 14 * corner;
  const float far = upper ? 72.0f : -68.0f;
  // Rows 0..nv-2 go from far to the edge on the shell; the last row folds the edge onto the eyeball.
  const float rows = float(kLidNv - 1);
  const float vv = std::min(1.0f, v * float(kLidNv) / rows);
  const float e = rad(far + (edge - far) * vv);
  float r = kEyeR * (upper ? 1.11f : 1.10f);
  if (v > rows / float(kLidNv)) r = kEyeR * 1.015f;
  // The inner corner (towards the nose) sits a little lower, as on real eyes.
  const float tilt = rad(4.0f) * float(side) * std::sin(lam) * -1.0f;
  glm::vec3 q(r * std::cos(e) * std::sin(lam) * float(side), r * std::sin(e + tilt),
              r * std::cos(e) * std::cos(lam));
  return q;
}
Mesh make_lids(int side, const std::string& sfx) {
  Mesh m;
  m.roughness = 0.5f;
  for (int upper = 1; upper >= 0; --upper) {
    const size_t first = m.p.size();
    auto f = [&](LidPose pose) {
      return [=](float u, float v) { return lid_point(upper, u, v, pose, side); };
    };
    grid(m, kLidNu, kLidNv, false, f({}), [&](float, float v) {
      const float lash = upper ? smooth(0.80f, 0.9f, v) : 0.5f * smooth(0.80f, 0.9f, v);
      return glm::mix(kSkin * glm::vec4(0.95f, 0.88f, 0.86f, 1), kLash, lash);
    });
    auto posed = [&](LidPose p) { return positions_of(kLidNu, kLidNv, false, f(p)); };
    add_target(m, first, "eyeBlink" + sfx, posed(upper ? LidPose{-20, -22} : LidPose{12, -21}));
    add_target(m, first, "eyeWide" + sfx, posed(upper ? LidPose{34, -22} : LidPose{12, -27}));
    add_target(m, first, "eyeSquint" + sfx, posed(upper ? LidPose{5, -22} : LidPose{12, -9}));
    add_target(m, first, "cheekSquint" + sfx, posed(upper ? LidPose{10, -22} : LidPose{12, -14}));
  }
  return m;
}

// A brow in head space: a flattened tube riding on the forehead from the inner end (s = 0) out.
struct BrowPose {
  float inner_up = 0, down = 0, outer_up = 0;
};
glm::vec3 brow_point(float s, float b, const BrowPose& pose, int side) {
  float x = 0.011f + 0.045f * s;
  float y = kBrowY + 0.0065f * std::sin(kPi * std::min(1.0f, s * 1.2f)) - 0.004f * s;
  y += pose.inner_up * 0.0095f * std::pow(1 - s, 1.5f);
  y += pose.outer_up * 0.0090f * std::pow(s, 1.2f);
  y -= pose.down * 0.0070f * (1 - 0.45f * s);
  x -= pose.down * 0.0035f * (1 - s);
  const float h =
      (0.0062f * (1 - s) + 0.0030f * s) * smooth(0.0f, 0.06f, s) * (0.25f + 0.75f * smooth(1.0f, 0.88f, s));
  const float ang = b * 2 * kPi;
  const float yy = y + 0.5f * h * std::cos(ang);
  const float out =
      0.0006f + 0.0024f * std::max(0.0f, std::sin(ang)) * smooth(0.0f, 0.05f, s) * smooth(1.0f, 0.9f, s);
  const float xs = x * float(side);
  return glm::vec3(xs, yy, skin_front_z(xs, yy) + out);
}
Mesh make_brow(int side, const std::string& sfx) {
  Mesh m;
  m.roughness = 0.7f;
  const int nu = 32, nv = 10;
  auto f = [&](BrowPose pose) { return [=](float u, float v) { return brow_point(u, v, pose, side); }; };
  grid(m, nu, nv, false, f({}), [](float, float) { return kBrow; });
  auto posed = [&](BrowPose p) { return positions_of(nu, nv, false, f(p)); };
  add_target(m, 0, "browInnerUp", posed({1, 0, 0}));
  add_target(m, 0, "browDown" + sfx, posed({0, 1, 0}));
  add_target(m, 0, "browOuterUp" + sfx, posed({0, 0, 1}));
  return m;
}

// A cheek: a soft rounded pad on the cheekbone that rises and bulges with cheekSquint.
Mesh make_cheek(int side, const std::string& sfx) {
  Mesh m;
  m.roughness = 0.55f;
  const int nu = 32, nv = 16;
  auto f = [=](float lift) {
    return [=](float u, float v) {
      const float th = v * kPi * 0.5f, ph = u * 2 * kPi;  // a dome: v=0 top, v=1 rim
      const float cx = float(side) * 0.043f, cy = -0.020f + 0.0055f * lift;
      const float rx = 0.017f, ry = 0.012f + 0.001f * lift;
      const float x = cx + rx * std::sin(th) * std::cos(ph), y = cy + ry * std::sin(th) * std::sin(ph);
      const float height = (0.0010f + 0.0022f * lift) * std::cos(th);
      return glm::vec3(x, y, skin_front_z(x, y) + height - 0.0016f * (1 - std::cos(th)));
    };
  };
  grid(m, nu, nv, true, f(0), [&](float, float v) {
    glm::vec4 c = skin_colour(glm::vec3(float(side) * 0.045f, -0.03f, 0));
    return glm::mix(c * glm::vec4(1.02f, 0.97f, 0.97f, 1), c, v);
  });
  add_target(m, 0, "cheekSquint" + sfx, positions_of(nu, nv, true, f(1)));
  return m;
}

// Closed lips: two tubes along the mouth line over a dark seam.
Mesh make_mouth() {
  Mesh m;
  m.roughness = 0.4f;
  m.double_sided = true;  // the lips' tubes are open at the corners
  for (int upper = 1; upper >= 0; --upper) {
    grid(
        m, 48, 10, true,
        [&](float u, float v) {
          const float s = u;  // 0..1 across the mouth (wrapping the tube)
          const float a = v * 2 * kPi;
          const float x = 0.024f * std::cos(s * 2 * kPi) * (upper ? 1.0f : 0.92f);
          const float w = std::sqrt(std::max(0.0f, 1 - (x / 0.025f) * (x / 0.025f)));
          const float yc =
              kMouthY + (upper ? 0.0040f : -0.0045f) * w + (upper ? 0.0008f * gauss(x, 0, 0.004f, 1) : 0.0f);
          const float r = (upper ? 0.0030f : 0.0036f) * std::pow(w, 0.7f) + 0.0004f;
          const float y = yc + r * std::cos(a) * 0.8f;
          const float zoff = r * std::max(0.0f, std::sin(a) * (std::sin(s * 2 * kPi) > 0 ? 1.0f : 1.0f));
          return glm::vec3(x, y, skin_front_z(x, yc) + zoff * 0.9f + 0.0002f);
        },
        [&](float, float) { return kLip; });
  }
  // The seam between the lips.
  grid(
      m, 24, 1, false,
      [&](float u, float v) {
        const float x = -0.023f + 0.046f * u, y = kMouthY - 0.0006f + 0.0012f * (v - 0.5f);
        return glm::vec3(x, y, skin_front_z(x, y) + 0.0004f);
      },
      [](float, float) { return glm::vec4(0.08f, 0.025f, 0.025f, 1); });
  return m;
}

// Neck and shoulders (static: the head turns over them).
Mesh make_torso() {
  Mesh m;
  m.roughness = 0.8f;
  grid(
      m, 48, 12, true,
      [](float u, float v) {
        const float a = u * 2 * kPi, y = -0.045f - 0.125f * v;
        const float flare = 1.05f + 0.3f * smooth(0.6f, 1.0f, v);
        return glm::vec3(0.047f * flare * std::sin(a), y, -0.018f + 0.045f * flare * std::cos(a));
      },
      [](float, float v) { return kSkin * glm::vec4(0.92f, 0.92f, 0.92f, 1) * (1.0f - 0.25f * v); });
  grid(
      m, 64, 24, true,
      [](float u, float v) {
        const float th = v * kPi, ph = u * 2 * kPi;
        const float dx = std::sin(th) * std::sin(ph), dy = std::cos(th), dz = std::sin(th) * std::cos(ph);
        return glm::vec3(0.185f * dx, -0.215f + 0.072f * dy * (dy > 0 ? 1.0f : 1.6f), -0.025f + 0.100f * dz);
      },
      [](float, float) { return kShirt; });
  return m;
}

// ---- [SECTION] writing glTF ----
struct Writer {
  tinygltf::Model model;
  std::vector<unsigned char>& buf() { return model.buffers[0].data; }

  int view(const void* data, size_t bytes, int target) {
    while (buf().size() % 4) buf().push_back(0);
    tinygltf::BufferView bv;
    bv.buffer = 0;
    bv.byteOffset = buf().size();
    bv.byteLength = bytes;
    bv.target = target;
    const auto* p = static_cast<const unsigned char*>(data);
    buf().insert(buf().end(), p, p + bytes);
    model.bufferViews.push_back(bv);
    return int(model.bufferViews.size()) - 1;
  }
  int vec_accessor(const std::vector<glm::vec3>& v, bool minmax, int target = TINYGLTF_TARGET_ARRAY_BUFFER) {
    tinygltf::Accessor a;
    a.bufferView = view(v.data(), v.size() * 12, target);
    a.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
    a.type = TINYGLTF_TYPE_VEC3;
    a.count = v.size();
    if (minmax) {
      glm::vec3 lo(1e30f), hi(-1e30f);
      for (auto& p : v) lo = glm::min(lo, p), hi = glm::max(hi, p);
      a.minValues = {lo.x, lo.y, lo.z};
      a.maxValues = {hi.x, hi.y, hi.z};
    }
    model.accessors.push_back(a);
    return int(model.accessors.size()) - 1;
  }
  int add_mesh(const std::string& name, Mesh m) {
    pad_targets(m);
    tinygltf::Material mat;
    mat.name = name;
    mat.pbrMetallicRoughness.baseColorFactor = {1, 1, 1, 1};
    mat.pbrMetallicRoughness.metallicFactor = 0;
    mat.pbrMetallicRoughness.roughnessFactor = m.roughness;
    // Every piece is wound outwards (grid), so back faces can be culled unless its inside shows.
    mat.doubleSided = m.double_sided;
    model.materials.push_back(mat);
    tinygltf::Primitive pr;
    pr.mode = TINYGLTF_MODE_TRIANGLES;
    pr.material = int(model.materials.size()) - 1;
    auto n = normals(m.p, m.idx);
    pr.attributes["POSITION"] = vec_accessor(m.p, true);
    pr.attributes["NORMAL"] = vec_accessor(n, false);
    {
      tinygltf::Accessor a;
      a.bufferView = view(m.c.data(), m.c.size() * 16, TINYGLTF_TARGET_ARRAY_BUFFER);
      a.componentType = TINYGLTF_COMPONENT_TYPE_FLOAT;
      a.type = TINYGLTF_TYPE_VEC4;
      a.count = m.c.size();
      model.accessors.push_back(a);
      pr.attributes["COLOR_0"] = int(model.accessors.size()) - 1;
    }
    {
      tinygltf::Accessor a;
      a.bufferView = view(m.idx.data(), m.idx.size() * 4, TINYGLTF_TARGET_ELEMENT_ARRAY_BUFFER);
      a.componentType = TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT;
      a.type = TINYGLTF_TYPE_SCALAR;
      a.count = m.idx.size();
      model.accessors.push_back(a);
      pr.indices = int(model.accessors.size()) - 1;
    }
    tinygltf::Mesh mesh;
    mesh.name = name;
    std::vector<tinygltf::Value> names;
    for (const auto& [tname, pos] : m.targets) {
      auto tn = normals(pos, m.idx);
      std::vector<glm::vec3> dp(pos.size()), dn(pos.size());
      for (size_t k = 0; k < pos.size(); ++k) dp[k] = pos[k] - m.p[k], dn[k] = tn[k] - n[k];
      std::map<std::string, int> t;
      t["POSITION"] = vec_accessor(dp, true, 0);
      t["NORMAL"] = vec_accessor(dn, false, 0);
      pr.targets.push_back(t);
      names.emplace_back(tname);
      mesh.weights.push_back(0.0);
    }
    mesh.primitives.push_back(pr);
    if (!names.empty()) {
      tinygltf::Value::Object extras;
      extras["targetNames"] = tinygltf::Value(names);
      mesh.extras = tinygltf::Value(extras);
    }
    model.meshes.push_back(mesh);
    return int(model.meshes.size()) - 1;
  }
  int add_node(const std::string& name, int mesh, glm::vec3 t) {
    tinygltf::Node n;
    n.name = name;
    n.mesh = mesh;
    if (t != glm::vec3(0)) n.translation = {t.x, t.y, t.z};
    model.nodes.push_back(n);
    return int(model.nodes.size()) - 1;
  }
};

Mesh shifted(Mesh m, glm::vec3 d) {
  for (auto& p : m.p) p -= d;
  for (auto& t : m.targets)
    for (auto& p : t.second) p -= d;
  return m;
}

}  // namespace

void write_default_head(const std::filesystem::path& out) {
  Writer w;
  w.model.asset.version = "2.0";
  w.model.asset.generator = "upperface make-head";
  w.model.buffers.emplace_back();
  // The neck pivot: above the top of the spine, behind the jaw.
  const glm::vec3 pivot(0.0f, -0.070f, -0.020f);
  // Eye centres sit just behind the socket surface so that the lids close over them.
  std::vector<int> children;
  auto child = [&](const std::string& name, const Mesh& m, glm::vec3 origin) {
    children.push_back(w.add_node(name, w.add_mesh(name, shifted(m, origin)), origin - pivot));
  };
  child("head", make_skin(), glm::vec3(0));
  child("hair", make_hair(), glm::vec3(0));
  for (int side = 1; side >= -1; side -= 2) {
    const std::string sfx = side > 0 ? "_L" : "_R";
    const float ex = float(side) * kEyeX;
    const glm::vec3 eye(ex, kEyeY, skin_front_z(ex, kEyeY) - 0.0043f);
    child("eye" + sfx, shifted(make_eye(), -eye), eye);  // make_eye is in the eye frame
    // Lids are built in the eye frame already; shift them back into head space first.
    Mesh lids = make_lids(side, sfx);
    lids = shifted(lids, -eye);
    child("lid" + sfx, lids, eye);
    child("brow" + sfx, make_brow(side, sfx), glm::vec3(0));
    child("cheek" + sfx, make_cheek(side, sfx), glm::vec3(0));
  }
  child("mouth", make_mouth(), glm::vec3(0));
  tinygltf::Node pivot_node;
  pivot_node.name = "neck_pivot";
  pivot_node.translation = {pivot.x, pivot.y, pivot.z};
  pivot_node.children = children;
  w.model.nodes.push_back(pivot_node);
  const int pivot_index = int(w.model.nodes.size()) - 1;
  const int torso = w.add_node("torso", w.add_mesh("torso", make_torso()), glm::vec3(0));
  tinygltf::Node root;
  root.name = "upperface_head";
  root.children = {torso, pivot_index};
  w.model.nodes.push_back(root);
  tinygltf::Scene scene;
  scene.name = "upperface default head";
  scene.nodes = {int(w.model.nodes.size()) - 1};
  w.model.scenes.push_back(scene);
  w.model.defaultScene = 0;

  std::error_code ec;
  if (!out.parent_path().empty()) std::filesystem::create_directories(out.parent_path(), ec);
  // In memory first: write_file_atomic checks every write, tinygltf's file writer does not.
  tinygltf::TinyGLTF writer;
  std::ostringstream bytes;
  if (!writer.WriteGltfSceneToStream(&w.model, bytes, false, true))
    throw FileError(out, "cannot serialise the head");
  write_file_atomic(out, bytes.str());
}

}  // namespace upperface::render
