// AU-to-blendshape mapping: defaults, JSON reading/writing, and ARKit weights per frame.
#include "upperface/render/mapping.hpp"

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "upperface/base/error.hpp"
#include "upperface/base/json.hpp"
#include "upperface/render/blendshapes.hpp"

namespace upperface::render {

AuMapping default_mapping() {
  AuMapping m;
  auto set = [&](Channel c, std::vector<BlendshapeWeight> bs) {
    m.aus[size_t(index(c))].blendshapes = std::move(bs);
  };
  set(Channel::AU01, {{"browInnerUp", 1.0f}});
  set(Channel::AU02, {{"browOuterUp_L", 1.0f}, {"browOuterUp_R", 1.0f}});
  set(Channel::AU04, {{"browDown_L", 1.0f}, {"browDown_R", 1.0f}});
  set(Channel::AU05, {{"eyeWide_L", 1.0f}, {"eyeWide_R", 1.0f}});
  set(Channel::AU06, {{"cheekSquint_L", 1.0f}, {"cheekSquint_R", 1.0f}});
  set(Channel::AU07, {{"eyeSquint_L", 1.0f}, {"eyeSquint_R", 1.0f}});
  return m;
}

namespace {
float number(const nlohmann::json& j, const std::filesystem::path& path, const std::string& where, float lo,
             float hi) {
  if (!j.is_number()) throw FileError(path, where + " must be a number, got " + j.dump());
  double v = j.get<double>();
  if (!(v >= lo && v <= hi))
    throw FileError(path, where + " = " + j.dump() + " is outside [" + std::to_string(lo) + ", " +
                              std::to_string(hi) + "]");
  return float(v);
}
}  // namespace

namespace {
AuMapping mapping_from_json(const nlohmann::json& j, const std::filesystem::path& path);
}  // namespace

AuMapping load_mapping(const std::filesystem::path& path) {
  if (!std::ifstream(path)) throw FileError(path, "cannot open the mapping file");
  const nlohmann::json j = read_json_file(path, std::size_t(16) << 20);
  return with_json_errors(path, [&] { return mapping_from_json(j, path); });
}

namespace {
AuMapping mapping_from_json(const nlohmann::json& j, const std::filesystem::path& path) {
  if (!j.is_object()) throw FileError(path, "a mapping must be a JSON object");
  AuMapping m = default_mapping();
  for (auto& [key, val] : j.items()) {
    if (key == "format") {
      if (val != "upperface-au-mapping/1")
        throw FileError(path, "unsupported format " + val.dump() + " (expected \"upperface-au-mapping/1\")");
    } else if (key == "au_full_scale") {
      m.au_full_scale = number(val, path, key, 1e-3f, 100.0f);
    } else if (key == "aus") {
      if (!val.is_object()) throw FileError(path, "\"aus\" must be an object of AU names");
      for (auto& [au, spec] : val.items()) {
        auto c = channel_from_name(au);
        if (!c || !is_au(*c))
          throw FileError(path, "\"aus\": unknown action unit '" + au + "' (AU01 AU02 AU04 AU05 AU06 AU07)");
        if (!spec.is_object()) throw FileError(path, "\"aus\"." + au + " must be an object");
        AuTarget t;
        for (auto& [k, v] : spec.items()) {
          if (k == "gain") {
            t.gain = number(v, path, au + ".gain", -100.0f, 100.0f);
          } else if (k == "blendshapes") {
            if (!v.is_object()) throw FileError(path, au + ".blendshapes must be an object {name: weight}");
            for (auto& [bs, w] : v.items()) {
              if (bs.empty()) throw FileError(path, au + ".blendshapes has an empty name");
              t.blendshapes.push_back({bs, number(w, path, au + ".blendshapes." + bs, -10.0f, 10.0f)});
            }
          } else {
            throw FileError(path, "\"aus\"." + au + ": unknown key '" + k + "' (gain, blendshapes)");
          }
        }
        m.aus[size_t(index(*c))] = std::move(t);
      }
    } else if (key == "rotation_gain") {
      if (!val.is_object()) throw FileError(path, "\"rotation_gain\" must be an object {RX, RY, RZ}");
      for (auto& [ch, g] : val.items()) {
        auto c = channel_from_name(ch);
        if (!c || is_au(*c))
          throw FileError(path, "\"rotation_gain\": unknown channel '" + ch + "' (RX RY RZ)");
        m.rotation_gain[size_t(index(*c) - kNumAUs)] =
            number(g, path, "rotation_gain." + ch, -100.0f, 100.0f);
      }
    } else {
      throw FileError(path, "unknown key '" + key + "' (format, au_full_scale, aus, rotation_gain)");
    }
  }
  return m;
}
}  // namespace

std::string mapping_to_json(const AuMapping& m) {
  nlohmann::ordered_json j;
  j["format"] = "upperface-au-mapping/1";
  j["au_full_scale"] = m.au_full_scale;
  nlohmann::ordered_json aus = nlohmann::ordered_json::object();
  for (int a = 0; a < kNumAUs; ++a) {
    nlohmann::ordered_json bs = nlohmann::ordered_json::object();
    for (const auto& b : m.aus[size_t(a)].blendshapes) bs[b.name] = b.weight;
    aus[std::string(name(channel_at(a)))] = {{"gain", m.aus[size_t(a)].gain}, {"blendshapes", bs}};
  }
  j["aus"] = aus;
  j["rotation_gain"] = {{"RX", m.rotation_gain[0]}, {"RY", m.rotation_gain[1]}, {"RZ", m.rotation_gain[2]}};
  return j.dump(2) + "\n";
}

std::array<float, 52> arkit_weights(const AuMapping& m, const float* au_values) {
  std::array<float, 52> w{};
  for (int a = 0; a < kNumAUs; ++a) {
    const float x = au_values[a] / m.au_full_scale;
    for (const auto& b : m.aus[size_t(a)].blendshapes)
      if (auto i = arkit_index(b.name)) w[size_t(*i)] += m.aus[size_t(a)].gain * b.weight * x;
  }
  for (auto& v : w) v = std::clamp(v, 0.0f, 1.0f);
  return w;
}

}  // namespace upperface::render
