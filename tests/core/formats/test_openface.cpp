// OpenFace ground truth: the two real files (1.x and 2.x), flagged-frame filling, resampling,
// rotation centring, and bad input. Expected values come from an independent Python reading of
// the CSVs (csv module + linear interpolation / window means, statistics.median).
#include <doctest/doctest.h>

#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/base/normalise.hpp"
#include "upperface/formats/curves.hpp"
#include "upperface/formats/openface.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
const char* kGreta = "data/openface/greta_AUParser_example.csv";
const char* kPyfeat = "data/openface/pyfeat_OpenFace_Test.csv";
void write(const fs::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }
void check_row(const Curves& c, long k, std::initializer_list<double> want,
               const std::array<double, 3>& centre) {
  int ch = 0;
  for (double w : want) {
    double expect = ch >= index(Channel::RX) ? w - centre[size_t(ch - index(Channel::RX))] : w;
    CHECK_MESSAGE(c.values(k, ch) == doctest::Approx(expect).epsilon(1e-5),
                  "frame " << k << " channel " << ch);
    ++ch;
  }
}
const char* kHead =
    "frame, timestamp, confidence, success, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, pose_Rx, "
    "pose_Ry, pose_Rz\n";
std::string error_of(const fs::path& p, OpenFaceOptions o = {}) {
  try {
    read_openface(p, o);
  } catch (const FileError& e) {
    CHECK(e.path() == p);
    return e.what();
  }
  FAIL("no FileError for " << p);
  return {};
}
}  // namespace

TEST_CASE("OpenFace 1.x (Greta, 15 fps, ',' header) resampled to 24 fps with centred rotations") {
  REQUIRE_SHARED(kGreta);
  OpenFaceData d = read_openface(test::shared(kGreta));
  CHECK(d.source_frames == 45);
  CHECK(d.flagged_frames == 0);
  CHECK(d.source_fps == doctest::Approx(15.0).epsilon(0.01));
  const Curves& c = d.curves;
  CHECK(c.fps == 24.0);
  CHECK_FALSE(c.synthetic);
  CHECK(c.source == "openface:greta_AUParser_example.csv");
  REQUIRE(c.frames() == 71);
  CHECK(d.rotation_centre[0] == doctest::Approx(-0.07051515151515152).epsilon(1e-6));
  CHECK(d.rotation_centre[1] == doctest::Approx(0.06785572139303489).epsilon(1e-6));
  CHECK(d.rotation_centre[2] == doctest::Approx(-0.08601492537313442).epsilon(1e-6));
  check_row(c, 0, {1.14, 2.24, 0.65, 1.03, 0.0, 0.0, -0.032, 0.089, -0.119}, d.rotation_centre);
  check_row(c, 1, {1.115124, 2.258657, 0.699751, 1.048657, 0, 0, -0.033866, 0.067856, -0.117756},
            d.rotation_centre);
  check_row(c, 10, {0.652488, 2.162488, 0.174975, 1.449851, 0, 0, -0.074224, 0.021751, -0.101254},
            d.rotation_centre);
  check_row(c, 70, {1.297525, 2.432778, 0.382374, 0.692677, 0, 0, -0.005288, 0.065773, -0.159465},
            d.rotation_centre);
  // Centred: the median of each rotation is now 0.
  auto med = rotation_centres(c);
  for (double m : med) CHECK(m == doctest::Approx(0.0).epsilon(1e-6));
  // Without centring the raw radians stay.
  OpenFaceOptions raw;
  raw.centre_rotations = false;
  OpenFaceData r = read_openface(test::shared(kGreta), raw);
  CHECK(r.curves.at(0, Channel::RX) == doctest::Approx(-0.032));
  CHECK(r.rotation_centre[0] == 0.0);
}

TEST_CASE("OpenFace 2.x (py-feat, ', ' header, 1000 fps timestamps): window means, --source-fps override") {
  REQUIRE_SHARED(kPyfeat);
  OpenFaceOptions raw;
  raw.centre_rotations = false;
  OpenFaceData d = read_openface(test::shared(kPyfeat), raw);
  CHECK(d.source_frames == 100);
  CHECK(d.flagged_frames == 0);  // confidence 0.883 >= 0.75, success 1
  CHECK(d.source_fps == doctest::Approx(1000.0).epsilon(0.01));
  REQUIRE(d.curves.frames() == 3);
  const std::array<double, 3> zero{};
  check_row(d.curves, 0, {0.62519, 0.661543, 0.540957, 0.121723, 0.0, 0.0, 0.344131, -0.019275, -0.022276},
            zero);
  check_row(d.curves, 1,
            {0.368281, 0.435896, 0.751445, 0.00471, 0.0, 0.009849, 0.35455, -0.003357, -0.020729}, zero);
  check_row(d.curves, 2,
            {0.301146, 0.513643, 0.603197, 0.001705, 0.0, 0.000496, 0.342489, 0.002983, -0.014806}, zero);

  OpenFaceOptions o30;
  o30.source_fps = 30;  // frame f at (f-1)/30 s: 3.3 s -> 80 frames at 24 fps, interpolated
  OpenFaceData e = read_openface(test::shared(kPyfeat), o30);
  REQUIRE(e.curves.frames() == 80);
  CHECK(e.rotation_centre[0] == doctest::Approx(0.34743425).epsilon(1e-6));
  CHECK(e.rotation_centre[1] == doctest::Approx(-0.000633801625).epsilon(1e-5));
  CHECK(e.rotation_centre[2] == doctest::Approx(-0.01856815).epsilon(1e-6));
  check_row(e.curves, 0, {0.6773, 0.4275, 0.2435, 0.3434, 0, 0, 0.29759, -0.063753, -0.019235},
            e.rotation_centre);
  check_row(e.curves, 1, {0.597275, 0.339975, 0.3595, 0.33055, 0, 0, 0.332741, -0.056322, -0.022235},
            e.rotation_centre);
  check_row(e.curves, 79, {0.20025, 0.5679, 0.6865, 0.02103, 0, 0, 0.337677, -0.001758, -0.016712},
            e.rotation_centre);

  // A confidence threshold above 0.883 leaves only frame 35 (0.983): every frame takes its values.
  OpenFaceOptions strict = o30;
  strict.min_confidence = 0.9;
  strict.centre_rotations = false;
  OpenFaceData s = read_openface(test::shared(kPyfeat), strict);
  CHECK(s.flagged_frames == 99);
  for (long k : {0L, 40L, 79L}) {
    CHECK(s.curves.at(k, Channel::AU01) == doctest::Approx(0.4408));
    CHECK(s.curves.at(k, Channel::RY) == doctest::Approx(-0.000831813));
  }
  // The result saves as a curves CSV and reads back.
  auto dir = test::scratch("openface_save");
  write_curves_csv(e.curves, dir / "gt.csv");
  Curves back = read_curves_csv(dir / "gt.csv");
  CHECK(back.frames() == 80);
  CHECK((back.values.array() == e.curves.values.array()).all());
  CHECK(back.source == "openface:pyfeat_OpenFace_Test.csv");
}

TEST_CASE("frames with success 0, low confidence or NaN are filled by interpolation") {
  auto dir = test::scratch("openface_fill");
  // 10 fps source; frame 2 failed, frame 3 has low confidence, frame 4 a NaN: filled from 1 and 5.
  write(dir / "a.csv", std::string(kHead) +
                           "1, 0.0, 0.98, 1, 1, 0, 0, 0, 0, 0, 0.1, 0, 0\n"
                           "2, 0.1, 0.98, 0, 9, 9, 9, 9, 9, 9, 9, 9, 9\n"
                           "3, 0.2, 0.10, 1, 9, 9, 9, 9, 9, 9, 9, 9, 9\n"
                           "4, 0.3, 0.98, 1, nan, 9, 9, 9, 9, 9, 9, 9, 9\n"
                           "5, 0.4, 0.98, 1, 5, 0, 0, 0, 0, 0, 0.5, 0, 0\n");
  OpenFaceOptions o;
  o.fps = 10;
  o.centre_rotations = false;
  OpenFaceData d = read_openface(dir / "a.csv", o);
  CHECK(d.flagged_frames == 3);
  REQUIRE(d.curves.frames() == 5);
  CHECK(d.curves.at(1, Channel::AU01) == doctest::Approx(2.0));
  CHECK(d.curves.at(2, Channel::AU01) == doctest::Approx(3.0));
  CHECK(d.curves.at(3, Channel::AU01) == doctest::Approx(4.0));
  CHECK(d.curves.at(3, Channel::RX) == doctest::Approx(0.4));
  CHECK(d.curves.at(2, Channel::AU02) == doctest::Approx(0.0));
  // Leading failed frames take the first good value.
  write(dir / "b.csv", std::string(kHead) + "1, 0.0, 0.98, 0, 7, 0, 0, 0, 0, 0, 0, 0, 0\n" +
                           "2, 0.1, 0.98, 1, 2, 0, 0, 0, 0, 0, 0, 0, 0\n");
  CHECK(read_openface(dir / "b.csv", o).curves.at(0, Channel::AU01) == doctest::Approx(2.0));
}

TEST_CASE("bad OpenFace files give one clear FileError with the line") {
  auto dir = test::scratch("openface_bad");
  auto err = [&](const std::string& name, const std::string& text, OpenFaceOptions o = {}) {
    write(dir / name, text);
    return error_of(dir / name, o);
  };
  const std::string ok = "1, 0.0, 0.98, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0\n";
  CHECK(err("empty.csv", "").find("empty file") != std::string::npos);
  CHECK(err("header.csv", kHead).find("no frames") != std::string::npos);
  CHECK(err("nocol.csv", "frame, timestamp, AU01_r\n1, 0, 1\n").find("line 1: missing column 'AU02_r'") !=
        std::string::npos);
  CHECK(err("nots.csv",
            "frame, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, pose_Rx, pose_Ry, "
            "pose_Rz\n1,0,0,0,0,0,0,0,0,0\n")
            .find("missing column 'timestamp'") != std::string::npos);
  CHECK(err("text.csv", std::string(kHead) + ok + "2, 0.1, 0.98, 1, 1, high, 0, 0, 0, 0, 0, 0, 0\n")
            .find("line 3, column AU02_r: 'high' is not a number") != std::string::npos);
  CHECK(err("ragged.csv", std::string(kHead) + ok + "2, 0.1, 0.98\n")
            .find("line 3: 3 cells, but the header has 13") != std::string::npos);
  CHECK(err("backwards.csv", std::string(kHead) + ok + "2, 0.0, 0.98, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0\n")
            .find("line 3: time 0 s does not increase") != std::string::npos);
  CHECK(err("allbad.csv", std::string(kHead) + "1, 0.0, 0.98, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0\n")
            .find("no frame was tracked successfully") != std::string::npos);
  CHECK(err("faces.csv",
            "face_id, timestamp, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, pose_Rx, pose_Ry, pose_Rz\n"
            "0, 0, 0,0,0,0,0,0,0,0,0\n1, 0, 0,0,0,0,0,0,0,0,0\n")
            .find("several faces") != std::string::npos);
  CHECK(error_of(dir / "none.csv").find("file not found") != std::string::npos);
}
