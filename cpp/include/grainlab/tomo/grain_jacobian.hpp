// Analytic Jacobian of the per-grain projection with respect to the grain's motion q_i
// (thesis (2.34): grain i's columns live on its footprint only).
//
// In the grain's reference frame a ray is X(t) = o' + t d' with o' = Omega^T (o - u - x0) + x0
// and d' = Omega^T d (2.11).  Its radiological path is P = sum_k mu_k (t_{k+1} - t_k); a
// crossing of a plane X_c = const has t = (X_c - o'_c) / d'_c, so
//     dP = sum over crossed faces (mu_before - mu_after) * (-(do'_c + t dd'_c) / d'_c),
// including the entry and exit faces of the grain box (mu = 0 outside).  The traversal gathers
// g_o = dP/do' and g_d = dP/dd' face by face (JacobianPolicy), and the chain rule through the
// ray transform gives the 6 (2D: 3) columns:
//     dP/du = -Omega g_o,   dP/dw_i = (o - u - x0)^T dOmega/dw_i g_o + d^T dOmega/dw_i g_d.
// P is piecewise smooth: its derivative jumps where the ray passes through a voxel edge or
// corner and the order of the crossings changes (the singular chords of Fig. 2.13).  There the
// derivative of the crossing sequence the walk takes -- a one-sided derivative -- is returned;
// such rays form a set of measure zero.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/common/rotation.hpp"
#include "grainlab/tomo/grain_projector.hpp"
#include "grainlab/tomo/ray_walk.hpp"

namespace grainlab::tomo {

template <int D, class T>
struct JacobianPolicy {
  static constexpr bool kCrossings = true;
  const T* mu;
  Vec<D> inv_d;                      // 1 / d' per axis
  Vec<D> g_o = Vec<D>::Zero();       // dP / do'
  Vec<D> g_d = Vec<D>::Zero();       // dP / dd'
  double sum = 0.0;                  // P itself

  void operator()(index_t voxel, double length) { sum += static_cast<double>(mu[voxel]) * length; }
  void jump(int c, double t, double before, double after) {
    if (c < 0) return;  // the ray's own end: lab-fixed, independent of q
    const double s = (before - after) * inv_d(c);
    g_o(c) -= s;
    g_d(c) -= s * t;
  }
  void enter(int c, double t, index_t v) { jump(c, t, 0.0, static_cast<double>(mu[v])); }
  void cross(int c, double t, index_t a, index_t b) { jump(c, t, static_cast<double>(mu[a]), static_cast<double>(mu[b])); }
  void leave(int c, double t, index_t v) { jump(c, t, static_cast<double>(mu[v]), 0.0); }
};

// The same two gradients for Joseph's interpolating model (ray_walk.hpp).  There
//     P = L sum_k f_k(x(t_k)),  t_k = (c_k - o'_m) / d'_m,  L = h_m / |d'_m|,
// with m the sample axis, c_k the centre planes and f_k the in-plane interpolant, so with
// G = sum_k grad f_k and T = sum_k t_k grad f_k (both without an m component):
//     dP/do'_c = L G_c,  dP/dd'_c = L T_c  (c minor),
//     dP/do'_m = -L (d' . G) / d'_m,  dP/dd'_m = -P / d'_m - L (d' . T) / d'_m.
// The interpolant is continuous, so unlike the chord model's this derivative is bounded: it
// jumps (by a bounded amount) only where a sample crosses a line of voxel centres.  Rays near
// a diagonal are swept along each competing axis and blended (walk_joseph, blend below), so P
// has no jump where the sample axis would change.
template <int D, class T>
struct JosephJacobianPolicy {
  static constexpr bool kCrossings = false;
  static constexpr bool kGradient = true;
  const T* mu;
  Vec<D> g_o = Vec<D>::Zero();
  Vec<D> g_d = Vec<D>::Zero();
  double sum = 0.0;
  double values = 0.0;               // sum_k f_k
  Vec<D> grad = Vec<D>::Zero();      // G
  Vec<D> t_grad = Vec<D>::Zero();    // T
  std::array<double, 2> bulk_grad{};   // G and T of the interior samples (bilinear), per minor
  std::array<double, 2> bulk_t_grad{}; // axis in voxel units

  void sample(double t, const JosephSample<D>& s) {
    double v = 0.0;
    Vec<D> gr = Vec<D>::Zero();
    for (int n = 0; n < s.count; ++n) {
      const double mu_n = static_cast<double>(mu[s.voxel[static_cast<std::size_t>(n)]]);
      v += s.weight[static_cast<std::size_t>(n)] * mu_n;
      gr += mu_n * s.d_weight[static_cast<std::size_t>(n)];
    }
    values += v;
    grad += gr;
    t_grad += t * gr;
  }
  // An interior sample of a 3D sweep (all four corners in the grid), the bulk of the work:
  // corners base, base + s0, base + s1, base + s0 + s1 at fractions (f0, f1) along the minor
  // axes; the gradient of the bilinear interpolant is accumulated in voxel units (g0, g1) and
  // turned into world units per axis in finish.
  void bilinear(double t, index_t base, index_t s0, index_t s1, double f0, double f1) {
    const double m00 = static_cast<double>(mu[base]), m10 = static_cast<double>(mu[base + s0]);
    const double m01 = static_cast<double>(mu[base + s1]), m11 = static_cast<double>(mu[base + s0 + s1]);
    const double lo = m00 + f0 * (m10 - m00), hi = m01 + f0 * (m11 - m01);
    const double g0 = (m10 - m00) + f1 * ((m11 - m01) - (m10 - m00));
    const double g1 = hi - lo;
    values += lo + f1 * g1;
    bulk_grad[0] += g0;
    bulk_grad[1] += g1;
    bulk_t_grad[0] += t * g0;
    bulk_t_grad[1] += t * g1;
  }
  void finish(int m, double length, const Vec<D>& d, const Vec<D>& inv_h) {
    if constexpr (D == 3) {
      for (int c = 0, e = 0; c < D; ++c) {
        if (c == m) continue;
        grad(c) += bulk_grad[static_cast<std::size_t>(e)] * inv_h(c);
        t_grad(c) += bulk_t_grad[static_cast<std::size_t>(e)] * inv_h(c);
        ++e;
      }
    }
    sum = length * values;
    g_o = length * grad;
    g_o(m) = -length * d.dot(grad) / d(m);
    g_d = length * t_grad;
    g_d(m) = -sum / d(m) - length * d.dot(t_grad) / d(m);
  }
  // Rays near a diagonal (walk_joseph): P = sum_n w_n P_n over the sweeps along each competing
  // axis, so g_o = sum_n w_n g_o,n and g_d = sum_n (w_n g_d,n + P_n dw_n/dd).  A sweep that
  // missed the support left its part at zero, which is its value.
  template <class Parts, class Weights>
  void blend(const Parts& parts, const Weights& w) {
    sum = 0.0;
    g_o.setZero();
    g_d.setZero();
    for (std::size_t n = 0; n < w.count; ++n) {
      const auto& p = parts[n];
      sum += w.weight[n] * p.sum;
      g_o += w.weight[n] * p.g_o;
      g_d += w.weight[n] * p.g_d + p.sum * w.d_weight[n];
    }
  }
};

// dOmega/dw_i for the rotation vector w (Rodrigues (2.12)); closed form away from 0
// [Gallego & Yezzi 2015], series near 0 where the closed form cancels.
inline std::array<Mat<3>, 3> rodrigues_derivatives(const Vec<3>& w) {
  std::array<Mat<3>, 3> out;
  auto skew = [](const Vec<3>& v) {
    Mat<3> k;
    k << 0.0, -v(2), v(1), v(2), 0.0, -v(0), -v(1), v(0), 0.0;
    return k;
  };
  const double theta = w.norm();
  const Mat<3> k = skew(w);
  if (theta < 1e-3) {
    // exp(K) = I + K + K^2/2 + K^3/6 + ...; truncation error ~ theta^3 / 24 < 5e-11
    for (int i = 0; i < 3; ++i) {
      const Mat<3> e = skew(Vec<3>::Unit(i));
      out[i] = e + 0.5 * (e * k + k * e) + (e * k * k + k * e * k + k * k * e) / 6.0;
    }
    return out;
  }
  const Mat<3> omega = rodrigues(w);
  const Mat<3> i_minus = Mat<3>::Identity() - omega;
  for (int i = 0; i < 3; ++i) {
    const Vec<3> v = w.cross(Vec<3>(i_minus.col(i)));
    out[i] = (w(i) * k + skew(v)) * omega / (theta * theta);
  }
  return out;
}

// Derivatives of the reference-frame ray with respect to q, as a (dof x D) pair.
template <int D>
struct RayJacobian {
  // dP/dq = dodq^T g_o + dddq^T g_d
  Eigen::Matrix<double, kGrainDofs<D>, D> do_dq;
  Eigen::Matrix<double, kGrainDofs<D>, D> dd_dq;
};

// dOmega^T/dw_i of a grain's rotation: what ray_jacobian needs of w, computed once per grain.
template <int D>
struct RotationDerivatives {
  std::array<Mat<D>, kGrainDofs<D> - D> d_omega_t;

  static RotationDerivatives make(const Vec<D>& w) {
    RotationDerivatives r;
    if constexpr (D == 3) {
      const auto dom = rodrigues_derivatives(w);
      for (int i = 0; i < 3; ++i) r.d_omega_t[static_cast<std::size_t>(i)] = dom[static_cast<std::size_t>(i)].transpose();
    } else {
      const double c = std::cos(w(0)), s = std::sin(w(0));
      r.d_omega_t[0] << -s, -c, c, -s;  // (d/dw [[c, s], [-s, c]])^T, rotation_about_y
    }
    return r;
  }
};

template <int D>
RayJacobian<D> ray_jacobian(const GrainMotion<D>& m, const RotationDerivatives<D>& rot, const Ray<D>& lab) {
  RayJacobian<D> r;
  const Vec<D> v = lab.origin - m.u - m.x0;
  // o' = Omega^T (o - u - x0) + x0: do'/du = -Omega^T, so dP/du = -Omega g_o (rows of do_dq)
  r.do_dq.template topRows<D>() = -m.omega;
  r.dd_dq.template topRows<D>().setZero();
  for (int i = 0; i < kGrainDofs<D> - D; ++i) {
    const Mat<D>& dt = rot.d_omega_t[static_cast<std::size_t>(i)];
    r.do_dq.row(D + i) = (dt * v).transpose();         // (dOmega_i^T v) . g_o
    r.dd_dq.row(D + i) = (dt * lab.dir).transpose();   // (dOmega_i^T d) . g_d
  }
  return r;
}

// Central finite differences at the pixel level (the thesis's choice, sec. 2.5): for every
// footprint pixel, the grain's radiological path with q_g +- h_k e_k, h_k = step_g for
// translations and step_g / d_g for rotations (d_g = longest box side), so every dof moves
// the grain's voxels by about step_g.  Unlike the analytic derivative, whose face-crossing
// terms grow like 1 / d'_c on rays nearly parallel to voxel faces (e.g. theta = 0 or 90 deg),
// a secant over a step of the order of a voxel is the derivative of the chord model smoothed
// over that step: the LM model stays valid over the step, which is what the solver needs far
// from the solution.  The footprint is that of q; pixels that only q +- h reaches are left out.
template <int D, class T>
void secant_pixel(const GrainSetView<D, T>& gs, index_t g, const DetectorRow<D>& row, index_t j, int subrays,
                  int n_sub, const double* ps, const VoxelGrid<D>& grid, const GrainMotion<D>& m0,
                  const std::array<GrainMotion<D>, 2 * kGrainDofs<D>>& moved, const double* h,
                  Method method, Eigen::Matrix<double, kGrainDofs<D>, 1>& dp) {
  constexpr int nd = kGrainDofs<D>;
  auto path = [&](const GrainMotion<D>& m, const Ray<D>& lab) {
    ForwardPolicy<T> policy{gs.voxels(g)};
    if (method == Method::joseph) {
      walk_joseph<D>(m.to_reference(lab), grid, policy);
    } else {
      walk_jacobs<D>(m.to_reference(lab), grid, policy);
    }
    return policy.sum;
  };
  if (n_sub == 1) {
    const Ray<D> lab = subray<D>(row, j, 0, subrays);
    for (int k = 0; k < nd; ++k) dp(k) = (path(moved[2 * k], lab) - path(moved[2 * k + 1], lab)) / (2.0 * h[k]);
    return;
  }
  // integrated beam: the pixel value -log(mean_s exp(-P_s)) with this grain's share of each
  // P_s replaced by its perturbed path; the other grains' share is P_s - p0_s
  std::array<double, 2 * nd> acc{};
  const double p_min = *std::min_element(ps, ps + n_sub);
  for (int s = 0; s < n_sub; ++s) {
    const Ray<D> lab = subray<D>(row, j, s, subrays);
    const double others = ps[s] - path(m0, lab);
    for (int k = 0; k < 2 * nd; ++k) acc[static_cast<std::size_t>(k)] += std::exp(-(others + path(moved[k], lab) - p_min));
  }
  for (int k = 0; k < nd; ++k)
    dp(k) = (std::log(acc[static_cast<std::size_t>(2 * k + 1)]) - std::log(acc[static_cast<std::size_t>(2 * k)])) / (2.0 * h[k]);
}

// Jacobian blocks: for grain g, angle a, every pixel of its footprint rectangle in row-major
// order, kGrainDofs values dP/dq_g.  offsets[g] is the first value of grain g.
// Integrated beam (subrays > 1): P = -log(mean_s exp(-P_s)), so dP/dq = sum_s w_s dP_s/dq with
// w_s = exp(-P_s) / sum_s' exp(-P_s'), the P_s being summed over all grains (one projection
// pass provides them); lumped beam: w = 1.
// secant_steps: nullptr for the analytic derivative, else one finite-difference step per grain
// (secant_pixel), 0 meaning the analytic derivative for that grain.
// method: Method::joseph differentiates Joseph's interpolating model, any other the chord model
// (all chord walks give the same paths; the derivative is taken along Jacobs' walk).
template <int D, class T>
void grain_jacobian(const GrainSetView<D, T>& gs, const double* q, const DetectorGeometry<D>& geo, int subrays,
                    const double* secant_steps, std::vector<Footprint>& fp, std::vector<index_t>& offsets,
                    std::vector<double>& values, Method method = Method::jacobs) {
  const bool joseph = method == Method::joseph;
  if (!joseph) method = Method::jacobs;
  constexpr int nd = kGrainDofs<D>;
  const int n_sub = subrays_per_pixel<D>(subrays);
  std::vector<double> paths;
  if (n_sub > 1) {
    const index_t n_pix = geo.n_angles * geo.rows * geo.cols;
    std::vector<T> scratch(static_cast<std::size_t>(n_pix));
    paths.resize(static_cast<std::size_t>(n_pix * n_sub));
    project_grains<D, T>(gs, q, geo, method, subrays, scratch.data(), nullptr, paths.data());
  }
  const auto motions = grain_motions(gs, q);
  fp = grain_footprints(gs, motions, geo, method);
  offsets.assign(static_cast<std::size_t>(gs.n_grains + 1), 0);
  for (index_t g = 0; g < gs.n_grains; ++g) {
    index_t area = 0;
    for (index_t a = 0; a < geo.n_angles; ++a) {
      const Footprint& f = fp[static_cast<std::size_t>(g * geo.n_angles + a)];
      area += (f.row1 - f.row0) * (f.col1 - f.col0);
    }
    offsets[g + 1] = offsets[g] + area * nd;
  }
  values.assign(static_cast<std::size_t>(offsets[gs.n_grains]), 0.0);
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(dynamic, 1)
#endif
  for (index_t g = 0; g < gs.n_grains; ++g) {
    const VoxelGrid<D> grid = gs.grid(g);
    const GrainMotion<D>& m = motions[static_cast<std::size_t>(g)];
    Vec<D> w;
    if constexpr (D == 3) {
      w << q[g * nd + 3], q[g * nd + 4], q[g * nd + 5];
    } else {
      w << q[g * nd + 2], 0.0;
    }
    const RotationDerivatives<D> rot = RotationDerivatives<D>::make(w);
    double* out = values.data() + offsets[g];
    std::array<GrainMotion<D>, 2 * nd> moved;
    std::array<double, nd> h{};
    const bool secant = secant_steps && secant_steps[g] > 0.0;
    if (secant) {
      const double size = (grid.upper_corner - grid.lower).maxCoeff();  // d, as GrainSet.size
      for (int k = 0; k < nd; ++k) {
        h[static_cast<std::size_t>(k)] = k < D ? secant_steps[g] : secant_steps[g] / size;
        std::array<double, nd> qp, qm;
        for (int c = 0; c < nd; ++c) qp[static_cast<std::size_t>(c)] = qm[static_cast<std::size_t>(c)] = q[g * nd + c];
        qp[static_cast<std::size_t>(k)] += h[static_cast<std::size_t>(k)];
        qm[static_cast<std::size_t>(k)] -= h[static_cast<std::size_t>(k)];
        moved[static_cast<std::size_t>(2 * k)] = GrainMotion<D>::from_q(qp.data(), m.x0);
        moved[static_cast<std::size_t>(2 * k + 1)] = GrainMotion<D>::from_q(qm.data(), m.x0);
      }
    }
    for (index_t a = 0; a < geo.n_angles; ++a) {
      const Footprint& f = fp[static_cast<std::size_t>(g * geo.n_angles + a)];
      for (index_t i = f.row0; i < f.row1; ++i) {
        const DetectorRow<D> row(geo, a, i);
        for (index_t j = f.col0; j < f.col1; ++j, out += nd) {
          const double* ps = n_sub > 1 ? paths.data() + ((a * geo.rows + i) * geo.cols + j) * n_sub : nullptr;
          double p_min = 0.0, norm = 1.0;
          if (ps) {
            p_min = *std::min_element(ps, ps + n_sub);
            norm = 0.0;
            for (int s = 0; s < n_sub; ++s) norm += std::exp(-(ps[s] - p_min));
          }
          Eigen::Matrix<double, nd, 1> dp = Eigen::Matrix<double, nd, 1>::Zero();
          if (secant) {
            secant_pixel<D, T>(gs, g, row, j, subrays, n_sub, ps, grid, m, moved, h.data(), method, dp);
            for (int k = 0; k < nd; ++k) out[k] = dp(k);
            continue;
          }
          for (int s = 0; s < n_sub; ++s) {
            const Ray<D> lab = subray<D>(row, j, s, subrays);
            const Ray<D> ref = m.to_reference(lab);
            // dP/do' and dP/dd' from the model's own walk and gradient policy
            const auto add = [&](auto walk, auto policy) {
              if (!walk(ref, grid, policy)) return;
              const RayJacobian<D> rj = ray_jacobian<D>(m, rot, lab);
              const double weight = ps ? std::exp(-(ps[s] - p_min)) / norm : 1.0;
              dp += weight * (rj.do_dq * policy.g_o + rj.dd_dq * policy.g_d);
            };
            if (joseph) {
              add(JosephWalk{}, JosephJacobianPolicy<D, T>{gs.voxels(g)});
            } else {
              add(JacobsWalk{}, JacobianPolicy<D, T>{gs.voxels(g), ref.dir.cwiseInverse()});
            }
          }
          for (int k = 0; k < nd; ++k) out[k] = dp(k);
        }
      }
    }
  }
}

}  // namespace grainlab::tomo
