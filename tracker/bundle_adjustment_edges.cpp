// Bundle adjustment's linear system in one pass: the residual, robust weight and closed-form Jacobians of every
// edge (as `bundle_adjustment._edge_terms` and `projective.target_jacobians`), summed per pose pair, so that no
// (E, 2, 6, 6) temporaries are formed (`edge_system`, exposed for the sparse whole-sequence step), then placed in the
// window's dense reduced pose / depth system (`reduced_system`, exposed). The torch code in bundle_adjustment.py is
// the reference this is tested against.
//
// Shapes (float64 unless said otherwise):
//   uv        [E, 2]  the patch centre of each edge in its source frame i (pixels)
//   inv_depth [E]     the patch's inverse depth d
//   target    [E, 2]  where the correspondence operator puts it in frame j
//   weight    [E, 2]  the operator's confidence
//   pair      [E]     int64: the edge's pose pair, its row in j_from_i and adT
//   j_from_i  [NP, 4, 4]  per pair
//   adT       [NP, 6, 6]  per pair: Ad(j_from_i)^T
//   intrinsics [4]    fx fy cx cy
// Outputs:
//   Hjj [NP, 6, 6], gj [NP, 6]: per pair, sums of Jj^T W Jj and Jj^T W r over its edges
//   ei, ej [E, 6]: Ji^T W Jd and Jj^T W Jd of each edge (Ji = -Jj Ad(j_from_i))
//   C, gd [E]: Jd^T W Jd and Jd^T W r of each edge
//   cost []: sum of w r^2
// An edge is valid where its point lies in front of camera j (Z > min_depth * d) and its residual is finite and
// under 128 px; an invalid edge gets zero residual and weight. Jacobians that are not finite are zeroed.
#include <torch/extension.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {

// One edge's projection: the patch centre uv (pixels in frame i) at inverse depth d, through j_from_i (M, 4x4 row
// major), into frame j; residual r = target - projection.
struct Projection {
  double Z, iz, x, y, r[2], rn;
};

inline Projection project(const double* M, const double* uv, double d, const double* target, double fx, double fy,
                          double cx, double cy) {
  const double ray[3] = {(uv[0] - cx) / fx, (uv[1] - cy) / fy, 1.0};
  double P[3];
  for (int a = 0; a < 3; ++a) P[a] = M[4 * a] * ray[0] + M[4 * a + 1] * ray[1] + M[4 * a + 2] * ray[2] + M[4 * a + 3] * d;
  Projection q;
  q.Z = P[2];
  q.iz = 1.0 / (std::abs(q.Z) < 1e-6 ? 1e-6 : q.Z);
  q.x = P[0] * q.iz;
  q.y = P[1] * q.iz;
  q.r[0] = target[0] - (fx * q.x + cx);
  q.r[1] = target[1] - (fy * q.y + cy);
  q.rn = std::sqrt(q.r[0] * q.r[0] + q.r[1] * q.r[1]);
  return q;
}

std::vector<torch::Tensor> edge_system(torch::Tensor uv, torch::Tensor inv_depth, torch::Tensor target,
                                       torch::Tensor weight, torch::Tensor pair, torch::Tensor j_from_i,
                                       torch::Tensor adT, torch::Tensor intrinsics, double huber, double min_depth) {
  TORCH_CHECK(uv.dtype() == torch::kFloat64 && pair.dtype() == torch::kInt64, "edge_system: float64 / int64 inputs");
  uv = uv.contiguous();
  inv_depth = inv_depth.contiguous();
  target = target.contiguous();
  weight = weight.contiguous();
  pair = pair.contiguous();
  j_from_i = j_from_i.contiguous();
  adT = adT.contiguous();
  intrinsics = intrinsics.contiguous();
  const int64_t E = uv.size(0), NP = j_from_i.size(0);
  auto options = uv.options();
  auto Hjj = torch::zeros({NP, 6, 6}, options);
  auto gj = torch::zeros({NP, 6}, options);
  auto ei = torch::zeros({E, 6}, options);
  auto ej = torch::zeros({E, 6}, options);
  auto C = torch::zeros({E}, options);
  auto gd = torch::zeros({E}, options);
  const double* k = intrinsics.data_ptr<double>();
  const double fx = k[0], fy = k[1], cx = k[2], cy = k[3];
  const double* puv = uv.data_ptr<double>();
  const double* pd = inv_depth.data_ptr<double>();
  const double* pt = target.data_ptr<double>();
  const double* pw = weight.data_ptr<double>();
  const int64_t* pp = pair.data_ptr<int64_t>();
  const double* T = j_from_i.data_ptr<double>();
  const double* A = adT.data_ptr<double>();
  double* H = Hjj.data_ptr<double>();
  double* g = gj.data_ptr<double>();
  double* pei = ei.data_ptr<double>();
  double* pej = ej.data_ptr<double>();
  double* pC = C.data_ptr<double>();
  double* pgd = gd.data_ptr<double>();
  double cost = 0.0;

  for (int64_t e = 0; e < E; ++e) {
    const int64_t p = pp[e];
    TORCH_CHECK(p >= 0 && p < NP, "edge_system: pair index out of range");
    const double* M = T + 16 * p;
    const double d = pd[e];
    const double t[3] = {M[3], M[7], M[11]};
    const Projection q = project(M, puv + 2 * e, d, pt + 2 * e, fx, fy, cx, cy);
    const double iz = q.iz, x = q.x, y = q.y, rn = q.rn;
    const double r[2] = {q.r[0], q.r[1]};
    const bool valid = q.Z > min_depth * d && std::isfinite(r[0]) && std::isfinite(r[1]) && rn < 128.0;
    if (!valid) continue;  // zero residual and weight: contributes nothing
    const double robust = rn <= huber ? 1.0 : huber / std::max(rn, 1e-12);
    const double w[2] = {pw[2 * e] * robust, pw[2 * e + 1] * robust};
    cost += w[0] * r[0] * r[0] + w[1] * r[1] * r[1];
    double J[2][6] = {
        {fx * d * iz, 0.0, -fx * x * d * iz, -fx * x * y, fx * (1 + x * x), -fx * y},
        {0.0, fy * d * iz, -fy * y * d * iz, -fy * (1 + y * y), fy * x * y, fy * x},
    };
    const double Jd[2] = {fx * iz * (t[0] - x * t[2]), fy * iz * (t[1] - y * t[2])};
    bool finite = std::isfinite(Jd[0]) && std::isfinite(Jd[1]);
    for (int a = 0; a < 2 && finite; ++a)
      for (int b = 0; b < 6; ++b) finite = finite && std::isfinite(J[a][b]);
    if (!finite) continue;  // Jacobians zeroed: only the cost above remains
    double* Hp = H + 36 * p;
    double* gp = g + 6 * p;
    double ejv[6];
    for (int a = 0; a < 6; ++a) {
      const double wa0 = w[0] * J[0][a], wa1 = w[1] * J[1][a];
      for (int b = 0; b < 6; ++b) Hp[6 * a + b] += wa0 * J[0][b] + wa1 * J[1][b];
      gp[a] += wa0 * r[0] + wa1 * r[1];
      ejv[a] = wa0 * Jd[0] + wa1 * Jd[1];
      pej[6 * e + a] = ejv[a];
    }
    const double* Ap = A + 36 * p;
    for (int a = 0; a < 6; ++a) {
      double s = 0.0;
      for (int b = 0; b < 6; ++b) s += Ap[6 * a + b] * ejv[b];
      pei[6 * e + a] = -s;
    }
    pC[e] = w[0] * Jd[0] * Jd[0] + w[1] * Jd[1] * Jd[1];
    pgd[e] = w[0] * Jd[0] * r[0] + w[1] * Jd[1] * r[1];
  }
  return {Hjj, gj, ei, ej, C, gd, torch::tensor(cost, options)};
}

// (E,) pixel distance between each edge's reprojection and its target; inf where the point lands at or behind
// min_depth or the residual is not finite. The same projection as edge_system's.
torch::Tensor residual_norms(torch::Tensor uv, torch::Tensor inv_depth, torch::Tensor target, torch::Tensor pair,
                             torch::Tensor j_from_i, torch::Tensor intrinsics, double min_depth) {
  TORCH_CHECK(uv.dtype() == torch::kFloat64 && pair.dtype() == torch::kInt64, "residual_norms: float64 / int64 inputs");
  uv = uv.contiguous();
  inv_depth = inv_depth.contiguous();
  target = target.contiguous();
  pair = pair.contiguous();
  j_from_i = j_from_i.contiguous();
  intrinsics = intrinsics.contiguous();
  const int64_t E = uv.size(0), NP = j_from_i.size(0);
  auto out = torch::empty({E}, uv.options());
  const double* k = intrinsics.data_ptr<double>();
  const double fx = k[0], fy = k[1], cx = k[2], cy = k[3];
  const double* puv = uv.data_ptr<double>();
  const double* pd = inv_depth.data_ptr<double>();
  const double* pt = target.data_ptr<double>();
  const int64_t* pp = pair.data_ptr<int64_t>();
  const double* T = j_from_i.data_ptr<double>();
  double* po = out.data_ptr<double>();
  for (int64_t e = 0; e < E; ++e) {
    const int64_t p = pp[e];
    TORCH_CHECK(p >= 0 && p < NP, "residual_norms: pair index out of range");
    const Projection q = project(T + 16 * p, puv + 2 * e, pd[e], pt + 2 * e, fx, fy, cx, cy);
    po[e] = (q.Z > min_depth * pd[e] && std::isfinite(q.rn)) ? q.rn : std::numeric_limits<double>::infinity();
  }
  return out;
}


// The whole reduced system of a step in one pass: the per-edge terms of `edge_system`, each placed where it lands
// (as `bundle_adjustment.gauss_newton_step`'s torch assembly), and the pose-pair blocks from Hjj by the adjoint:
// Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, gi = -Ad^T gj.
//   pair_vi, pair_vj [NP] int64: the pose variable of each pair's frames i and j, -1 where fixed
//   edge_vk [E] int64: the depth variable of each edge's patch, -1 where fixed
// Outputs: B [6P, 6P], g [6P], Em [6P, D] (pose-depth coupling), C [D], gd [D], cost [].
std::vector<torch::Tensor> reduced_system(torch::Tensor uv, torch::Tensor inv_depth, torch::Tensor target,
                                          torch::Tensor weight, torch::Tensor pair, torch::Tensor j_from_i,
                                          torch::Tensor adT, torch::Tensor intrinsics, double huber,
                                          double min_depth, torch::Tensor pair_vi, torch::Tensor pair_vj,
                                          torch::Tensor edge_vk, int64_t P, int64_t D) {
  TORCH_CHECK(pair_vi.dtype() == torch::kInt64 && pair_vj.dtype() == torch::kInt64 &&
                  edge_vk.dtype() == torch::kInt64, "reduced_system: int64 variable indices");
  pair_vi = pair_vi.contiguous();
  pair_vj = pair_vj.contiguous();
  edge_vk = edge_vk.contiguous();
  pair = pair.contiguous();
  adT = adT.contiguous();
  auto terms = edge_system(uv, inv_depth, target, weight, pair, j_from_i, adT, intrinsics, huber, min_depth);
  const int64_t E = uv.size(0), NP = j_from_i.size(0);
  TORCH_CHECK(pair_vi.size(0) == NP && pair_vj.size(0) == NP && edge_vk.size(0) == E,
              "reduced_system: index sizes do not match");
  auto options = uv.options();
  auto B = torch::zeros({6 * P, 6 * P}, options);
  auto g = torch::zeros({6 * P}, options);
  auto Em = torch::zeros({6 * P, D}, options);
  auto C = torch::zeros({D}, options);
  auto gd = torch::zeros({D}, options);
  const double* H = terms[0].data_ptr<double>();
  const double* gj = terms[1].data_ptr<double>();
  const double* ei = terms[2].data_ptr<double>();
  const double* ej = terms[3].data_ptr<double>();
  const double* Ce = terms[4].data_ptr<double>();
  const double* gde = terms[5].data_ptr<double>();
  const double* A = adT.data_ptr<double>();
  const int64_t* pvi = pair_vi.data_ptr<int64_t>();
  const int64_t* pvj = pair_vj.data_ptr<int64_t>();
  const int64_t* pvk = edge_vk.data_ptr<int64_t>();
  const int64_t* pp = pair.data_ptr<int64_t>();
  double* pB = B.data_ptr<double>();
  double* pg = g.data_ptr<double>();
  double* pE = Em.data_ptr<double>();
  double* pC = C.data_ptr<double>();
  double* pgd = gd.data_ptr<double>();
  const int64_t n = 6 * P;
  for (int64_t p = 0; p < NP; ++p) {
    const int64_t vi = pvi[p], vj = pvj[p];
    if (vi < 0 && vj < 0) continue;
    TORCH_CHECK(vi < P && vj < P, "reduced_system: pose variable out of range");
    const double* Hp = H + 36 * p;  // Hjj
    const double* Ap = A + 36 * p;  // Ad^T
    const double* gp = gj + 6 * p;
    if (vj >= 0) {
      for (int a = 0; a < 6; ++a) {
        for (int b = 0; b < 6; ++b) pB[(6 * vj + a) * n + 6 * vj + b] += Hp[6 * a + b];
        pg[6 * vj + a] += gp[a];
      }
    }
    if (vi < 0) continue;
    double Hij[36];  // -Ad^T Hjj
    for (int a = 0; a < 6; ++a)
      for (int b = 0; b < 6; ++b) {
        double s = 0.0;
        for (int c = 0; c < 6; ++c) s += Ap[6 * a + c] * Hp[6 * c + b];
        Hij[6 * a + b] = -s;
      }
    for (int a = 0; a < 6; ++a) {
      double s = 0.0;
      for (int c = 0; c < 6; ++c) s += Ap[6 * a + c] * gp[c];
      pg[6 * vi + a] -= s;
      for (int b = 0; b < 6; ++b) {  // Hii = -Hij Ad = -(Hij)(Ad^T)^T
        double h = 0.0;
        for (int c = 0; c < 6; ++c) h += Hij[6 * a + c] * Ap[6 * b + c];
        pB[(6 * vi + a) * n + 6 * vi + b] -= h;
      }
    }
    if (vj >= 0) {
      for (int a = 0; a < 6; ++a)
        for (int b = 0; b < 6; ++b) {
          pB[(6 * vi + a) * n + 6 * vj + b] += Hij[6 * a + b];
          pB[(6 * vj + b) * n + 6 * vi + a] += Hij[6 * a + b];
        }
    }
  }
  for (int64_t e = 0; e < E; ++e) {
    const int64_t vk = pvk[e];
    if (vk < 0) continue;
    TORCH_CHECK(vk < D, "reduced_system: depth variable out of range");
    pC[vk] += Ce[e];
    pgd[vk] += gde[e];
    const int64_t vi = pvi[pp[e]], vj = pvj[pp[e]];
    for (int a = 0; a < 6; ++a) {
      if (vi >= 0) pE[(6 * vi + a) * D + vk] += ei[6 * e + a];
      if (vj >= 0) pE[(6 * vj + a) * D + vk] += ej[6 * e + a];
    }
  }
  return {B, g, Em, C, gd, terms[6]};
}

// The Schur complement's pose blocks of the whole-sequence step: for every patch, the outer products of its coupling
// blocks (each a 6-vector, already scaled by the square root of the patch's eliminated depth term), summed into the
// block of their two poses; the blocks below the diagonal (row > col) are left zero (the matrix is symmetric).
//   coupling    [NC, 6]  sorted by patch, then by pose
//   pose        [NC]     int64: the pose variable of each
//   patch_start [D + 1]  int64: where each patch's entries start in coupling
//   block_key   [NB]     int64: ascending row * P + col of the blocks of the result (every pair of poses that share
//                        a patch is among them)
// Returns [NB, 6, 6].
torch::Tensor schur_blocks(torch::Tensor coupling, torch::Tensor pose, torch::Tensor patch_start,
                           torch::Tensor block_key, int64_t P) {
  TORCH_CHECK(coupling.dtype() == torch::kFloat64 && pose.dtype() == torch::kInt64, "schur_blocks: float64 / int64");
  coupling = coupling.contiguous();
  pose = pose.contiguous();
  patch_start = patch_start.contiguous();
  block_key = block_key.contiguous();
  const int64_t D = patch_start.size(0) - 1, NB = block_key.size(0);
  auto out = torch::zeros({NB, 6, 6}, coupling.options());
  const double* c = coupling.data_ptr<double>();
  const int64_t* pv = pose.data_ptr<int64_t>();
  const int64_t* start = patch_start.data_ptr<int64_t>();
  const int64_t* keys = block_key.data_ptr<int64_t>();
  double* S = out.data_ptr<double>();
  for (int64_t d = 0; d < D; ++d) {
    for (int64_t a = start[d]; a < start[d + 1]; ++a) {
      // A patch's entries are in ascending pose, so are the keys of row pose[a]: found by one search, then walked.
      // Only the blocks on and above the diagonal (pose[b] >= pose[a]); the caller mirrors the others.
      const int64_t* at = std::lower_bound(keys, keys + NB, pv[a] * P + pv[a]);
      const double* ca = c + 6 * a;
      for (int64_t b = a; b < start[d + 1]; ++b) {
        const int64_t key = pv[a] * P + pv[b];
        while (at != keys + NB && *at < key) ++at;
        TORCH_CHECK(at != keys + NB && *at == key, "schur_blocks: a pose pair missing from block_key");
        double* blk = S + 36 * (at - keys);
        const double* cb = c + 6 * b;
        for (int i = 0; i < 6; ++i)
          for (int j = 0; j < 6; ++j) blk[6 * i + j] += ca[i] * cb[j];
      }
    }
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("reduced_system", &reduced_system, "Bundle adjustment's reduced pose / depth system of a step (CPU, float64)");
  m.def("schur_blocks", &schur_blocks, "The whole-sequence step's Schur complement blocks (CPU, float64)");
  m.def("edge_system", &edge_system, "Each edge's terms of a step, the pose-j blocks summed per pose pair (CPU, float64)");
  m.def("residual_norms", &residual_norms, "Each edge's reprojection error in pixels (CPU, float64)");
}
