// The export's RGBA -> YUV 4:2:0 conversion against OpenCV's: luma bit-exact with cv::cvtColor's
// I420, chroma from the 2x2 block averages as resize(INTER_AREA) + float YCrCb compute it.
#include <doctest/doctest.h>

#include <cstdlib>
#include <fstream>
#include <iterator>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "shared_data.hpp"

#include "upperface/base/error.hpp"
#include "upperface/render/video.hpp"

using namespace upperface;

namespace {

// The reference: OpenCV's I420 luma, then the chroma of the half-size (area-averaged) frame
// through float YCrCb, scaled to 16..240.
cv::Mat reference_yuv420p(const cv::Mat& rgba) {
  const int w = rgba.cols, h = rgba.rows;
  cv::Mat yuv, half, half_rgb, half_f, half_ycc;
  cv::cvtColor(rgba, yuv, cv::COLOR_RGBA2YUV_I420);
  cv::resize(rgba, half, cv::Size(w / 2, h / 2), 0, 0, cv::INTER_AREA);
  cv::cvtColor(half, half_rgb, cv::COLOR_RGBA2RGB);
  half_rgb.convertTo(half_f, CV_32FC3, 1.0 / 255.0);
  cv::cvtColor(half_f, half_f, cv::COLOR_RGB2YCrCb);
  half_f.convertTo(half_ycc, CV_8UC3, 224.0, 16.0);
  const size_t plane = size_t(w / 2) * size_t(h / 2);
  cv::Mat u(h / 2, w / 2, CV_8U, yuv.data + size_t(w) * size_t(h));
  cv::Mat v(h / 2, w / 2, CV_8U, yuv.data + size_t(w) * size_t(h) + plane);
  const int from_to[] = {2, 0, 1, 1};  // Cb -> U, Cr -> V
  cv::Mat planes[] = {u, v};
  cv::mixChannels(&half_ycc, 1, planes, 2, from_to, 2);
  return yuv;
}

}  // namespace

TEST_CASE("rgba_to_yuv420p: luma bit-exact with OpenCV's I420, chroma within one step of the reference") {
  // Random colours (every channel value, sharp edges between neighbours) and a smooth gradient.
  for (int pattern = 0; pattern < 2; ++pattern) {
    CAPTURE(pattern);
    const int w = 322, h = 182;
    cv::Mat rgba(h, w, CV_8UC4);
    cv::RNG rng(7);
    if (pattern == 0) {
      rng.fill(rgba, cv::RNG::UNIFORM, 0, 256);
    } else {
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
          rgba.at<cv::Vec4b>(y, x) = cv::Vec4b(uchar(x * 255 / w), uchar(y * 255 / h), uchar((x + y) % 256), 255);
    }
    const cv::Mat ref = reference_yuv420p(rgba);
    std::vector<unsigned char> yuv(size_t(w) * size_t(h) * 3 / 2);
    render::rgba_to_yuv420p(rgba.data, w, h, yuv.data());
    const size_t luma = size_t(w) * size_t(h);
    long luma_diff = 0, chroma_diff = 0, chroma_max = 0;
    for (size_t i = 0; i < yuv.size(); ++i) {
      const int d = std::abs(int(yuv[i]) - int(ref.data[i]));
      if (i < luma) {
        luma_diff += d != 0;
      } else {
        chroma_diff += d != 0;
        chroma_max = std::max<long>(chroma_max, d);
      }
    }
    MESSAGE("luma values differing: " << luma_diff << ", chroma values differing: " << chroma_diff << " of "
                                      << luma / 2 << ", largest " << chroma_max);
    CHECK(luma_diff == 0);
    CHECK(chroma_max <= 1);                       // fixed point against float: near ties only
    CHECK(chroma_diff <= long(luma / 2) / 1000);  // and rarely
  }
  std::vector<unsigned char> out(64);
  const std::vector<unsigned char> in(7 * 4 * 4);
  CHECK_THROWS_AS(render::rgba_to_yuv420p(in.data(), 7, 4, out.data()), Error);
}

// Frames handed to ffmpeg's pipe by reference (VideoWriter::buffer / write_buffer, vmsplice): a
// buffer must not be reused while the pipe still holds any of it. 300 frames of noise, each
// different, through a ring of buffers that wraps about twice, encoded losslessly (CRF 0) and
// decoded back: every byte as written.
TEST_CASE("frames piped by reference reach ffmpeg intact, also after the buffer ring wraps") {
  const auto dir = test::scratch("video_splice");
  render::VideoOptions vo;
  vo.width = 96;
  vo.height = 64;
  vo.fps = 25;
  vo.crf = 0;
  vo.preset = "ultrafast";
  vo.input = render::FrameFormat::yuv420p;
  const int frames = 300;
  std::vector<std::vector<unsigned char>> sent;
  {
    render::VideoWriter w(dir / "noise.mp4", vo);
    cv::RNG rng(19);
    for (int k = 0; k < frames; ++k) {
      unsigned char* buf = w.buffer();
      cv::Mat m(1, int(w.frame_bytes()), CV_8U, buf);
      rng.fill(m, cv::RNG::UNIFORM, 16, 236);  // within limited range: lossless through x264
      sent.emplace_back(buf, buf + w.frame_bytes());
      w.write_buffer();
    }
    w.finish();
    CHECK(w.frames() == frames);
  }
  const auto raw = dir / "back.yuv";
  const std::string cmd = "ffmpeg -hide_banner -loglevel error -y -i '" + (dir / "noise.mp4").string() +
                          "' -f rawvideo -pix_fmt yuv420p '" + raw.string() + "'";
  REQUIRE(std::system(cmd.c_str()) == 0);
  std::ifstream f(raw, std::ios::binary);
  std::vector<unsigned char> back((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  REQUIRE(back.size() == sent.size() * sent[0].size());
  int bad = 0;
  for (size_t k = 0; k < sent.size(); ++k)
    bad += !std::equal(sent[k].begin(), sent[k].end(), back.begin() + long(k * sent[k].size()));
  CHECK(bad == 0);
}
