// Offscreen rendering through OSMesa: pixels change where the AU says and nowhere else, and head
// rotation moves the face the way OpenFace's axes and signs say.
#include <doctest/doctest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <glm/glm.hpp>

#include "shared_data.hpp"
#include "upperface/render/frame_state.hpp"
#include "upperface/render/head.hpp"
#include "upperface/render/osmesa_context.hpp"
#include "upperface/render/renderer.hpp"

using namespace upperface;
using namespace upperface::render;

namespace {

const std::filesystem::path kDefaultHead = std::filesystem::path(UPPERFACE_SOURCE_DIR) / "assets/head.glb";

// One GL context for the whole test binary (OSMesa contexts are cheap but not free).
OsmesaContext& gl() {
  static OsmesaContext ctx;
  return ctx;
}

struct Shot {
  int w, h;
  std::vector<unsigned char> rgb;
  int at(int x, int y, int c) const { return rgb[(size_t(y) * size_t(w) + size_t(x)) * 3 + size_t(c)]; }
};

struct Rig {
  Head head;
  std::unique_ptr<Renderer> renderer;
  std::unique_ptr<OffscreenTarget> target;
  FrameBuilder builder;
  Camera camera;
  int w, h;
  Rig(const std::filesystem::path& p, int width, int height, int samples = 4)
      : head((gl(), load_head(p))),
        builder(head, resolve_mapping(head, default_mapping())),
        w(width),
        h(height) {
    renderer = std::make_unique<Renderer>(head);
    target = std::make_unique<OffscreenTarget>(w, h, samples);
    camera = default_camera(head, float(w) / float(h));
  }
  Shot shoot(std::array<float, kNumChannels> v) {
    target->bind();
    renderer->draw(builder.from_values(v.data(), 0.0, camera), 0, 0, w, h);
    Shot s{w, h, std::vector<unsigned char>(size_t(w) * size_t(h) * 3)};
    target->read_rgb(s.rgb.data());
    return s;
  }
};

std::array<float, kNumChannels> pose(std::initializer_list<std::pair<Channel, float>> kv) {
  std::array<float, kNumChannels> v{};
  for (auto [c, x] : kv) v[size_t(index(c))] = x;
  return v;
}

// Pixels whose colour differs by more than `tol` in any channel; their count and centroid.
struct Diff {
  long count = 0;
  double cx = 0, cy = 0;
  int min_y = 1 << 30, max_y = -1;
};
Diff diff(const Shot& a, const Shot& b, int tol = 24) {
  Diff d;
  for (int y = 0; y < a.h; ++y)
    for (int x = 0; x < a.w; ++x) {
      int m = 0;
      for (int c = 0; c < 3; ++c) m = std::max(m, std::abs(a.at(x, y, c) - b.at(x, y, c)));
      if (m > tol) {
        ++d.count;
        d.cx += x;
        d.cy += y;
        d.min_y = std::min(d.min_y, y);
        d.max_y = std::max(d.max_y, y);
      }
    }
  if (d.count) d.cx /= double(d.count), d.cy /= double(d.count);
  return d;
}

// Screen position (pixels, y down) of a world point under the rig's camera.
glm::vec2 project(const Rig& r, glm::vec3 p) {
  glm::vec4 q = r.camera.projection(0.01f, 100.0f) * r.camera.view() * glm::vec4(p, 1.0f);
  return {(q.x / q.w * 0.5f + 0.5f) * float(r.w), (0.5f - q.y / q.w * 0.5f) * float(r.h)};
}

}  // namespace

TEST_CASE("the default head renders the same pixels twice for the same frame state") {
  Rig r(kDefaultHead, 192, 144);
  const auto v = pose({{Channel::AU01, 2.0f}, {Channel::RY, 0.1f}});
  Shot a = r.shoot(v), b = r.shoot(v);
  CHECK(a.rgb == b.rgb);
  // Something was drawn: the centre of the frame (the face) is skin, not background.
  long face_px = 0;
  for (int y = 40; y < 100; ++y)
    for (int x = 70; x < 120; ++x) face_px += a.at(x, y, 0) > a.at(x, y, 2) + 30;  // skin: red over blue
  CHECK(face_px > 1000);
}

TEST_CASE("AU01 changes the brow region of the default head and nothing below the eyes") {
  Rig r(kDefaultHead, 256, 192);
  Shot neutral = r.shoot(pose({})), raised = r.shoot(pose({{Channel::AU01, 4.0f}}));
  const Diff d = diff(neutral, raised);
  REQUIRE(d.count > 40);
  // The brows' rest position on screen, from the brow nodes' own bounds.
  float brow_y = 0, eye_y = 0;
  int nb = 0, ne = 0;
  for (const auto& n : r.head.nodes)
    for (const auto& p : n.primitives)
      for (const auto& v : p.position) {
        const glm::vec3 w = glm::vec3(n.world * glm::vec4(v, 1.0f));
        if (n.name.rfind("brow", 0) == 0) brow_y += project(r, w).y, ++nb;
        if (n.name.rfind("eye_", 0) == 0) eye_y += project(r, w).y, ++ne;
      }
  brow_y /= float(nb);
  eye_y /= float(ne);
  MESSAGE("changed pixels " << d.count << ", centroid y " << d.cy << ", brows at y " << brow_y << ", eyes at "
                            << eye_y);
  CHECK(std::abs(d.cy - brow_y) < 0.5 * (eye_y - brow_y) + 3);
  CHECK(d.max_y < eye_y);  // the eyes, nose and mouth stay the same
  // And AU04 (brow lowerer) moves them the other way: the changed band starts lower than AU01's.
  const Diff d4 = diff(neutral, r.shoot(pose({{Channel::AU04, 4.0f}})));
  REQUIRE(d4.count > 20);
  CHECK(d4.cy > d.cy);
}

TEST_CASE("head rotation follows OpenFace's axes and signs") {
  // The brow-raise difference marks the brows on screen; rotating the head moves that mark.
  Rig r(kDefaultHead, 256, 192);
  auto brows_at = [&](std::initializer_list<std::pair<Channel, float>> rot) {
    auto a = pose(rot);
    std::array<float, kNumChannels> b = a;
    b[size_t(index(Channel::AU01))] = 5.0f;
    b[size_t(index(Channel::AU02))] = 5.0f;
    Diff d = diff(r.shoot(a), r.shoot(b));
    REQUIRE(d.count > 30);
    return glm::vec2(float(d.cx), float(d.cy));
  };
  const glm::vec2 rest = brows_at({});
  SUBCASE("+RX pitches the face down (the brows move down the image)") {
    const glm::vec2 p = brows_at({{Channel::RX, 0.3f}});
    CHECK(p.y > rest.y + 5);
    CHECK(std::abs(p.x - rest.x) < 4);
  }
  SUBCASE("+RY turns the face towards the image's left (the subject's right)") {
    const glm::vec2 p = brows_at({{Channel::RY, 0.4f}});
    CHECK(p.x < rest.x - 5);
  }
  SUBCASE("+RZ rolls the top of the head towards the image's right (clockwise on screen)") {
    const glm::vec2 p = brows_at({{Channel::RZ, 0.3f}});
    CHECK(p.x > rest.x + 4);
  }
}

TEST_CASE("the Face Cap head loads as it is and its brows move with AU01") {
  REQUIRE_SHARED("data/heads/facecap_plain_notex.glb");
  Rig r(test::shared("data/heads/facecap_plain_notex.glb"), 192, 144);
  CHECK(r.head.blendshapes.size() == 52);
  CHECK(r.head.find_blendshape("browDownLeft") == r.head.find_blendshape("browDown_L"));
  // Untextured clay: the raised brows show as shading changes on the forehead, above the eyes.
  const Diff d = diff(r.shoot(pose({})), r.shoot(pose({{Channel::AU01, 5.0f}})), 6);
  MESSAGE("Face Cap AU01: " << d.count << " pixels changed, rows " << d.min_y << ".." << d.max_y);
  CHECK(d.count > 40);
  CHECK(d.cy < 0.5 * r.h);
  const Diff none = diff(r.shoot(pose({{Channel::AU06, 1.0f}})), r.shoot(pose({{Channel::AU06, 1.0f}})), 0);
  CHECK(none.count == 0);
}

TEST_CASE("read-back gives rows top first, RGBA as RGB, with and without MSAA") {
  // With MSAA the rows are flipped by the resolve blit; without, by glReadPixels itself
  // (GL_MESA_pack_invert) or by a copy.
  const auto v = pose({{Channel::AU01, 4.0f}, {Channel::RY, 0.2f}});
  std::vector<Shot> shots;
  for (int samples : {4, 0}) {
    CAPTURE(samples);
    Rig r(kDefaultHead, 128, 96, samples);
    const Shot a = r.shoot(v);
    // Rows come out top first: the top row is background (grey-blue), the face is in the middle,
    // and the background's gradient is lighter at the top than at the bottom.
    CHECK(a.at(4, 0, 2) >= a.at(4, 0, 0));
    CHECK(a.at(64, 48, 0) > a.at(64, 48, 2) + 30);
    CHECK(a.at(4, 0, 2) > a.at(4, 95, 2) + 20);
    std::vector<unsigned char> rgba(size_t(r.w) * size_t(r.h) * 4);
    r.target->bind();
    r.renderer->draw(r.builder.from_values(v.data(), 0.0, r.camera), 0, 0, r.w, r.h);
    r.target->read_rgba(rgba.data());
    bool same = true, opaque = true;
    for (size_t i = 0; i < a.rgb.size() / 3; ++i) {
      for (size_t c = 0; c < 3; ++c) same = same && rgba[i * 4 + c] == a.rgb[i * 3 + c];
      opaque = opaque && rgba[i * 4 + 3] == 255;  // no mouth mask: alpha 1
    }
    CHECK(same);
    CHECK(opaque);
    shots.push_back(a);
  }
  // Both paths give the same picture up to anti-aliased edges; upside down they would not.
  Shot flipped = shots[1];
  for (int y = 0; y < flipped.h; ++y)
    std::copy_n(&shots[1].rgb[size_t(flipped.h - 1 - y) * size_t(flipped.w) * 3], size_t(flipped.w) * 3,
                &flipped.rgb[size_t(y) * size_t(flipped.w) * 3]);
  const long edges = diff(shots[0], shots[1]).count, upside_down = diff(shots[0], flipped).count;
  MESSAGE("pixels differing MSAA 4 vs none: " << edges << ", vs none upside down: " << upside_down);
  CHECK(edges < upside_down / 10);
}

TEST_CASE("two buffers in flight: each frame reads back as it would alone") {
  for (int samples : {0, 4}) {
    CAPTURE(samples);
    Rig r(kDefaultHead, 128, 96, samples);
    const auto va = pose({{Channel::AU01, 4.0f}}), vb = pose({{Channel::RY, 0.4f}}), vc = pose({{Channel::RX, 0.2f}});
    const Shot a = r.shoot(va), b = r.shoot(vb), c = r.shoot(vc);
    REQUIRE(a.rgb != b.rgb);
    OffscreenTarget two(r.w, r.h, samples, 2);
    CHECK(two.buffers() == 2);
    auto draw = [&](const std::array<float, kNumChannels>& v, int buffer) {
      two.bind(buffer);
      r.renderer->draw(r.builder.from_values(v.data(), 0.0, r.camera), 0, 0, r.w, r.h);
      two.submit(buffer);
    };
    auto read = [&](int buffer) {
      Shot s{r.w, r.h, std::vector<unsigned char>(size_t(r.w) * size_t(r.h) * 3)};
      two.read_rgb(s.rgb.data(), buffer);
      return s;
    };
    draw(va, 0);
    draw(vb, 1);  // both submitted before either is read
    CHECK(read(0).rgb == a.rgb);
    draw(vc, 0);  // buffer 0 again while buffer 1 still holds frame b
    CHECK(read(1).rgb == b.rgb);
    CHECK(read(0).rgb == c.rgb);
    CHECK_THROWS_AS(two.bind(2), Error);
    CHECK_THROWS_AS(two.read_rgb(nullptr, -1), Error);
  }
  CHECK_THROWS_AS(OffscreenTarget(64, 64, 0, 3), Error);
}

TEST_CASE("culling the bundled head's single-sided pieces changes no visible pixel, even at extreme poses") {
  // The same head with every primitive double-sided (no culling) is the reference.
  Rig culled(kDefaultHead, 320, 240, 0), both(kDefaultHead, 320, 240, 0);
  long single = 0;
  for (auto& n : both.head.nodes)
    for (auto& p : n.primitives) single += !p.double_sided, p.double_sided = true;
  REQUIRE(single >= 8);  // skin, eyes, lids, brows, cheeks, torso are single-sided
  both.renderer = std::make_unique<Renderer>(both.head);
  for (const auto& v :
       {pose({}), pose({{Channel::RX, 0.6f}}), pose({{Channel::RX, -0.5f}}), pose({{Channel::RY, 0.9f}}),
        pose({{Channel::RY, -1.4f}}), pose({{Channel::RZ, 0.4f}, {Channel::RY, 0.5f}}),
        pose({{Channel::AU04, 5.0f}, {Channel::AU06, 5.0f}, {Channel::AU07, 5.0f}, {Channel::RX, 0.3f}})}) {
    const Diff d = diff(culled.shoot(v), both.shoot(v), 8);
    CAPTURE(v[size_t(index(Channel::RX))]);
    CAPTURE(v[size_t(index(Channel::RY))]);
    CHECK(d.count <= 5);  // of 76,800: a pixel or two where the neck tube's open top shows at grazing angles
  }
}

TEST_CASE("the mouth mask in alpha: 1 on the mouth, 0 on the nose above it and on the background") {
  Rig r(kDefaultHead, 256, 192, 0);
  r.renderer->set_mouth_mask(true);
  auto alpha_at = [&](const std::array<float, kNumChannels>& v) {
    const FrameState s = r.builder.from_values(v.data(), 0.0, r.camera);
    r.target->bind();
    r.renderer->draw(s, 0, 0, r.w, r.h);
    std::vector<unsigned char> rgba(size_t(r.w) * size_t(r.h) * 4);
    r.target->read_rgba(rgba.data());
    const auto e = mouth_on_screen(r.head, s, r.w, r.h);
    REQUIRE(e);
    return std::make_pair(rgba, *e);
  };
  const auto [front, e] = alpha_at(pose({}));
  auto a = [&](const std::vector<unsigned char>& px, float x, float y) {
    return int(px[(size_t(std::lround(y)) * size_t(r.w) + size_t(std::lround(x))) * 4 + 3]);
  };
  CHECK(a(front, e.cx, e.cy) == 255);              // the lips
  CHECK(a(front, 2, 2) == 0);                      // background
  CHECK(a(front, e.cx, e.cy - 3.0f * e.ay) == 0);  // the nose base above the mouth region
  // Looking down (+RX) the nose tip covers the mouth's centre on screen: it is not mouth.
  const auto [down, ed] = alpha_at(pose({{Channel::RX, 0.7f}}));
  CHECK(a(down, ed.cx, ed.cy) == 0);
  // And without the mask, alpha is 1 everywhere (the viewer shows the texture as drawn).
  r.renderer->set_mouth_mask(false);
  r.shoot(pose({}));
  std::vector<unsigned char> rgba(size_t(r.w) * size_t(r.h) * 4);
  r.target->read_rgba(rgba.data());
  long opaque = 0;
  for (size_t i = 3; i < rgba.size(); i += 4) opaque += rgba[i] == 255;
  CHECK(opaque == long(r.w) * r.h);
}

TEST_CASE("morph targets added on the CPU: the pixels of a head whose rest pose holds the offsets") {
  Rig r(kDefaultHead, 256, 192, 0);
  const auto v = pose({{Channel::AU01, 3.0f}, {Channel::AU04, 1.5f}, {Channel::AU05, 2.0f},
                       {Channel::AU06, 2.5f}, {Channel::AU07, 1.0f}, {Channel::RY, 0.15f}});
  const FrameState s = r.builder.from_values(v.data(), 0.0, r.camera);
  auto shoot = [&](Renderer& renderer, const FrameState& st) {
    r.target->bind();
    renderer.draw(st, 0, 0, r.w, r.h);
    Shot out{r.w, r.h, std::vector<unsigned char>(size_t(r.w) * size_t(r.h) * 3)};
    r.target->read_rgb(out.rgb.data());
    return out;
  };
  const Shot neutral = r.shoot(pose({{Channel::RY, 0.15f}}));
  const Shot morphed = shoot(*r.renderer, s);
  // The same offsets baked into a copy of the head's rest pose, drawn with no active weight.
  Head baked = r.head;
  int active = 0;
  for (auto& n : baked.nodes)
    for (auto& p : n.primitives)
      for (const auto& t : p.targets) {
        const float w = s.weights[size_t(t.blendshape)];
        if (w == 0.0f) continue;
        ++active;
        for (size_t i = 0; i < p.position.size(); ++i) {
          p.position[i] += w * t.dpos[i];
          p.normal[i] += w * t.dnormal[i];
        }
      }
  REQUIRE(active >= 5);
  FrameState rest = s;
  std::fill(rest.weights.begin(), rest.weights.end(), 0.0f);
  Renderer baked_renderer(baked);
  const Shot reference = shoot(baked_renderer, rest);
  CHECK(diff(neutral, morphed).count > 100);  // the weights move the face
  const Diff d = diff(morphed, reference, 2);
  MESSAGE("pixels differing by more than 2 of 255 from the baked head: " << d.count);
  CHECK(d.count <= 10);  // float summation order only: a few edge pixels at most
  // Back to no active weight: the rest pose is uploaded again, not the last morphed one.
  CHECK(r.shoot(pose({{Channel::RY, 0.15f}})).rgb == neutral.rgb);
}

TEST_CASE("the background painted on the CPU is the one the renderer draws, and no head pixel is taken for it") {
  Rig r(kDefaultHead, 256, 192, 0);
  const size_t n = size_t(r.w) * size_t(r.h) * 4;
  for (const bool mask : {true, false}) {
    for (const auto& v : {pose({}), pose({{Channel::RY, 0.5f}, {Channel::RX, 0.3f}, {Channel::AU01, 3.0f}})}) {
      CAPTURE(mask);
      r.renderer->set_mouth_mask(mask);
      const FrameState s = r.builder.from_values(v.data(), 0.0, r.camera);
      auto frame = [&](bool cpu) {
        r.renderer->set_cpu_background(cpu);
        r.target->bind();
        r.renderer->draw(s, 0, 0, r.w, r.h);
        std::vector<unsigned char> rgba(n);
        r.target->read_rgba(rgba.data());
        return rgba;
      };
      const auto drawn = frame(false);
      auto cleared = frame(true);
      r.renderer->set_cpu_background(false);
      long background = 0, head = 0;
      for (size_t i = 0; i < n; i += 4) {
        const bool zero = cleared[i] == 0 && cleared[i + 1] == 0 && cleared[i + 2] == 0 && cleared[i + 3] == 0;
        background += zero;
        if (!zero) {  // a head pixel: exactly the pixel drawn with the background behind it
          ++head;
          if (!std::equal(&cleared[i], &cleared[i + 4], &drawn[i])) FAIL("head pixel " << i / 4 << " differs");
        }
      }
      CHECK(background > n / 4 / 3);  // the head leaves much of the frame to the background
      CHECK(head > n / 4 / 10);
      fill_background(cleared.data(), r.w, 0, r.w, r.h, mask);
      int worst = 0;
      long off = 0;
      for (size_t i = 0; i < n; ++i) {
        const int d = std::abs(int(cleared[i]) - int(drawn[i]));
        worst = std::max(worst, d);
        off += d != 0;
      }
      MESSAGE("background values one step off: " << off << " of " << n << " (mouth mask " << mask << ")");
      CHECK(worst <= 1);  // the GPU's float interpolation and rounding, at most one step
      CHECK(off <= long(n) / 200);  // and rarely even that
    }
  }
  std::vector<unsigned char> row(16 * 4, 0);
  CHECK_THROWS_AS(fill_background(row.data(), 16, 8, 9, 1, false), Error);
}
