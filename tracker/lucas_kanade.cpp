// Pyramidal Lucas-Kanade over frames whose pyramids and gradients were built once (`lucas_kanade.frame_pyramid`),
// so that the many pairs a frame is measured in do not each rebuild both frames' pyramids, as every call of
// OpenCV's calcOpticalFlowPyrLK does. The iteration is OpenCV's (lkpyramid.cpp): per level the template window and
// its gradients sampled bilinearly once, a Gauss-Newton step per iteration from the target's bilinear samples, the
// same minimum-eigenvalue test, stop rules and mean absolute error; OpenCV's call is the reference this is tested
// against (tests/tracker/test_lucas_kanade.py). Each level carries OpenCV's border (grey levels reflected, gradients
// zero); the kernel differs in arithmetic (float instead of fixed point) and, for a brightness-changed frame, in
// where the gradient is lost to saturation (per pixel here, after the Scharr filter in OpenCV).
// Beyond OpenCV: a point's template window may be warped (`warp`: a 2x2 map per point from offsets in the searched
// frame to offsets in the template frame, the patch's predicted change of scale and turn), sampled bilinearly at the
// warped offsets with its gradients taken over those samples; the identity is the translated window, exactly.
//
// A frame: float32 [3, total], rows image, d/dx, d/dy (grey levels a pixel), the levels one after another, level l
// of size h_l x w_l with h_0 x w_0 the frame's and h_{l+1} = (h_l + 1) / 2 (cv::pyrDown).
// A pair p: template frame sources[p], searched frame targets[p]; the template (or with `of_target` the searched
// frame) compared at gain[p] * I + offset[p], saturated to [0, 255] (each pair's brightness change,
// `tracker.brightness`, as OpenCV would see it in the 8-bit frame changed by it).
// points [P, M, 2] float32 window centres in the template frame; start [P, M, 2] their starts in the searched frame
// (NaN: not tracked); warp empty or [P, M, 2, 2] float32. Out: end [P, M, 2] (NaN where not tracked), ok [P, M]
// bool, error [P, M] float32 (the mean absolute difference over the window at the end, grey levels; inf where not
// ok).
#include <torch/extension.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <thread>
#include <vector>

namespace {

struct Level {
  const float* image;  // at the level's pixel (0, 0), rows `step` apart, `pad` pixels of border on every side
  const float* dx;
  const float* dy;
  int w, h, step;
};

std::vector<Level> levels_of(const torch::Tensor& frame, int64_t height, int64_t width, int64_t levels, int64_t pad) {
  TORCH_CHECK(frame.dtype() == torch::kFloat32 && frame.is_contiguous() && frame.dim() == 2 && frame.size(0) == 3,
              "lucas_kanade: a frame is a contiguous float32 [3, total] tensor");
  const int64_t total = frame.size(1);
  const float* base = frame.data_ptr<float>();
  std::vector<Level> out;
  int64_t offset = 0, w = width, h = height;
  for (int64_t l = 0; l <= levels; ++l) {
    const int64_t step = w + 2 * pad, size = step * (h + 2 * pad), origin = offset + pad * step + pad;
    TORCH_CHECK(offset + size <= total, "lucas_kanade: the frame holds fewer pyramid levels than asked for");
    out.push_back({base + origin, base + total + origin, base + 2 * total + origin, int(w), int(h), int(step)});
    offset += size;
    w = (w + 1) / 2;
    h = (h + 1) / 2;
  }
  return out;
}

// A window: win rows of `stride` samples (win rounded up to 8, so that each row is whole vectors); the columns past
// win are padding, whose template gradients are zero.
struct Window {
  int win, stride;
};
constexpr int kMaxStride = 64;

// Samples the window of a level whose top-left corner is at (x, y) into out (win x stride, row major). The caller
// has checked that the corner lies within the level grown by the window on every side, which its border covers.
__attribute__((always_inline)) inline void window_at(const float* img, int step, float x, float y, Window q,
                                                     float* out) {
  const int ix = int(std::floor(x)), iy = int(std::floor(y));
  const float a = x - ix, b = y - iy;
  const float w00 = (1 - a) * (1 - b), w01 = a * (1 - b), w10 = (1 - a) * b, w11 = a * b;
  for (int r = 0; r < q.win; ++r) {
    const float* r0 = img + (iy + r) * step + ix;
    const float* r1 = r0 + step;
    float* o = out + r * q.stride;
#pragma omp simd
    for (int c = 0; c < q.stride; ++c) o[c] = w00 * r0[c] + w01 * r0[c + 1] + w10 * r1[c] + w11 * r1[c + 1];
  }
}

// Samples the template window of a level centred at (x, y) under the warp A (2x2, row major: the template frame's
// offset for each offset in the searched frame) into out, and its gradients along the searched frame's offsets
// (Scharr, as the pyramid's, over the warped samples; zero where a sample lies outside the level's image, as the
// pyramid's border has none, so that its reflected grey levels do not pull the match) into out_dx, out_dy
// (win x stride, row major; the padding columns zero); grid: room for (win + 2)^2 samples. False where the warped
// window leaves the level's border.
__attribute__((always_inline)) inline bool warped_window_at(const Level& L, float x, float y, const float* A, Window q, float* out, float* out_dx,
                             float* out_dy, float* grid) {
  const int win = q.win, g = win + 2, step = L.step;
  const float reach = (win - 1) * 0.5f + 1.0f;
  const float a0 = A[0], a1 = A[1], a2 = A[2], a3 = A[3];
  const float ex = reach * (std::abs(a0) + std::abs(a1)), ey = reach * (std::abs(a2) + std::abs(a3));
  const int pad = (step - L.w) / 2;
  if (!(x - ex >= 1 - pad && x + ex <= L.w + pad - 2 && y - ey >= 1 - pad && y + ey <= L.h + pad - 2)) return false;
  const float* img = L.image;
  for (int r = 0; r < g; ++r) {
    const float oy = r - reach, rx = x + a1 * oy - a0 * reach, ry = y + a3 * oy - a2 * reach;
    float* o = grid + r * g;
#pragma omp simd
    for (int c = 0; c < g; ++c) {
      const float sx = rx + a0 * c, sy = ry + a2 * c;
      const float fx = std::floor(sx), fy = std::floor(sy);
      const float a = sx - fx, b = sy - fy;
      const int at = int(fy) * step + int(fx);
      o[c] = (1 - b) * ((1 - a) * img[at] + a * img[at + 1]) + b * ((1 - a) * img[at + step] + a * img[at + step + 1]);
    }
  }
  const float half = reach - 1.0f, right = float(L.w - 1), bottom = float(L.h - 1);
  for (int r = 0; r < win; ++r) {
    const float* m = grid + (r + 1) * g + 1;
    float* o = out + r * q.stride;
    float* odx = out_dx + r * q.stride;
    float* ody = out_dy + r * q.stride;
    const float oy = r - half, rx = x + a1 * oy - a0 * half, ry = y + a3 * oy - a2 * half;
#pragma omp simd
    for (int c = 0; c < win; ++c) {
      const float* k = m + c;
      const float sx = rx + a0 * c, sy = ry + a2 * c;
      const float inside = sx >= 0.0f && sx <= right && sy >= 0.0f && sy <= bottom ? 1.0f : 0.0f;
      o[c] = k[0];
      odx[c] = inside * (3.0f * (k[1 - g] - k[-1 - g] + k[1 + g] - k[-1 + g]) + 10.0f * (k[1] - k[-1])) *
               (1.0f / 32.0f);
      ody[c] = inside * (3.0f * (k[g - 1] - k[-g - 1] + k[g + 1] - k[-g + 1]) + 10.0f * (k[g] - k[-g])) *
               (1.0f / 32.0f);
    }
    for (int c = win; c < q.stride; ++c) o[c] = odx[c] = ody[c] = 0.0f;
  }
  return true;
}

// The sums of (J - T) * Tx and (J - T) * Ty over the window of a level (J, bilinear) whose top-left corner is at
// (x, y), against the template window T and its gradients (checked as for `window_at`); per column across the rows
// first (whole vectors), then across the columns.
template <bool kAdjusted>
__attribute__((always_inline)) inline void mismatch(const float* img, int step, float x, float y, Window q,
                                                    const float* T, const float* Tx, const float* Ty, float gain,
                                                    float offset, double& b1, double& b2) {
  const int ix = int(std::floor(x)), iy = int(std::floor(y));
  const float a = x - ix, b = y - iy;
  const float w00 = (1 - a) * (1 - b), w01 = a * (1 - b), w10 = (1 - a) * b, w11 = a * b;
  float s1[kMaxStride] = {}, s2[kMaxStride] = {};
  for (int r = 0; r < q.win; ++r) {
    const float* r0 = img + (iy + r) * step + ix;
    const float* r1 = r0 + step;
    const int o = r * q.stride;
#pragma omp simd
    for (int c = 0; c < q.stride; ++c) {
      float j = w00 * r0[c] + w01 * r0[c + 1] + w10 * r1[c] + w11 * r1[c + 1];
      if (kAdjusted) j = std::min(std::max(gain * j + offset, 0.0f), 255.0f);
      const float diff = j - T[o + c];
      s1[c] += diff * Tx[o + c];
      s2[c] += diff * Ty[o + c];
    }
  }
  float t1 = 0, t2 = 0;
  for (int c = 0; c < q.stride; ++c) {
    t1 += s1[c];
    t2 += s2[c];
  }
  b1 = t1;
  b2 = t2;
}

// A brightness change gain * grey + offset, saturated to [0, 255].
struct Brightness {
  float gain, offset;
};

// Whether a window whose top-left corner is the integer (ix, iy) lies outside a level grown by the window on every
// side (OpenCV's test: such a point is not tracked at that level).
inline bool outside(int ix, int iy, int win, const Level& L) {
  return ix < -win || ix >= L.w || iy < -win || iy >= L.h;
}

// Whether a warp (2x2, row major) is exactly the identity: the window is then sampled translated, as without one.
inline bool identity(const float* A) { return A[0] == 1.0f && A[1] == 0.0f && A[2] == 0.0f && A[3] == 1.0f; }

struct Track {
  float x, y;
  bool ok;
  float error;
};

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12
// Clones chosen by the processor's instruction sets (x86-64-v3: AVX2, FMA; GCC 12 and later); "arch=haswell" is
// chosen by the processor's model, so an AMD processor ran the plain build.
#define NERFVO_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#elif defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define NERFVO_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define NERFVO_CLONES
#endif

// One point: OpenCV's LKTrackerInvoker for one channel, in float, its template window warped by A (2x2, row
// major; nullptr: translated, as OpenCV's; buf: 5 windows' room and (win + 2)^2 floats).
NERFVO_CLONES Track track_point(const std::vector<Level>& I, const std::vector<Level>& J, float px, float py,
                                float sx, float sy, int levels, Window q, int iterations, float epsilon2,
                                Brightness bt, Brightness bs, float min_eigen, const float* A, float* buf) {
  const int win = q.win;
  const float half = (win - 1) * 0.5f;
  const int n = win * q.stride;
  float* Iw = buf;
  float* Ix = Iw + n;
  float* Iy = Ix + n;
  float* Jw = Iy + n;
  float* T0 = Jw + n;      // with a warp: the level-0 template window, before any brightness change
  float* grid = T0 + n;    // with a warp: (win + 2)^2 samples
  bool ok = true;
  float nx = 0, ny = 0;  // the end's window corner at the current level
  for (int level = levels; level >= 0; --level) {
    const float scale = 1.0f / float(1 << level);
    const Level &Li = I[level], &Lj = J[level];
    const float cx = px * scale - half, cy = py * scale - half;
    if (level == levels) {
      nx = sx * scale - half;
      ny = sy * scale - half;
    } else {
      nx = (nx + half) * 2.0f - half;
      ny = (ny + half) * 2.0f - half;
    }
    if (outside(int(std::floor(cx)), int(std::floor(cy)), win, Li)) {
      if (level == 0) ok = false;
      continue;
    }
    if (A == nullptr) {
      window_at(Li.image, Li.step, cx, cy, q, Iw);
      window_at(Li.dx, Li.step, cx, cy, q, Ix);
      window_at(Li.dy, Li.step, cx, cy, q, Iy);
    } else if (!warped_window_at(Li, px * scale, py * scale, A, q, Iw, Ix, Iy, grid)) {
      if (level == 0) ok = false;
      continue;
    } else if (level == 0) {
      std::copy(Iw, Iw + n, T0);
    }
    float a11 = 0, a12 = 0, a22 = 0;
    for (int r = 0; r < win; ++r) {
      const int o = r * q.stride;
      for (int c = win; c < q.stride; ++c) Iw[o + c] = Ix[o + c] = Iy[o + c] = 0.0f;  // the padding columns
#pragma omp simd reduction(+ : a11, a12, a22)
      for (int c = 0; c < q.stride; ++c) {  // saturated as an 8-bit image is, where the gradient is lost too
        const float v = bt.gain * Iw[o + c] + bt.offset, inside = v >= 0.0f && v <= 255.0f ? bt.gain : 0.0f;
        Iw[o + c] = std::min(std::max(v, 0.0f), 255.0f);
        Ix[o + c] *= inside;
        Iy[o + c] *= inside;
        a11 += Ix[o + c] * Ix[o + c];
        a12 += Ix[o + c] * Iy[o + c];
        a22 += Iy[o + c] * Iy[o + c];
      }
    }
    const double A11 = a11, A12 = a12, A22 = a22;
    // OpenCV's test in its fixed-point units: derivatives 32 times the grey-level ones, sums scaled by 2^-20.
    const double s11 = A11 / 1024.0, s12 = A12 / 1024.0, s22 = A22 / 1024.0;
    const double det = s11 * s22 - s12 * s12;
    const double eigen =
        (s22 + s11 - std::sqrt((s11 - s22) * (s11 - s22) + 4.0 * s12 * s12)) / (2.0 * win * win);
    if (eigen < min_eigen || det < std::numeric_limits<float>::epsilon()) {
      if (level == 0) ok = false;
      continue;
    }
    const double inv = 1.0 / (A11 * A22 - A12 * A12);
    float pdx = 0, pdy = 0;
    for (int it = 0; it < iterations; ++it) {
      if (outside(int(std::floor(nx)), int(std::floor(ny)), win, Lj)) {
        if (level == 0) ok = false;
        break;
      }
      double b1, b2;
      if (bs.gain == 1.0f && bs.offset == 0.0f)
        mismatch<false>(Lj.image, Lj.step, nx, ny, q, Iw, Ix, Iy, 1.0f, 0.0f, b1, b2);
      else
        mismatch<true>(Lj.image, Lj.step, nx, ny, q, Iw, Ix, Iy, bs.gain, bs.offset, b1, b2);
      const float ddx = float((A12 * b2 - A22 * b1) * inv), ddy = float((A12 * b1 - A11 * b2) * inv);
      nx += ddx;
      ny += ddy;
      if (ddx * ddx + ddy * ddy <= epsilon2) break;
      if (it > 0 && std::abs(ddx + pdx) < 0.01f && std::abs(ddy + pdy) < 0.01f) {  // oscillating: halfway back
        nx -= ddx * 0.5f;
        ny -= ddy * 0.5f;
        break;
      }
      pdx = ddx;
      pdy = ddy;
    }
    if (!ok) break;
  }
  Track t{nx + half, ny + half, ok, std::numeric_limits<float>::infinity()};
  if (ok) {
    const Level &Li = I[0], &Lj = J[0];
    if (outside(int(std::floor(nx)), int(std::floor(ny)), win, Lj)) {
      t.ok = false;
    } else {
      if (A == nullptr)
        window_at(Li.image, Li.step, px - half, py - half, q, Iw);
      else
        std::copy(T0, T0 + n, Iw);
      window_at(Lj.image, Lj.step, nx, ny, q, Jw);
      float total = 0;
      for (int r = 0; r < win; ++r) {
        const int o = r * q.stride;
#pragma omp simd reduction(+ : total)
        for (int c = 0; c < win; ++c)
          total += std::abs(std::min(std::max(bs.gain * Jw[o + c] + bs.offset, 0.0f), 255.0f) -
                            std::min(std::max(bt.gain * Iw[o + c] + bt.offset, 0.0f), 255.0f));
      }
      t.error = total / float(win * win);
    }
  }
  return t;
}

std::vector<torch::Tensor> track_pairs(std::vector<torch::Tensor> sources, std::vector<torch::Tensor> targets,
                                       int64_t height, int64_t width, int64_t pad, torch::Tensor points, torch::Tensor start,
                                       torch::Tensor gain, torch::Tensor offset, torch::Tensor warp,
                                       bool of_target, int64_t levels,
                                       int64_t window,
                                       int64_t iterations, double epsilon, double min_eigen,
                                       int64_t threads) {
  TORCH_CHECK(points.dtype() == torch::kFloat32 && start.dtype() == torch::kFloat32, "track_pairs: float32 points");
  TORCH_CHECK(points.dim() == 3 && points.size(2) == 2 && start.sizes() == points.sizes(), "track_pairs: [P, M, 2]");
  const int64_t P = points.size(0), M = points.size(1);
  TORCH_CHECK(int64_t(sources.size()) == P && int64_t(targets.size()) == P, "track_pairs: one frame pair per row");
  TORCH_CHECK(gain.numel() == P && offset.numel() == P, "track_pairs: one gain and offset per pair");
  const bool warped = warp.numel() > 0;
  TORCH_CHECK(!warped || (warp.dtype() == torch::kFloat32 && warp.numel() == P * M * 4),
              "track_pairs: warp is empty or float32 [P, M, 2, 2]");
  points = points.contiguous();
  start = start.contiguous();
  warp = warp.contiguous();
  const float* wp = warped ? warp.data_ptr<float>() : nullptr;
  auto g = gain.to(torch::kFloat32).contiguous(), o = offset.to(torch::kFloat32).contiguous();
  auto end = torch::full({P, M, 2}, std::numeric_limits<float>::quiet_NaN(), torch::kFloat32);
  auto ok = torch::zeros({P, M}, torch::kBool);
  auto error = torch::full({P, M}, std::numeric_limits<float>::infinity(), torch::kFloat32);
  const float* pt = points.data_ptr<float>();
  const float* st = start.data_ptr<float>();
  float* e = end.data_ptr<float>();
  bool* k = ok.data_ptr<bool>();
  float* er = error.data_ptr<float>();
  const Window q{int(window), int((window + 7) / 8 * 8)};
  TORCH_CHECK(q.win >= 3 && q.stride <= kMaxStride, "track_pairs: the window's side must be 3 to 64 pixels");
  TORCH_CHECK(pad >= q.stride + 1,
              "track_pairs: the pyramids' border must be at least the window rounded up to 8, plus 1");
  std::vector<std::vector<Level>> I(P), J(P);
  for (int64_t p = 0; p < P; ++p) {
    I[p] = levels_of(sources[p], height, width, levels, pad);
    J[p] = levels_of(targets[p], height, width, levels, pad);
  }
  const Brightness same{1.0f, 0.0f};
  const float* gp = g.data_ptr<float>();
  const float* op = o.data_ptr<float>();
  // the points in chunks of 16, taken in turn by `threads` threads (this one and threads - 1 started for the call:
  // no worker is left spinning between calls, beside the dense stage's process on a 2-core machine)
  const int64_t total = P * M, chunk = 16;
  std::atomic<int64_t> next{0};
  auto work = [&]() {
    std::vector<float> buf(5 * q.win * q.stride + (q.win + 2) * (q.win + 2));
    for (int64_t begin; (begin = next.fetch_add(chunk)) < total;) {
      for (int64_t i = begin; i < std::min(begin + chunk, total); ++i) {
        const int64_t p = i / M;
        const float sx = st[2 * i], sy = st[2 * i + 1];
        if (!std::isfinite(sx) || !std::isfinite(sy) || !std::isfinite(pt[2 * i]) || !std::isfinite(pt[2 * i + 1]))
          continue;
        const Track t = track_point(I[p], J[p], pt[2 * i], pt[2 * i + 1], sx, sy, int(levels), q, int(iterations),
                                    float(epsilon * epsilon), of_target ? same : Brightness{gp[p], op[p]},
                                    of_target ? Brightness{gp[p], op[p]} : same, float(min_eigen),
                                    warped && !identity(wp + 4 * i) ? wp + 4 * i : nullptr, buf.data());
        e[2 * i] = t.x;
        e[2 * i + 1] = t.y;
        k[i] = t.ok;
        er[i] = t.error;
      }
    }
  };
  const int64_t helpers = std::min<int64_t>(std::max<int64_t>(threads, 1), (total + chunk - 1) / chunk) - 1;
  std::vector<std::thread> started;
  for (int64_t h = 0; h < helpers; ++h) started.emplace_back(work);
  work();
  for (auto& thread : started) thread.join();
  return {end, ok, error};
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("track_pairs", &track_pairs, "Pyramidal Lucas-Kanade of P pairs of prebuilt frame pyramids (CPU, float32)");
}
