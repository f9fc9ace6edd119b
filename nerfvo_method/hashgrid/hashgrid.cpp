// Multi-resolution hash encoding on the CPU: nerfstudio's HashEncoding.pytorch_fwd, same hashing, corners and
// interpolation, as loops over levels and points instead of per-level temporaries.
//
// Shapes:
//   x       [N, 3]    float32, the positions (nerfacto feeds them in [0, 1])
//   table   [L*T, F]  float32, level l occupies rows [l*T, (l+1)*T)
//   scales  [L]       float32, floor(min_res * growth^l)
//   out     [N, L*F]  float32
// A corner of level l is c = floor(x * scale) or ceil(x * scale) per axis (as nerfstudio: ceil, not floor + 1), its row
// l*T + ((c0 * 1) ^ (c1 * 2654435761) ^ (c2 * 805459861)) mod T in 64-bit integers, its weight the product over axes
// of o (ceil side) or 1 - o (floor side), with o = x * scale - floor(x * scale).
//
// Every kernel walks level by level (one level's table, a few MiB at most, stays in cache) and splits that level's
// points across threads; a kernel that scatters into the table gives each thread whole levels instead, so that no two
// threads write one row.
#include <torch/extension.h>
#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>

namespace {

constexpr int64_t kGrain = 512;
constexpr int64_t kPrimes[3] = {1, 2654435761LL, 805459861LL};

// The cell of point p at one level. Corner c: bit d of c set = ceil side on axis d.
struct Cell {
  int64_t rows[8];
  float w[3][2];  // w[d][0] = 1 - o_d (floor side), w[d][1] = o_d (ceil side)

  inline void locate(const float* p, float scale, int64_t base, int64_t mask) {
    int64_t a[3][2];
    for (int d = 0; d < 3; ++d) {
      const float s = p[d] * scale;
      const float f = std::floor(s);
      a[d][0] = static_cast<int64_t>(static_cast<int32_t>(f)) * kPrimes[d];
      a[d][1] = static_cast<int64_t>(static_cast<int32_t>(std::ceil(s))) * kPrimes[d];
      const float o = s - f;
      w[d][0] = 1.f - o;
      w[d][1] = o;
    }
    // T is a power of two, so & mask is Python's floor modulo, negative hashes included.
    for (int c = 0; c < 8; ++c) rows[c] = base + ((a[0][c & 1] ^ a[1][(c >> 1) & 1] ^ a[2][(c >> 2) & 1]) & mask);
  }
  inline float weight(int c) const { return w[0][c & 1] * w[1][(c >> 1) & 1] * w[2][(c >> 2) & 1]; }
  // d weight_c / d o_axis
  inline float weight_grad(int c, int axis) const {
    float g = 1.f;
    for (int d = 0; d < 3; ++d) {
      const int bit = (c >> d) & 1;
      g *= d == axis ? (bit ? 1.f : -1.f) : w[d][bit];
    }
    return g;
  }
};

void check(const torch::Tensor& x, const torch::Tensor& table, const torch::Tensor& scales, int64_t T) {
  TORCH_CHECK(x.dim() == 2 && x.size(1) == 3 && x.scalar_type() == torch::kFloat32 && x.is_contiguous(), "x: [N, 3] float32");
  TORCH_CHECK(table.dim() == 2 && table.scalar_type() == torch::kFloat32 && table.is_contiguous(), "table: [L*T, F] float32");
  TORCH_CHECK(scales.dim() == 1 && scales.scalar_type() == torch::kFloat32 && scales.is_contiguous(), "scales: [L] float32");
  TORCH_CHECK(T > 0 && (T & (T - 1)) == 0, "the table size per level must be a power of two");
  TORCH_CHECK(!x.is_cuda() && !table.is_cuda(), "CPU tensors only");
}

void check_grad(const torch::Tensor& g, int64_t N, int64_t width) {
  TORCH_CHECK(g.dim() == 2 && g.size(0) == N && g.size(1) == width && g.scalar_type() == torch::kFloat32 && g.is_contiguous(),
              "gradient: [N, L*F] contiguous float32");
}


// Runs body(l, n_begin, n_end, dst) over all levels and points, where dst is a zeroed [rows, F] buffer that the calling
// thread alone writes. With as many levels as a multiple of the threads, each thread takes whole levels of `out`;
// otherwise (the proposal networks' 5 levels on 2 threads) each thread scatters into a private copy of a small table and
// the copies are summed.
template <typename Body>
void scatter_levels(int64_t L, int64_t N, torch::Tensor out, Body body) {
  const int64_t P = at::get_num_threads();
  const int64_t rows = out.size(0), F = out.size(1);
  if (P <= 1 || L % P == 0 || rows * F * (P - 1) > (int64_t{1} << 23)) {
    float* dst = out.data_ptr<float>();
    at::parallel_for(0, L, 1, [&](int64_t begin, int64_t end) {
      for (int64_t l = begin; l < end; ++l) body(l, 0, N, dst);
    });
    return;
  }
  auto copies = torch::zeros({P - 1, rows, F}, out.options());
  float* base = out.data_ptr<float>();
  float* extra = copies.data_ptr<float>();
  for (int64_t l = 0; l < L; ++l) {
    at::parallel_for(0, N, kGrain, [&](int64_t begin, int64_t end) {
      const int64_t t = at::get_thread_num();
      body(l, begin, end, t == 0 ? base : extra + (t - 1) * rows * F);
    });
  }
  out.add_(copies.sum(0));
}

template <int F>
void forward_impl(const float* xp, const float* tp, const float* sp, float* op, int64_t N, int64_t L, int64_t T) {
  for (int64_t l = 0; l < L; ++l) {
    at::parallel_for(0, N, kGrain, [&](int64_t begin, int64_t end) {
      Cell cell;
      for (int64_t n = begin; n < end; ++n) {
        cell.locate(xp + 3 * n, sp[l], l * T, T - 1);
        float acc[F] = {};
        for (int c = 0; c < 8; ++c) {
          const float w = cell.weight(c);
          const float* row = tp + cell.rows[c] * F;
          for (int f = 0; f < F; ++f) acc[f] += w * row[f];
        }
        float* o = op + (n * L + l) * F;
        for (int f = 0; f < F; ++f) o[f] = acc[f];
      }
    });
  }
}

template <int F>
void backward_table_impl(const float* gp, const float* xp, const float* sp, torch::Tensor grad_table, int64_t N, int64_t L,
                         int64_t T) {
  scatter_levels(L, N, grad_table, [&](int64_t l, int64_t begin, int64_t end, float* gt) {
    Cell cell;
    for (int64_t n = begin; n < end; ++n) {
      const float* g = gp + (n * L + l) * F;
      cell.locate(xp + 3 * n, sp[l], l * T, T - 1);
      for (int c = 0; c < 8; ++c) {
        const float w = cell.weight(c);
        float* row = gt + cell.rows[c] * F;
        for (int f = 0; f < F; ++f) row[f] += w * g[f];
      }
    }
  });
}

template <int F>
void backward_x_impl(const float* gp, const float* xp, const float* tp, const float* sp, float* gx, int64_t N, int64_t L,
                     int64_t T) {
  for (int64_t l = 0; l < L; ++l) {
    at::parallel_for(0, N, kGrain, [&](int64_t begin, int64_t end) {
      Cell cell;
      for (int64_t n = begin; n < end; ++n) {
        cell.locate(xp + 3 * n, sp[l], l * T, T - 1);
        const float* g = gp + (n * L + l) * F;
        float v[8];
        for (int c = 0; c < 8; ++c) {
          const float* row = tp + cell.rows[c] * F;
          float dot = 0.f;
          for (int f = 0; f < F; ++f) dot += row[f] * g[f];
          v[c] = dot;
        }
        // d/do_d of sum_c w_c v_c: differences along axis d weighted by the other two axes' weights.
        float gx0 = 0.f, gx1 = 0.f, gx2 = 0.f;
        for (int j = 0; j < 2; ++j)
          for (int k = 0; k < 2; ++k) {
            gx0 += cell.w[1][j] * cell.w[2][k] * (v[1 | (j << 1) | (k << 2)] - v[(j << 1) | (k << 2)]);
            gx1 += cell.w[0][j] * cell.w[2][k] * (v[j | 2 | (k << 2)] - v[j | (k << 2)]);
            gx2 += cell.w[0][j] * cell.w[1][k] * (v[j | (k << 1) | 4] - v[j | (k << 1)]);
          }
        gx[3 * n] += sp[l] * gx0;
        gx[3 * n + 1] += sp[l] * gx1;
        gx[3 * n + 2] += sp[l] * gx2;
      }
    });
  }
}

// s_c = scale * sum_d gg_d * dw_c/do_d, the weights of the second-order terms.
inline void second_order_weights(const Cell& cell, const float* gg, float scale, float s[8]) {
  for (int c = 0; c < 8; ++c) {
    float acc = 0.f;
    for (int d = 0; d < 3; ++d) acc += gg[d] * cell.weight_grad(c, d);
    s[c] = scale * acc;
  }
}

template <int F>
void backward_x_backward_impl(const float* ggp, const float* gp, const float* xp, const float* tp, const float* sp,
                              float* dg, float* dx, torch::Tensor d_table, int64_t N, int64_t L, int64_t T) {
  for (int64_t l = 0; l < L; ++l) {
    at::parallel_for(0, N, kGrain, [&](int64_t begin, int64_t end) {
      Cell cell;
      float s[8];
      for (int64_t n = begin; n < end; ++n) {
        cell.locate(xp + 3 * n, sp[l], l * T, T - 1);
        const float* gg = ggp + 3 * n;
        second_order_weights(cell, gg, sp[l], s);
        const float* g = gp + (n * L + l) * F;
        float acc[F] = {};
        float hx[3] = {0.f, 0.f, 0.f};
        for (int c = 0; c < 8; ++c) {
          const float* row = tp + cell.rows[c] * F;
          float v = 0.f;
          for (int f = 0; f < F; ++f) {
            acc[f] += s[c] * row[f];
            v += row[f] * g[f];
          }
          // x-x term: d^2 w_c / (do_d do_e) = sign_d sign_e w_third for d != e (zero for d == e)
          for (int e = 0; e < 3; ++e) {
            for (int d = 0; d < 3; ++d) {
              if (d == e) continue;
              const int third = 3 - d - e;
              const float sd = (c >> d) & 1 ? 1.f : -1.f, se = (c >> e) & 1 ? 1.f : -1.f;
              hx[e] += gg[d] * sd * se * cell.w[third][(c >> third) & 1] * v;
            }
          }
        }
        float* o = dg + (n * L + l) * F;
        for (int f = 0; f < F; ++f) o[f] = acc[f];
        const float s2 = sp[l] * sp[l];
        for (int e = 0; e < 3; ++e) dx[3 * n + e] += s2 * hx[e];
      }
    });
  }
  if (!d_table.defined()) return;
  scatter_levels(L, N, d_table, [&](int64_t l, int64_t begin, int64_t end, float* dt) {
    Cell cell;
    float s[8];
    for (int64_t n = begin; n < end; ++n) {
      cell.locate(xp + 3 * n, sp[l], l * T, T - 1);
      second_order_weights(cell, ggp + 3 * n, sp[l], s);
      const float* g = gp + (n * L + l) * F;
      for (int c = 0; c < 8; ++c) {
        float* row = dt + cell.rows[c] * F;
        for (int f = 0; f < F; ++f) row[f] += s[c] * g[f];
      }
    }
  });
}

#define DISPATCH_F(F_VALUE, CALL)                                                     \
  switch (F_VALUE) {                                                                  \
    case 1: { constexpr int kF = 1; CALL; break; }                                    \
    case 2: { constexpr int kF = 2; CALL; break; }                                    \
    case 4: { constexpr int kF = 4; CALL; break; }                                    \
    case 8: { constexpr int kF = 8; CALL; break; }                                    \
    default: TORCH_CHECK(false, "features per level must be 1, 2, 4 or 8");          \
  }

}  // namespace

// out[n, l*F + f] = sum_c w_c * table[row_c, f]
torch::Tensor forward(torch::Tensor x, torch::Tensor table, torch::Tensor scales, int64_t T) {
  check(x, table, scales, T);
  const int64_t N = x.size(0), L = scales.size(0), F = table.size(1);
  auto out = torch::empty({N, L * F}, x.options());
  DISPATCH_F(F, (forward_impl<kF>(x.data_ptr<float>(), table.data_ptr<float>(), scales.data_ptr<float>(),
                                  out.data_ptr<float>(), N, L, T)));
  return out;
}

// grad_table[row_c, f] += w_c * grad_out[n, l*F + f]
torch::Tensor backward_table(torch::Tensor grad_out, torch::Tensor x, torch::Tensor table, torch::Tensor scales, int64_t T) {
  check(x, table, scales, T);
  const int64_t N = x.size(0), L = scales.size(0), F = table.size(1);
  check_grad(grad_out, N, L * F);
  auto grad_table = torch::zeros_like(table);
  DISPATCH_F(F, (backward_table_impl<kF>(grad_out.data_ptr<float>(), x.data_ptr<float>(), scales.data_ptr<float>(),
                                         grad_table, N, L, T)));
  return grad_table;
}

// grad_x[n, d] = sum_l scale_l * sum_c dw_c/do_d * sum_f table[row_c, f] * grad_out[n, l*F + f]
torch::Tensor backward_x(torch::Tensor grad_out, torch::Tensor x, torch::Tensor table, torch::Tensor scales, int64_t T) {
  check(x, table, scales, T);
  const int64_t N = x.size(0), L = scales.size(0), F = table.size(1);
  check_grad(grad_out, N, L * F);
  auto grad_x = torch::zeros({N, 3}, x.options());
  DISPATCH_F(F, (backward_x_impl<kF>(grad_out.data_ptr<float>(), x.data_ptr<float>(), table.data_ptr<float>(),
                                     scales.data_ptr<float>(), grad_x.data_ptr<float>(), N, L, T)));
  return grad_x;
}

// Second order, for losses on the density gradient (normals): given gg = dLoss/dgrad_x [N, 3],
//   dLoss/dgrad_out[n, l*F + f] = sum_c s_c * table[row_c, f]
//   dLoss/dtable[row_c, f]     += s_c * grad_out[n, l*F + f]
//   dLoss/dx[n, e]             += scale_l^2 * sum_c sum_{d != e} gg[n, d] * d^2 w_c / (do_d do_e) * <table[row_c], grad_out[n, l]>
// with s_c = scale_l * sum_d gg[n, d] * dw_c/do_d. (The interpolation's mixed second derivatives: the positions depend
// on the camera poses, whose gradient the normal loss reaches through them.)
std::vector<torch::Tensor> backward_x_backward(torch::Tensor gg, torch::Tensor grad_out, torch::Tensor x, torch::Tensor table,
                                               torch::Tensor scales, int64_t T, bool need_table) {
  check(x, table, scales, T);
  const int64_t N = x.size(0), L = scales.size(0), F = table.size(1);
  check_grad(grad_out, N, L * F);
  TORCH_CHECK(gg.sizes() == x.sizes() && gg.is_contiguous() && gg.scalar_type() == torch::kFloat32, "gg: [N, 3] float32");
  auto d_grad_out = torch::empty({N, L * F}, x.options());
  auto d_x = torch::zeros({N, 3}, x.options());
  torch::Tensor d_table = need_table ? torch::zeros_like(table) : torch::Tensor();
  DISPATCH_F(F, (backward_x_backward_impl<kF>(gg.data_ptr<float>(), grad_out.data_ptr<float>(), x.data_ptr<float>(),
                                              table.data_ptr<float>(), scales.data_ptr<float>(),
                                              d_grad_out.data_ptr<float>(), d_x.data_ptr<float>(), d_table, N, L, T)));
  return {d_grad_out, d_x, d_table};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "hash encoding forward");
  m.def("backward_table", &backward_table, "gradient of the hash table");
  m.def("backward_x", &backward_x, "gradient of the positions");
  m.def("backward_x_backward", &backward_x_backward, "second order through the position gradient");
}
