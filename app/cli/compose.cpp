// Frame composition for exports: offscreen rendering, read-back, mouth blur and labels.
#include "compose.hpp"

#include <cmath>
#include <filesystem>
#include <opencv2/imgproc.hpp>

#include "upperface/base/error.hpp"

namespace upperface::cli {

namespace {
// Mouth blur kernels of at least this many taps run at half resolution (FramePost::blur_mouth).
constexpr int kHalfResBlurTaps = 21;
}  // namespace

Layout parse_layout(const std::string& s) {
  if (s == "single") return Layout::single;
  if (s == "pred-vs-gt") return Layout::pred_vs_gt;
  if (s == "video-pred-gt") return Layout::video_pred_gt;
  throw UsageError("--layout must be single, pred-vs-gt or video-pred-gt, got '" + s + "'");
}

int layout_panels(Layout l) { return l == Layout::single ? 1 : l == Layout::pred_vs_gt ? 2 : 3; }
int first_head_panel(Layout l) { return l == Layout::video_pred_gt ? 1 : 0; }

MouthMode parse_mouth(const std::string& s) {
  if (s == "blur") return MouthMode::blur;
  if (s == "still") return MouthMode::still;
  throw UsageError("--mouth must be blur or still, got '" + s + "'");
}

int default_msaa(int width, int height) { return long(width) * height <= 640L * 480L ? 4 : 0; }

render::Head load_head_or_default(const std::string& path) {
  if (!path.empty()) return render::load_head(path);
  const std::filesystem::path def = std::filesystem::path(UPPERFACE_ASSETS_DIR) / "head.glb";
  if (!std::filesystem::exists(def))
    throw FileError(
        def, "the default head is missing; build it with `upperface make-head -o " + def.string() + "`");
  return render::load_head(def);
}

render::AuMapping load_mapping_or_default(const std::string& path) {
  return path.empty() ? render::default_mapping() : render::load_mapping(path);
}

Compositor::Compositor(const render::Head& head, const render::AuMapping& mapping, ComposeOptions opt)
    : head_(head),
      opt_(std::move(opt)),
      renderer_(head),
      target_(opt_.width, opt_.height, opt_.msaa >= 0 ? opt_.msaa : default_msaa(opt_.width, opt_.height), 2),
      builder_(head, render::resolve_mapping(head, mapping), opt_.frame),
      post_(opt_) {
  panel_w_ = opt_.width / layout_panels(opt_.layout);
  camera_ = render::default_camera(head, float(panel_w_) / float(opt_.height));
  states_.resize(size_t(panels()));
  frame_.create(opt_.height, opt_.width, CV_8UC4);
  renderer_.set_mouth_mask(opt_.mouth == MouthMode::blur);
  // Without samples, the background is painted on the read-back rows (FramePost::apply) rather than
  // shaded by llvmpipe; with them, resolved edges need it drawn behind the head.
  renderer_.set_cpu_background(target_.samples() == 0);
}

void Compositor::draw(const std::vector<const float*>& values, double t, int buffer) {
  if (int(values.size()) != panels())
    throw Error("the " + std::string(panels() == 1 ? "single" : "two-head") + " layout needs " +
                std::to_string(panels()) + " curve set(s), got " + std::to_string(values.size()));
  target_.bind(buffer);
  for (int p = 0; p < panels(); ++p) {
    states_[size_t(p)] = builder_.from_values(values[size_t(p)], t, camera_);
    renderer_.draw(states_[size_t(p)], (p + first_head_panel(opt_.layout)) * panel_w_, 0, panel_w_,
                   opt_.height);
  }
}

FrameMarks Compositor::marks() const {
  FrameMarks m;
  m.fill_background = renderer_.cpu_background();
  if (first_head_panel(opt_.layout) == 1) m.mouths.push_back(std::nullopt);  // the video panel
  for (int p = 0; p < panels(); ++p)
    m.mouths.push_back(opt_.mouth == MouthMode::blur
                           ? render::mouth_on_screen(head_, states_[size_t(p)], panel_w_, opt_.height)
                           : std::nullopt);
  return m;
}

void Compositor::draw_only(const std::vector<const float*>& values, double t) {
  draw(values, t);
  render::OffscreenTarget::finish();
}

FrameMarks Compositor::draw_frame(const std::vector<const float*>& values, double t, int buffer) {
  draw(values, t, buffer);
  target_.submit(buffer);
  return marks();
}

void Compositor::read_frame(int buffer, cv::Mat& rgba) {
  if (rgba.rows != opt_.height || rgba.cols != opt_.width || rgba.type() != CV_8UC4 || !rgba.isContinuous())
    throw Error("read_frame: the frame buffer is not " + std::to_string(opt_.width) + "x" +
                std::to_string(opt_.height) + " RGBA");
  target_.read_rgba(rgba.data, buffer);
}

const cv::Mat& Compositor::compose(const std::vector<const float*>& values, double t) {
  draw(values, t);
  target_.read_rgba(frame_.data);
  post_.apply(frame_, marks());
  return frame_;
}

FramePost::FramePost(ComposeOptions opt) : opt_(std::move(opt)) {
  panel_w_ = opt_.width / layout_panels(opt_.layout);
  make_labels();
}

// Heads without lip motion: blur the mouth so that viewers do not read a frozen mouth. Only
// pixels inside the mouth ellipse change, and only colours from inside it are averaged
// (normalised convolution: blur(image * support) / blur(support)), so the skin under the nose
// keeps its sharpness and no nose shading or background is smeared into the lips. The support is
// the ellipse times the renderer's mouth mask (alpha): the fragments visible there that belong to
// the mouth region in the head's own frame, so neither the background behind a turned cheek nor a
// nose tip that a lowered head projects over the mouth is blurred. The blend weight is an ellipse
// shrunk by the feather width and then blurred, so it fades to 0 at the ellipse's edge.
void FramePost::blur_mouth(cv::Mat& rgba, int x0, const render::ScreenEllipse& e) {
  // Semi-axes: a little wider than the mouth (its corners) and tall enough that the whole lips
  // are inside the fully blurred core, yet below the nose base (about 0.7 of the mouth's
  // half-width above the lips' centre on the bundled head).
  const float ax = render::kMouthBlurWidth * e.ax, ay = render::kMouthBlurHeight * e.ay;
  const float deg = e.angle_rad * 180.0f / float(M_PI);
  const cv::RotatedRect box(cv::Point2f(float(x0) + e.cx, e.cy), cv::Size2f(2 * ax, 2 * ay), deg);
  cv::Rect roi = box.boundingRect();
  roi.x -= 1, roi.y -= 1, roi.width += 2, roi.height += 2;
  roi &= cv::Rect(x0, 0, panel_w_, opt_.height);
  if (roi.width <= 4 || roi.height <= 4) return;
  const cv::Point lc(int(std::lround(float(x0) + e.cx)) - roi.x, int(std::lround(e.cy)) - roi.y);
  const int k = (std::max(3, int(ay * 1.6f))) | 1;  // blur kernel: wider than the lips are tall
  const int feather = std::max(1, int(ay * 0.3f));
  cv::Mat sub = rgba(roi);
  ellipse_.create(roi.size(), CV_8U);
  ellipse_.setTo(0);
  cv::ellipse(ellipse_, lc, cv::Size(int(ax), int(ay)), deg, 0, 360, cv::Scalar(1), -1, cv::LINE_8);
  // [roi][4] premultiplied (r s, g s, b s, s), s = support: one blur gives both the numerator
  // and the denominator of the normalised convolution.
  premult_.create(roi.size(), CV_32FC4);
  for (int y = 0; y < roi.height; ++y) {
    const auto* px = sub.ptr<cv::Vec4b>(y);
    const uchar* in = ellipse_.ptr<uchar>(y);
    auto* pm = premult_.ptr<cv::Vec4f>(y);
    for (int x = 0; x < roi.width; ++x) {
      const float sup = in[x] ? float(px[x][3]) * (1.0f / 255.0f) : 0.0f;
      pm[x] = cv::Vec4f(float(px[x][0]) * sup, float(px[x][1]) * sup, float(px[x][2]) * sup, sup);
    }
  }
  // A wide kernel (the mouth at 720p and above) runs at half resolution, with half the sigma, and is
  // brought back bilinearly: what it averages is smooth at that scale, and it costs an eighth.
  const double sigma = 0.3 * ((k - 1) * 0.5 - 1) + 0.8;  // OpenCV's sigma for a k-tap kernel
  if (k >= kHalfResBlurTaps && roi.width >= 8 && roi.height >= 8) {
    cv::resize(premult_, half_, cv::Size((roi.width + 1) / 2, (roi.height + 1) / 2), 0, 0, cv::INTER_AREA);
    const int kh = (k / 2) | 1;
    cv::GaussianBlur(half_, half_, cv::Size(kh, kh), sigma / 2, sigma / 2, cv::BORDER_CONSTANT);
    cv::resize(half_, blurred_, roi.size(), 0, 0, cv::INTER_LINEAR);
  } else {
    cv::GaussianBlur(premult_, blurred_, cv::Size(k, k), sigma, sigma, cv::BORDER_CONSTANT);
  }
  mask_.create(roi.size(), CV_32F);
  mask_.setTo(0);
  const cv::Size inner(std::max(1, int(ax) - feather), std::max(1, int(ay) - feather));
  cv::ellipse(mask_, lc, inner, deg, 0, 360, cv::Scalar(1), -1, cv::LINE_AA);
  const int fk = (2 * feather) | 1;
  cv::GaussianBlur(mask_, mask_, cv::Size(fk, fk), 0, 0, cv::BORDER_CONSTANT);
  for (int y = 0; y < roi.height; ++y) {
    auto* d = sub.ptr<cv::Vec4b>(y);
    const auto* b = blurred_.ptr<cv::Vec4f>(y);
    const auto* s = premult_.ptr<cv::Vec4f>(y);
    const float* m = mask_.ptr<float>(y);
    for (int x = 0; x < roi.width; ++x) {
      const float a = m[x] * s[x][3];  // never outside the ellipse or the mouth mask
      if (a <= 0.0f || b[x][3] <= 1e-4f) continue;
      for (int ch = 0; ch < 3; ++ch) {
        const float v = b[x][ch] / b[x][3];
        d[x][ch] = cv::saturate_cast<uchar>(float(d[x][ch]) + a * (v - float(d[x][ch])));
      }
    }
  }
}

// The labels are the same on every frame: each is drawn once, as putText draws it (a black outline,
// then the light text, both anti-aliased), into two coverage masks, and stamped from them.
void FramePost::make_labels() {
  const int panels = layout_panels(opt_.layout);
  const double scale = std::max(0.45, opt_.height / 720.0);
  const cv::Rect frame(0, 0, opt_.width, opt_.height);
  auto add = [&](const std::string& s, int x, int y, double sc) {
    const int thick = std::max(1, int(std::lround(2 * sc)));
    int base = 0;
    const cv::Size sz = cv::getTextSize(s, cv::FONT_HERSHEY_SIMPLEX, sc, thick + 2, &base);
    const int pad = thick + 4;
    Label l;
    l.rect = cv::Rect(x - pad, y - sz.height - pad, sz.width + 2 * pad, sz.height + base + 2 * pad) & frame;
    if (l.rect.empty()) return;
    l.outline = cv::Mat::zeros(l.rect.size(), CV_8U);
    l.fill = cv::Mat::zeros(l.rect.size(), CV_8U);
    const cv::Point o(x - l.rect.x, y - l.rect.y);
    cv::putText(l.outline, s, o, cv::FONT_HERSHEY_SIMPLEX, sc, cv::Scalar(255), thick + 2, cv::LINE_AA);
    cv::putText(l.fill, s, o, cv::FONT_HERSHEY_SIMPLEX, sc, cv::Scalar(255), thick, cv::LINE_AA);
    labels_.push_back(std::move(l));
  };
  for (int p = 0; p < panels; ++p) {
    const int x = p * panel_w_ + int(14 * scale);
    if (size_t(p) < opt_.labels.size() && !opt_.labels[size_t(p)].empty())
      add(opt_.labels[size_t(p)], x, int(34 * scale), 0.9 * scale);
    if (opt_.frame.idle_blinks && p >= first_head_panel(opt_.layout))
      add("idle blinks: not predicted", x, opt_.height - int(14 * scale), 0.55 * scale);
  }
}

void FramePost::stamp(cv::Mat& rgba, const Label& l) {
  static constexpr float kOutline[4] = {0, 0, 0, 255}, kFill[4] = {240, 240, 240, 255};
  for (int y = 0; y < l.rect.height; ++y) {
    auto* d = rgba.ptr<cv::Vec4b>(l.rect.y + y) + l.rect.x;
    const uchar* mo = l.outline.ptr<uchar>(y);
    const uchar* mf = l.fill.ptr<uchar>(y);
    for (int x = 0; x < l.rect.width; ++x) {
      if (!mo[x] && !mf[x]) continue;
      const float ao = float(mo[x]) * (1.0f / 255.0f), af = float(mf[x]) * (1.0f / 255.0f);
      for (int c = 0; c < 4; ++c) {
        float v = float(d[x][c]);
        v += ao * (kOutline[c] - v);
        v += af * (kFill[c] - v);
        d[x][c] = cv::saturate_cast<uchar>(v);
      }
    }
  }
}

void FramePost::apply(cv::Mat& rgba, const FrameMarks& marks) {
  const int panels = layout_panels(opt_.layout);
  // First the background (the head panels' cleared pixels; alpha 0 with the mouth mask, so the
  // blur's support is what it was with the background drawn), then the blur and the labels over it.
  if (marks.fill_background)
    for (int p = first_head_panel(opt_.layout); p < panels; ++p)
      render::fill_background(rgba.data, int(rgba.step[0] / 4), p * panel_w_, panel_w_, rgba.rows,
                              opt_.mouth == MouthMode::blur);
  for (int p = 0; p < panels; ++p) {
    const int x0 = p * panel_w_;
    if (opt_.mouth == MouthMode::blur && size_t(p) < marks.mouths.size() && marks.mouths[size_t(p)])
      blur_mouth(rgba, x0, *marks.mouths[size_t(p)]);
  }
  for (const Label& l : labels_) stamp(rgba, l);
  for (int p = 1; p < panels; ++p)
    cv::line(rgba, {p * panel_w_, 0}, {p * panel_w_, opt_.height}, cv::Scalar(20, 20, 20, 255), 2);
}

}  // namespace upperface::cli
