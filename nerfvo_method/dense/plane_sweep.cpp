// The plane sweep's cost volume in one pass per plane and source (`mvs.plane_sweep`): the source warped onto the
// reference by the plane's homography, its validity, the four window sums and the ZNCC, without the temporaries of
// the OpenCV and numpy calls that `mvs.cost_volume_reference` makes (two warps, four box filters and a dozen array
// operations per plane and source). That reference is what this is tested against (tests/nerfvo_method/test_plane_sweep.py):
// the same definitions, in exact bilinear arithmetic where OpenCV's warp quantises the sample positions to 1/32 px.
//
// reference [H, W] float32 grey; sources [S, H, W] float32 grey; homographies [P, S, 3, 3] float64, each mapping a
// reference pixel (x, y, 1) to homogeneous source pixel coordinates. A source pixel is sampled bilinearly, each of its
// four taps outside the source image read as -1 (OpenCV's constant border), and is valid where its nearest pixel lies
// in the image. Window sums run over window x window pixels, the reference image's border reflected
// (cv::BORDER_REFLECT). Per plane and pixel, over the sources whose samples are valid in the whole window:
// cost = mean(1 - ZNCC), 2 where no source is. Out: cost [P, H, W] float32. `winners` then picks each pixel's
// plane from that volume in one pass (`mvs.winners_reference`, numpy's argmin and masked minimum).
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <thread>
#include <vector>

namespace {

inline int reflect(int i, int n) {  // cv::BORDER_REFLECT (fedcba|abcdefgh|hgfedcb), for overshoots under n
  return i < 0 ? -i - 1 : (i >= n ? 2 * n - i - 1 : i);
}

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 12
#define NERFVO_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))  // (as in lucas_kanade.cpp)
#elif defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define NERFVO_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define NERFVO_CLONES
#endif

// Running sums of `window` values along a row of w pixels of C interleaved channels, the row's ends reflected.
template <int C>
NERFVO_CLONES void row_sums(const double* row, int w, int radius, double* out) {
  double sum[C] = {};
  for (int d = -radius; d <= radius; ++d)
    for (int c = 0; c < C; ++c) sum[c] += row[reflect(d, w) * C + c];
  for (int c = 0; c < C; ++c) out[c] = sum[c];
  for (int x = 1; x < w; ++x) {
    const double* add = row + (x + radius < w ? x + radius : reflect(x + radius, w)) * C;
    const double* remove = row + (x - radius - 1 >= 0 ? x - radius - 1 : reflect(x - radius - 1, w)) * C;
    for (int c = 0; c < C; ++c) {
      sum[c] += add[c] - remove[c];
      out[x * C + c] = sum[c];
    }
  }
}

// Window sums of h x w pixels of C interleaved channels (in[(y * w + x) * C + c]) into out (the same layout),
// through row sums (tmp, the same size): running sums along each row, then down each column.
template <int C>
NERFVO_CLONES void window_sums(const double* in, double* tmp, double* out, int h, int w, int radius) {
  for (int y = 0; y < h; ++y) row_sums<C>(in + int64_t(y) * w * C, w, radius, tmp + int64_t(y) * w * C);
  const int row_size = w * C;
  for (int x = 0; x < row_size; ++x) out[x] = 0.0;
  for (int d = -radius; d <= radius; ++d) {
    const double* row = tmp + int64_t(reflect(d, h)) * row_size;
    for (int x = 0; x < row_size; ++x) out[x] += row[x];
  }
  for (int y = 1; y < h; ++y) {
    const double* add = tmp + int64_t(reflect(y + radius, h)) * row_size;
    const double* remove = tmp + int64_t(reflect(y - radius - 1, h)) * row_size;
    const double* previous = out + int64_t(y - 1) * row_size;
    double* dst = out + int64_t(y) * row_size;
    for (int x = 0; x < row_size; ++x) dst[x] = previous[x] + add[x] - remove[x];
  }
}

inline float tap(const float* image, int w, int h, int x, int y) {
  return (x >= 0 && x < w && y >= 0 && y < h) ? image[y * w + x] : -1.0f;
}

constexpr int kChannels = 4;  // warped, warped^2, reference * warped, valid

// Row y of the source warped onto the reference by H (row major, 3 x 3): kChannels interleaved values a pixel.
// coords: 2 w floats of room. The pixel positions first (a loop that vectorises), then the samples.
NERFVO_CLONES void warp_row(const float* reference, const float* src, const double* H, int y, int h, int w,
                            float* coords, double* out) {
  const float X0 = float(H[1] * y + H[2]), Y0 = float(H[4] * y + H[5]), Z0 = float(H[7] * y + H[8]);
  const float hx = float(H[0]), hy = float(H[3]), hz = float(H[6]);
  float* us = coords;
  float* vs = coords + w;
  for (int x = 0; x < w; ++x) {
    const float Z = Z0 + hz * float(x);
    const float inv = Z != 0.0f ? 1.0f / Z : 0.0f;  // (OpenCV maps a pixel on the horizon to (0, 0))
    us[x] = (X0 + hx * float(x)) * inv;
    vs[x] = (Y0 + hy * float(x)) * inv;
  }
  const float* row = reference + int64_t(y) * w;
  for (int x = 0; x < w; ++x, out += kChannels) {
    const float u = us[x], v = vs[x];
    float value = -1.0f;
    bool inside = false;
    if (u > -1e6f && u < 1e6f && v > -1e6f && v < 1e6f) {  // (false for NaN)
      int x0 = int(u), y0 = int(v);  // floor, without the library call
      x0 -= float(x0) > u;
      y0 -= float(y0) > v;
      const float ax = u - float(x0), ay = v - float(y0);
      const int nu = x0 + (ax >= 0.5f), nv = y0 + (ay >= 0.5f);  // the nearest pixel
      inside = nu >= 0 && nu < w && nv >= 0 && nv < h;
      if (x0 >= 0 && x0 + 1 < w && y0 >= 0 && y0 + 1 < h) {
        const float* p = src + y0 * w + x0;
        value = (1 - ay) * ((1 - ax) * p[0] + ax * p[1]) + ay * ((1 - ax) * p[w] + ax * p[w + 1]);
      } else {
        value = (1 - ay) * ((1 - ax) * tap(src, w, h, x0, y0) + ax * tap(src, w, h, x0 + 1, y0)) +
                ay * ((1 - ax) * tap(src, w, h, x0, y0 + 1) + ax * tap(src, w, h, x0 + 1, y0 + 1));
      }
    }
    out[0] = value;
    out[1] = double(value) * value;
    out[2] = double(row[x]) * value;
    out[3] = inside ? 1.0 : 0.0;
  }
}

// 1 - ZNCC of one row added to total and 1 to count where every sample in the window is valid (branch-free, so
// that it vectorises); sums: the row's window sums, kChannels interleaved.
NERFVO_CLONES void add_zncc(const double* sums, const double* mu_r, const double* std_r, int w, double area,
                            double* total, double* count) {
  const double scale = 1.0 / area;
  for (int x = 0; x < w; ++x) {
    const double* s = sums + x * kChannels;
    const double mu_s = s[0] * scale;
    const double var_s = std::max(s[1] * scale - mu_s * mu_s, 0.0);
    const double cov = s[2] * scale - mu_r[x] * mu_s;
    const double zncc = cov / std::max(std_r[x] * std::sqrt(var_s), 1e-6);
    const double use = s[3] > area - 0.5 ? 1.0 : 0.0;
    total[x] += use * (1.0 - zncc);
    count[x] += use;
  }
}

NERFVO_CLONES void add_rows(double* acc, const double* row, double sign, int size) {
  for (int i = 0; i < size; ++i) acc[i] += sign * row[i];
}

struct Work {
  int row_size;
  std::vector<double> row, ring, acc, total, count;
  std::vector<float> coords;
  Work(int h, int w, int radius)
      : row_size(w * kChannels), row(row_size), ring(size_t(2 * radius + 1) * row_size), acc(row_size),
        total(size_t(h) * w), count(size_t(h) * w), coords(2 * size_t(w)) {}
};

// One plane: the window sums of each source's warp run down the image with a ring of the last `window` rows' row
// sums (they stay in cache), each output row's ZNCC taken as soon as its window is complete.
void plane_cost(const float* reference, const float* sources, const double* homographies, int S, int h, int w,
                int radius, const double* mu_r, const double* std_r, Work& work, float* cost) {
  const int n = h * w, K = 2 * radius + 1, row_size = work.row_size;
  const double area = double(K) * double(K);
  std::fill(work.total.begin(), work.total.end(), 0.0);
  std::fill(work.count.begin(), work.count.end(), 0.0);
  for (int s = 0; s < S; ++s) {
    const float* src = sources + int64_t(s) * n;
    const double* H = homographies + 9 * s;
    std::fill(work.acc.begin(), work.acc.end(), 0.0);
    // step t adds the row sums of row reflect(t + radius) and removes those added K steps before (same slot)
    for (int t = -2 * radius; t < h; ++t) {
      double* slot = work.ring.data() + int64_t((t + 2 * radius) % K) * row_size;
      warp_row(reference, src, H, reflect(t + radius, h), h, w, work.coords.data(), work.row.data());
      if (t >= 1) add_rows(work.acc.data(), slot, -1.0, row_size);  // the row K steps before leaves
      row_sums<kChannels>(work.row.data(), w, radius, slot);
      add_rows(work.acc.data(), slot, 1.0, row_size);
      if (t >= 0)
        add_zncc(work.acc.data(), mu_r + t * w, std_r + t * w, w, area, work.total.data() + t * w,
                 work.count.data() + t * w);
    }
  }
  for (int i = 0; i < n; ++i) cost[i] = work.count[i] > 0 ? float(work.total[i] / work.count[i]) : 2.0f;
}

torch::Tensor cost_volume(torch::Tensor reference, torch::Tensor sources, torch::Tensor homographies, int64_t window,
                          int64_t threads) {
  TORCH_CHECK(reference.dtype() == torch::kFloat32 && reference.dim() == 2 && reference.is_contiguous(),
              "plane_sweep: the reference is a contiguous float32 [H, W] tensor");
  TORCH_CHECK(sources.dtype() == torch::kFloat32 && sources.dim() == 3 && sources.is_contiguous() &&
                  sources.size(1) == reference.size(0) && sources.size(2) == reference.size(1),
              "plane_sweep: the sources are a contiguous float32 [S, H, W] tensor of the reference's size");
  TORCH_CHECK(homographies.dtype() == torch::kFloat64 && homographies.dim() == 4 && homographies.is_contiguous() &&
                  homographies.size(1) == sources.size(0) && homographies.size(2) == 3 && homographies.size(3) == 3,
              "plane_sweep: the homographies are a contiguous float64 [P, S, 3, 3] tensor");
  TORCH_CHECK(window % 2 == 1 && window >= 1, "plane_sweep: the window side is odd");
  const int h = int(reference.size(0)), w = int(reference.size(1)), S = int(sources.size(0));
  const int P = int(homographies.size(0)), radius = int(window / 2), n = h * w;
  TORCH_CHECK(radius < h && radius < w, "plane_sweep: the window is larger than the image");
  auto cost = torch::empty({P, h, w}, reference.options());
  const float* ref = reference.data_ptr<float>();
  // the reference's window mean and standard deviation, once
  std::vector<double> moments(2 * n), tmp(2 * n), sums(2 * n);
  for (int i = 0; i < n; ++i) {
    moments[2 * i] = ref[i];
    moments[2 * i + 1] = double(ref[i]) * ref[i];
  }
  window_sums<2>(moments.data(), tmp.data(), sums.data(), h, w, radius);
  const double area = double(window) * double(window);
  std::vector<double> mu_r(n), std_r(n);
  for (int i = 0; i < n; ++i) {
    mu_r[i] = sums[2 * i] / area;
    std_r[i] = std::sqrt(std::max(sums[2 * i + 1] / area - mu_r[i] * mu_r[i], 0.0));
  }
  const float* src = sources.data_ptr<float>();
  const double* H = homographies.data_ptr<double>();
  float* out = cost.data_ptr<float>();
  const int workers = int(std::max<int64_t>(1, std::min<int64_t>(threads, P)));
  auto run = [&](int first) {
    Work work(h, w, radius);
    for (int p = first; p < P; p += workers)
      plane_cost(ref, src, H + int64_t(p) * S * 9, S, h, w, radius, mu_r.data(), std_r.data(), work,
                 out + int64_t(p) * n);
  };
  if (workers == 1) {
    run(0);
  } else {
    std::vector<std::thread> pool;
    for (int t = 1; t < workers; ++t) pool.emplace_back(run, t);
    run(0);
    for (auto& thread : pool) thread.join();
  }
  return cost;
}

// The winner of each pixel in rows [y0, y1) of a cost volume [P, H, W] (n = H * W): best (the first plane of least
// cost, numpy's argmin), its cost and its neighbours' (the planes clipped to [0, P - 1]), and the least cost of the
// planes more than `apart` from best, 2 where there is none above it (`mvs.winners_reference`).
NERFVO_CLONES void winner_rows(const float* cost, int P, int64_t n, int w, int y0, int y1, int apart, int64_t* best,
                               float* c0, float* lower, float* higher, float* second) {
  std::vector<float> least(w), far(w);
  std::vector<int> plane(w);
  for (int y = y0; y < y1; ++y) {  // plane by plane along the row: contiguous reads
    const int64_t row = int64_t(y) * w;
    std::copy(cost + row, cost + row + w, least.begin());
    std::fill(plane.begin(), plane.end(), 0);
    for (int p = 1; p < P; ++p) {
      const float* c = cost + p * n + row;
      for (int x = 0; x < w; ++x) {
        const bool less = c[x] < least[x];
        least[x] = less ? c[x] : least[x];
        plane[x] = less ? p : plane[x];
      }
    }
    std::fill(far.begin(), far.end(), 2.0f);
    for (int p = 0; p < P; ++p) {
      const float* c = cost + p * n + row;
      for (int x = 0; x < w; ++x) {
        const bool outside = p < plane[x] - apart || p > plane[x] + apart;
        far[x] = outside && c[x] < far[x] ? c[x] : far[x];
      }
    }
    for (int x = 0; x < w; ++x) {
      const int b = plane[x];
      const int64_t i = row + x;
      best[i] = b;
      c0[i] = least[x];
      lower[i] = cost[int64_t(std::max(b - 1, 0)) * n + i];
      higher[i] = cost[int64_t(std::min(b + 1, P - 1)) * n + i];
      second[i] = far[x];
    }
  }
}

std::vector<torch::Tensor> winners(torch::Tensor cost, int64_t apart, int64_t threads) {
  TORCH_CHECK(cost.dtype() == torch::kFloat32 && cost.dim() == 3 && cost.is_contiguous() && cost.size(0) >= 1,
              "plane_sweep: the cost volume is a contiguous float32 [P, H, W] tensor");
  TORCH_CHECK(apart >= 0, "plane_sweep: apart is not negative");
  const int P = int(cost.size(0)), h = int(cost.size(1)), w = int(cost.size(2));
  const int64_t n = int64_t(h) * w;
  auto best = torch::empty({h, w}, cost.options().dtype(torch::kInt64));
  auto c0 = torch::empty({h, w}, cost.options()), lower = torch::empty_like(c0), higher = torch::empty_like(c0),
       second = torch::empty_like(c0);
  const int workers = int(std::max<int64_t>(1, std::min<int64_t>(threads, h)));
  auto run = [&](int t) {
    winner_rows(cost.data_ptr<float>(), P, n, w, int(int64_t(h) * t / workers), int(int64_t(h) * (t + 1) / workers),
                int(apart), best.data_ptr<int64_t>(), c0.data_ptr<float>(), lower.data_ptr<float>(),
                higher.data_ptr<float>(), second.data_ptr<float>());
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < workers; ++t) pool.emplace_back(run, t);
  run(0);
  for (auto& thread : pool) thread.join();
  return {best, c0, lower, higher, second};
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("cost_volume", &cost_volume, "the plane sweep's cost volume [P, H, W] (see the file's comment)",
        pybind11::call_guard<pybind11::gil_scoped_release>());
  m.def("winners", &winners, "each pixel's best plane, its cost, its neighbours' and the best far plane's cost",
        pybind11::call_guard<pybind11::gil_scoped_release>());
}
