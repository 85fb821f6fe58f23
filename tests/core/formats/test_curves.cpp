// Curves CSV: round trip, layout other readers see, labels, sampling, and bad files.
#include <doctest/doctest.h>

#include <fstream>

#include "shared_data.hpp"
#include "upperface/base/error.hpp"
#include "upperface/formats/curves.hpp"

using namespace upperface;
namespace fs = std::filesystem;

namespace {
Curves ramp(long n, double fps) {
  Curves c;
  c.fps = fps;
  c.values.resize(n, kNumChannels);
  for (long k = 0; k < n; ++k)
    for (int ch = 0; ch < kNumChannels; ++ch) c.values(k, ch) = float(k) * 0.1f + float(ch) * 0.01f - 0.03f;
  return c;
}
void write(const fs::path& p, const std::string& s) { std::ofstream(p, std::ios::binary) << s; }
std::string error_of(const fs::path& p) {
  try {
    read_curves_csv(p);
  } catch (const FileError& e) {
    CHECK(e.path() == p);
    return e.what();
  }
  FAIL("no FileError for " << p);
  return {};
}
const char* kHeader = "frame,timestamp,AU01_r,AU02_r,AU04_r,AU05_r,AU06_r,AU07_r,pose_Rx,pose_Ry,pose_Rz";
}  // namespace

TEST_CASE("curves CSV round trip keeps values exactly, fps and labels") {
  auto dir = test::scratch("curves_rt");
  Curves c = ramp(50, 24.0);
  c.values(3, 4) = 1.0f / 3.0f;  // needs all nine significant digits
  c.synthetic = true;
  c.source = "synthetic:rules, v1 \"quoted\"";
  write_curves_csv(c, dir / "c.csv");
  Curves r = read_curves_csv(dir / "c.csv");
  CHECK(r.fps == 24.0);
  CHECK(r.synthetic);
  CHECK(r.source == c.source);
  REQUIRE(r.frames() == 50);
  CHECK((r.values.array() == c.values.array()).all());
  // No temporary file is left beside it.
  long n = 0;
  for (auto& e : fs::directory_iterator(dir)) n += e.is_regular_file();
  CHECK(n == 1);
}

TEST_CASE("curves CSV has OpenFace's columns, 1-based frames and timestamps k/fps") {
  Curves c = ramp(3, 30.0);
  std::string text = curves_csv_text(c);
  auto first_nl = text.find('\n');
  CHECK(text.substr(0, first_nl) == std::string(kHeader) + ",fps,synthetic,source");
  auto second_nl = text.find('\n', first_nl + 1);
  auto row1 = text.substr(first_nl + 1, second_nl - first_nl - 1);
  CHECK(row1.rfind("1,0,-0.03,", 0) == 0);
  CHECK(text.find("\n3,0.06666666666666667,") != std::string::npos);  // 2/30 written shortest
  CHECK(text.find(",30,0,\n") != std::string::npos);                  // fps, not synthetic, empty source
}

TEST_CASE("curves CSV without fps column infers the rate, extra columns and ', ' separators are fine") {
  auto dir = test::scratch("curves_infer");
  write(dir / "a.csv",
        std::string("frame, timestamp, AU01_r, AU02_r, AU04_r, AU05_r, AU06_r, AU07_r, pose_Rx, "
                    "pose_Ry, pose_Rz, extra\n") +
            "1, 0, 1,2,3,4,5,0, 0.1,0.2,0.3, x\n2, 0.04, 2,2,3,4,5,0, 0.1,0.2,0.3, y\n"
            "3, 0.08, 3,2,3,4,5,0, 0.1,0.2,0.3, z\n");
  Curves c = read_curves_csv(dir / "a.csv");
  CHECK(c.fps == doctest::Approx(25.0));
  CHECK(c.frames() == 3);
  CHECK(c.at(2, Channel::AU01) == 3.0f);
  CHECK(c.at(0, Channel::RZ) == doctest::Approx(0.3f));
  CHECK_FALSE(c.synthetic);
}

TEST_CASE("sampling interpolates linearly between frames and holds at the ends") {
  Curves c = ramp(10, 20.0);  // frame k at k/20 s, AU01 = 0.1 k - 0.03
  CHECK(sample(c, Channel::AU01, 0.0) == doctest::Approx(-0.03));
  CHECK(sample(c, Channel::AU01, 0.125) == doctest::Approx(0.25 - 0.03));  // frame 2.5
  CHECK(sample(c, Channel::RZ, 0.1) == doctest::Approx(0.2 + 0.08 - 0.03));
  CHECK(sample(c, Channel::AU01, -5.0) == doctest::Approx(-0.03));
  CHECK(sample(c, Channel::AU01, 100.0) == doctest::Approx(0.9 - 0.03));
  auto all = sample(c, 0.45);  // exactly frame 9 (the last)
  CHECK(all[size_t(index(Channel::AU02))] == doctest::Approx(0.9 - 0.02));
  Curves empty;
  CHECK_THROWS_AS(sample(empty, 0.0), Error);
}

TEST_CASE("bad curves files give one clear FileError with the line") {
  auto dir = test::scratch("curves_bad");
  write(dir / "empty.csv", "");
  CHECK(error_of(dir / "empty.csv").find("empty file") != std::string::npos);
  write(dir / "header_only.csv", std::string(kHeader) + "\n");
  CHECK(error_of(dir / "header_only.csv").find("no frames") != std::string::npos);
  write(dir / "missing_col.csv", "frame,timestamp,AU01_r\n1,0,1\n");
  CHECK(error_of(dir / "missing_col.csv").find("missing column 'AU02_r'") != std::string::npos);
  write(dir / "ragged.csv", std::string(kHeader) + ",fps\n1,0,0,0,0,0,0,0,0,0,0,24\n2,0.04,0,0,0\n");
  CHECK(error_of(dir / "ragged.csv").find("line 3: 5 cells, but the header has 12") != std::string::npos);
  write(dir / "nonnum.csv", std::string(kHeader) + ",fps\n1,0,0,0,abc,0,0,0,0,0,0,24\n");
  CHECK(error_of(dir / "nonnum.csv").find("line 2, column AU04_r: 'abc' is not a number") !=
        std::string::npos);
  write(dir / "nan.csv", std::string(kHeader) + ",fps\n1,0,0,0,nan,0,0,0,0,0,0,24\n");
  CHECK(error_of(dir / "nan.csv").find("not finite") != std::string::npos);
  write(dir / "gap.csv",
        std::string(kHeader) + ",fps\n1,0,0,0,0,0,0,0,0,0,0,24\n2,0.5,0,0,0,0,0,0,0,0,0,24\n");
  CHECK(error_of(dir / "gap.csv").find("line 3: timestamp 0.5 is not frame 1") != std::string::npos);
  write(dir / "fps0.csv", std::string(kHeader) + ",fps\n1,0,0,0,0,0,0,0,0,0,0,0\n");
  CHECK(error_of(dir / "fps0.csv").find("frame rate 0") != std::string::npos);
  write(dir / "quote.csv", std::string(kHeader) + ",source\n1,0,0,0,0,0,0,0,0,0,0,\"open\n");
  CHECK(error_of(dir / "quote.csv").find("unterminated quoted cell") != std::string::npos);
  CHECK(error_of(dir / "absent.csv").find("file not found") != std::string::npos);
  CHECK(error_of(dir).find("is a folder") != std::string::npos);
}

TEST_CASE("saving into a missing folder or non-finite values fails cleanly") {
  auto dir = test::scratch("curves_save_bad");
  Curves c = ramp(2, 24.0);
  CHECK_THROWS_AS(write_curves_csv(c, dir / "no" / "such" / "x.csv"), FileError);
  c.values(1, 2) = std::nanf("");
  CHECK_THROWS_WITH_AS(write_curves_csv(c, dir / "x.csv"), doctest::Contains("frame 1 AU04"), FileError);
  CHECK_FALSE(fs::exists(dir / "x.csv"));
  CHECK_THROWS_WITH_AS(write_curves_csv(Curves{}, dir / "y.csv"), doctest::Contains("without frames"),
                       FileError);
}
