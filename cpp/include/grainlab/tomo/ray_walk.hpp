// Radiological-path traversals (thesis sec. 2.4, Table 2.1).
//
// Each traversal enumerates the voxels a ray crosses together with the chord length inside
// each one and hands them to a *policy*: `policy(linear_voxel_index, length)`.  The forward
// projector accumulates mu * length, the back-projector scatters value * length, so the
// forward operator and its adjoint are the very same traversal and cannot drift apart
// (the SART system matrix of (2.38) is exactly the forward model).
//
//   * Jacobs (default): incremental plane crossings [Jacobs et al. 1998].  From the entry
//     voxel, the next crossing parameter of each axis is kept; the smallest one is taken and
//     advanced by h_c / |d_c|.  The number of crossings per axis is known from the entry and
//     exit voxels, which makes the loop branch-light and its termination independent of
//     round-off in the crossing parameters.
//   * Siddon (2.25)-(2.29): all plane crossings are computed, merged into one sorted set, and
//     the voxel of each segment is found from its midpoint.  Kept for the Table 2.1 comparison and as an
//     independent check of Jacobs.
//   * Naive (2D, (2.19)-(2.24)): the closed-form chord C(r, alpha) of a square voxel, summed
//     over the voxels of each grid column (or row) that the line can touch.  Its analytic
//     gradient is what the thesis uses to study singularities of the projection model.
//   * Joseph [Joseph 1982]: not a chord model but an interpolating one.  The ray is sampled
//     where it crosses the planes of voxel centres normal to its major axis; in each plane the
//     voxel values are interpolated (bilinear in 3D, linear in 2D, zero beyond the grid) and
//     the sample stands for the ray's length between two planes.  The three chord walks see a
//     voxel image as piecewise constant, so their projection of a moving grain is a staircase
//     in any position the rays barely cross faces of (the rotation axis of a near-parallel
//     beam, sec. 3.3); Joseph's is continuous in the ray's position and direction, with a
//     bounded, piecewise-constant gradient.  Its policies get one call per interpolation
//     corner, `policy(linear_voxel_index, length * weight)`, so forward and adjoint are again
//     one traversal.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "grainlab/tomo/geometry.hpp"

namespace grainlab::tomo {

namespace detail {
// Clamped floor((x - lower) / h).  Truncation equals floor once the argument is known to be
// non-negative, and avoids std::floor, which baseline x86-64 (no SSE4.1) turns into a call.
template <int D>
inline index_t voxel_along(const VoxelGrid<D>& g, int c, double x) {
  const double f = (x - g.lower(c)) * g.inv_h(c);
  if (!(f >= 0.0)) return 0;  // also catches NaN
  if (f >= static_cast<double>(g.n[c])) return g.n[c] - 1;
  return static_cast<index_t>(f);
}
}  // namespace detail

// ---- Jacobs ------------------------------------------------------------------------------
// Returns whether the ray met the grid box.
// Policies with kCrossings = true are also told every voxel face the ray crosses:
// enter(axis, t, first_voxel), cross(axis, t, voxel_before, voxel_after) and
// leave(axis, t, last_voxel), axis -1 meaning the ray's own end (source or detector).  That is
// all the analytic Jacobian needs: P = sum_k mu_k (t_{k+1} - t_k) changes with the ray only
// through the crossing parameters t_k, each weighted by the attenuation jump at its face.
template <int D, class Policy>
inline bool walk_jacobs(const Ray<D>& ray, const VoxelGrid<D>& g, Policy& policy) {
  const Vec<D> inv_d = ray.dir.cwiseInverse();
  double t0 = ray.t_lo, t1 = ray.t_hi;
  int entry_axis = -1, exit_axis = -1;
  if constexpr (Policy::kCrossings) {
    if (!clip_to_box_inv<D>(ray.origin, ray.dir, inv_d, g.lower, g.upper(), t0, t1, &entry_axis, &exit_axis))
      return false;
  } else {
    if (!clip_to_box_inv<D>(ray.origin, ray.dir, inv_d, g.lower, g.upper(), t0, t1)) return false;
  }

  std::array<double, D> t_next, dt;
  std::array<index_t, D> step, remaining;
  index_t lin = 0;
  for (int c = 0; c < D; ++c) {
    const double d = ray.dir(c);
    // Entry and exit voxels are found by clamped floors; a ray entering exactly on an inner
    // plane then produces one zero-length segment, which is harmless.
    const index_t i_in = detail::voxel_along(g, c, ray.origin(c) + t0 * d);
    const index_t i_out = detail::voxel_along(g, c, ray.origin(c) + t1 * d);
    lin += i_in * g.stride[c];
    if (d > 0.0) {
      step[c] = g.stride[c];
      remaining[c] = i_out - i_in;
      t_next[c] = (g.lower(c) + static_cast<double>(i_in + 1) * g.h(c) - ray.origin(c)) * inv_d(c);
      dt[c] = g.h(c) * inv_d(c);
    } else if (d < 0.0) {
      step[c] = -g.stride[c];
      remaining[c] = i_in - i_out;
      t_next[c] = (g.lower(c) + static_cast<double>(i_in) * g.h(c) - ray.origin(c)) * inv_d(c);
      dt[c] = -g.h(c) * inv_d(c);
    } else {
      step[c] = 0;
      remaining[c] = 0;
      dt[c] = 0.0;
    }
    if (remaining[c] <= 0) {
      remaining[c] = 0;
      t_next[c] = kInf;
    }
  }

  // The crossing parameters live in scalars, not an array indexed by the chosen axis: an
  // indexed store followed by a dependent load would put store-to-load forwarding on the
  // loop-carried path of every voxel.  In 3D the axes are taken in the order major (largest
  // |d_c|), then the other two, and the earlier of the two minor crossings is kept up to date,
  // so the common step -- crossing a plane of the major axis -- costs one predictable compare.
  if constexpr (Policy::kCrossings) policy.enter(entry_axis, t0, lin);
  double t = t0;
  if constexpr (D == 3) {
    const Vec<3> ad = ray.dir.cwiseAbs();
    const int m = (ad(0) >= ad(1)) ? (ad(0) >= ad(2) ? 0 : 2) : (ad(1) >= ad(2) ? 1 : 2);
    const int a = (m + 1) % 3, b = (m + 2) % 3;
    double tm = t_next[m], ta = t_next[a], tb = t_next[b];
    index_t rm = remaining[m], ra = remaining[a], rb = remaining[b];
    const double dtm = dt[m], dta = dt[a], dtb = dt[b];
    const index_t sm = step[m], sa = step[a], sb = step[b];
    double t_minor = std::min(ta, tb);
    for (index_t k = rm + ra + rb; k > 0; --k) {
      if (tm <= t_minor) {
        policy(lin, tm - t);
        if constexpr (Policy::kCrossings) policy.cross(m, tm, lin, lin + sm);
        t = tm;
        lin += sm;
        tm = (--rm == 0) ? kInf : tm + dtm;
      } else if (ta <= tb) {
        policy(lin, ta - t);
        if constexpr (Policy::kCrossings) policy.cross(a, ta, lin, lin + sa);
        t = ta;
        lin += sa;
        ta = (--ra == 0) ? kInf : ta + dta;
        t_minor = std::min(ta, tb);
      } else {
        policy(lin, tb - t);
        if constexpr (Policy::kCrossings) policy.cross(b, tb, lin, lin + sb);
        t = tb;
        lin += sb;
        tb = (--rb == 0) ? kInf : tb + dtb;
        t_minor = std::min(ta, tb);
      }
    }
  } else {
    double tx = t_next[0], ty = t_next[1];
    index_t rx = remaining[0], ry = remaining[1];
    const double dtx = dt[0], dty = dt[1];
    const index_t sx = step[0], sy = step[1];
    for (index_t k = rx + ry; k > 0; --k) {
      if (tx <= ty) {
        policy(lin, tx - t);
        if constexpr (Policy::kCrossings) policy.cross(0, tx, lin, lin + sx);
        t = tx;
        lin += sx;
        tx = (--rx == 0) ? kInf : tx + dtx;
      } else {
        policy(lin, ty - t);
        if constexpr (Policy::kCrossings) policy.cross(1, ty, lin, lin + sy);
        t = ty;
        lin += sy;
        ty = (--ry == 0) ? kInf : ty + dty;
      }
    }
  }
  policy(lin, t1 - t);
  if constexpr (Policy::kCrossings) policy.leave(exit_axis, t1, lin);
  return true;
}

// ---- Siddon ------------------------------------------------------------------------------
template <int D, class Policy>
inline bool walk_siddon(const Ray<D>& ray, const VoxelGrid<D>& g, Policy& policy,
                        std::vector<double>& alphas) {
  double t0 = ray.t_lo, t1 = ray.t_hi;
  if (!clip_to_box<D>(ray.origin, ray.dir, g.lower, g.upper(), t0, t1)) return false;
  // The crossings of the planes X_k = lower + k h of each axis (2.26)-(2.27) strictly inside
  // (t0, t1) form an arithmetic progression in t; Siddon merges the D sorted sets.
  std::array<double, D> first, delta;
  std::array<index_t, D> count;
  for (int c = 0; c < D; ++c) {
    count[c] = 0;
    const double d = ray.dir(c);
    if (d == 0.0) continue;
    const double xa = ray.origin(c) + t0 * d, xb = ray.origin(c) + t1 * d;
    const double lo = std::min(xa, xb), hi = std::max(xa, xb);
    index_t k0 = static_cast<index_t>(std::floor((lo - g.lower(c)) * g.inv_h(c))) + 1;
    index_t k1 = static_cast<index_t>(std::ceil((hi - g.lower(c)) * g.inv_h(c))) - 1;
    k0 = std::max<index_t>(k0, 1);
    k1 = std::min<index_t>(k1, g.n[c] - 1);
    if (k1 < k0) continue;
    const double inv = 1.0 / d;
    count[c] = k1 - k0 + 1;
    const index_t k_first = d > 0.0 ? k0 : k1;
    first[c] = (g.lower(c) + static_cast<double>(k_first) * g.h(c) - ray.origin(c)) * inv;
    delta[c] = g.h(c) * std::abs(inv);
  }
  alphas.clear();
  alphas.push_back(t0);
  std::array<index_t, D> taken{};
  for (;;) {
    int c_best = -1;
    double a_best = kInf;
    for (int c = 0; c < D; ++c) {
      if (taken[c] == count[c]) continue;
      const double a = first[c] + static_cast<double>(taken[c]) * delta[c];
      if (a < a_best) {
        a_best = a;
        c_best = c;
      }
    }
    if (c_best < 0) break;
    ++taken[c_best];
    if (a_best > t0 && a_best < t1) alphas.push_back(a_best);
  }
  alphas.push_back(t1);
  for (std::size_t s = 0; s + 1 < alphas.size(); ++s) {
    const double len = alphas[s + 1] - alphas[s];
    if (len <= 0.0) continue;
    const double tm = 0.5 * (alphas[s] + alphas[s + 1]);  // midpoint voxel search (2.29)
    index_t lin = 0;
    for (int c = 0; c < D; ++c) lin += detail::voxel_along(g, c, ray.origin(c) + tm * ray.dir(c)) * g.stride[c];
    policy(lin, len);
  }
  return true;
}

// ---- Naive chord (2D) --------------------------------------------------------------------
struct Chord {
  double value;       // C(r, alpha), eq. (2.19)
  double d_r;         // dC/dr
  double d_alpha;     // dC/dalpha
};

// Chord of a square voxel of side l cut by a line at distance r >= 0 from the voxel centre
// and at angle alpha to the grid's x axis, eqs. (2.19)-(2.22).  alpha is folded into
// [0, pi/2) by the square's pi/2 rotational symmetry; beta (2.22) uses its diagonal symmetry.
// The derivatives are one-sided where C is not differentiable (r = r_m, r = r_M and
// alpha = pi/4 (mod pi/2), the kinks discussed in sec. 2.4/2.5): the branch selected by the
// strict inequalities below is differentiated.
// The alpha-dependent part of (2.19)-(2.22), computed once per ray.
struct SquareChord {
  double l, sign, cb, sb, r_max, r_min;

  SquareChord(double alpha, double side) : l(side) {
    constexpr double kQuarter = 0.78539816339744830962;  // pi/4
    constexpr double kHalf = 1.57079632679489661923;     // pi/2
    double a = std::fmod(alpha, kHalf);
    if (a < 0.0) a += kHalf;
    sign = (a < kQuarter) ? 1.0 : -1.0;  // d beta / d alpha
    const double beta = kQuarter - std::abs(kQuarter - a);
    cb = std::cos(beta);
    sb = std::sin(beta);
    r_max = 0.5 * l * (cb + sb);  // (2.20)
    r_min = 0.5 * l * (cb - sb);  // (2.21)
  }

  double value(double r) const {
    if (r >= r_max) return 0.0;
    if (r < r_min) return l / cb;
    return (r_max - r) / (cb * sb);
  }

  Chord with_gradient(double r) const {
    if (r >= r_max) return {0.0, 0.0, 0.0};
    if (r < r_min) return {l / cb, 0.0, sign * l * sb / (cb * cb)};  // C = l / cos(beta)
    const double cs = cb * sb;
    const double d_rmax = 0.5 * l * (cb - sb);  // d r_M / d beta
    const double d_cs = cb * cb - sb * sb;      // d (cos sin) / d beta
    const double d_beta = (d_rmax * cs - (r_max - r) * d_cs) / (cs * cs);
    return {(r_max - r) / cs, -1.0 / cs, sign * d_beta};
  }
};

inline Chord chord_2d(double r, double alpha, double l) { return SquareChord(alpha, l).with_gradient(r); }

template <class Policy>
inline bool walk_naive(const Ray<2>& ray, const VoxelGrid<2>& g, Policy& policy) {
  double t0 = ray.t_lo, t1 = ray.t_hi;
  if (!clip_to_box<2>(ray.origin, ray.dir, g.lower, g.upper(), t0, t1)) return false;
  const double l = g.h(0);
  const Vec<2> nrm(-ray.dir(1), ray.dir(0));  // unit normal of the line
  const SquareChord chord(std::atan2(std::abs(ray.dir(1)), std::abs(ray.dir(0))), l);
  // Sweep the grid lines along the axis the ray is most aligned with ("major"); in each line
  // the ray can only touch the voxels spanned by its extent across that line.
  const int major = std::abs(ray.dir(0)) >= std::abs(ray.dir(1)) ? 0 : 1;
  const int minor = 1 - major;
  const double xa = ray.origin(major) + t0 * ray.dir(major);
  const double xb = ray.origin(major) + t1 * ray.dir(major);
  const index_t i_lo = detail::voxel_along(g, major, std::min(xa, xb));
  const index_t i_hi = detail::voxel_along(g, major, std::max(xa, xb));
  {
    // A line that stays in one row of voxels along the minor axis -- grid-aligned lines in
    // particular -- is handled directly: (2.19) is 0/0 for a line on a voxel face (r = r_M =
    // l/2, beta = 0) and ill-conditioned near it.  The row is the floor of the minor
    // coordinate, the convention of the other walks; each chord is the column width / |d_major|.
    const double za = ray.origin(minor) + t0 * ray.dir(minor);
    const double zb = ray.origin(minor) + t1 * ray.dir(minor);
    const index_t k = detail::voxel_along(g, minor, za);
    if (k == detail::voxel_along(g, minor, zb)) {
      const double inv = 1.0 / std::abs(ray.dir(major));
      for (index_t i = i_lo; i <= i_hi; ++i) {
        const double x_lo = std::max(std::min(xa, xb), g.lower(major) + static_cast<double>(i) * l);
        const double x_hi = std::min(std::max(xa, xb), g.lower(major) + static_cast<double>(i + 1) * l);
        if (x_hi > x_lo) policy(i * g.stride[major] + k * g.stride[minor], (x_hi - x_lo) * inv);
      }
      return true;
    }
  }
  const double slope = ray.dir(minor) / ray.dir(major);
  for (index_t i = i_lo; i <= i_hi; ++i) {
    const double x_lo = std::max(std::min(xa, xb), g.lower(major) + static_cast<double>(i) * l);
    const double x_hi = std::min(std::max(xa, xb), g.lower(major) + static_cast<double>(i + 1) * l);
    const double za = ray.origin(minor) + (x_lo - ray.origin(major)) * slope;
    const double zb = ray.origin(minor) + (x_hi - ray.origin(major)) * slope;
    const index_t k_lo = detail::voxel_along(g, minor, std::min(za, zb));
    const index_t k_hi = detail::voxel_along(g, minor, std::max(za, zb));
    for (index_t k = k_lo; k <= k_hi; ++k) {
      Vec<2> centre;
      centre(major) = g.lower(major) + (static_cast<double>(i) + 0.5) * l;
      centre(minor) = g.lower(minor) + (static_cast<double>(k) + 0.5) * l;
      const double r = std::abs(nrm.dot(centre - ray.origin));  // (2.23)
      const double c = chord.value(r);
      if (c > 0.0) policy(i * g.stride[major] + k * g.stride[minor], c);
    }
  }
  return true;
}

// ---- Joseph ------------------------------------------------------------------------------
// One sample of the Joseph walk, for policies that need the interpolant's gradient
// (kGradient): its corners' linear indices and weights, and the derivative of each weight with
// respect to the sample point (zero along the major axis, in which the sample plane is fixed).
template <int D>
struct JosephSample {
  static constexpr int kCorners = 1 << (D - 1);
  int count = 0;  // corners inside the grid
  std::array<index_t, kCorners> voxel;
  std::array<double, kCorners> weight;
  std::array<Vec<D>, kCorners> d_weight;
};

// One Joseph sweep along the sample axis m (planes of voxel centres normal to m), each sample's
// length multiplied by `scale` (the axis weight of walk_joseph; gradient policies get 1 and are
// combined there).  Returns whether the ray met the interpolant's support (the grid box widened
// by half a voxel, where the interpolated value of the outer voxels falls to zero).
// Gradient policies (kGradient = true) receive sample(t, JosephSample) per plane and then
// finish(sample_axis, plane_length, dir, inv_h); the others policy(voxel, length) per corner.
// In 3D the interior planes of a gradient sweep call bilinear(t, base, s0, s1, f0, f1) instead.
template <int D, class Policy>
inline bool walk_joseph_along(const Ray<D>& ray, const VoxelGrid<D>& g, int m, double scale, Policy& policy) {
  constexpr int kMinor = D - 1;
  constexpr int kCorners = JosephSample<D>::kCorners;
  const double dm = ray.dir(m);
  if (dm == 0.0) return false;
  double t0 = ray.t_lo, t1 = ray.t_hi;
  if (!clip_to_box<D>(ray.origin, ray.dir, g.lower - 0.5 * g.h, g.upper() + 0.5 * g.h, t0, t1)) return false;
  // planes x_m = centre_m(0) + k h_m inside [t0, t1]
  const Vec<D> centre0 = g.lower + 0.5 * g.h;
  double ka = (ray.origin(m) + t0 * dm - centre0(m)) * g.inv_h(m);
  double kb = (ray.origin(m) + t1 * dm - centre0(m)) * g.inv_h(m);
  if (ka > kb) std::swap(ka, kb);
  const index_t k_lo = std::max<index_t>(0, static_cast<index_t>(std::ceil(ka)));
  const index_t k_hi = std::min<index_t>(g.n[m] - 1, static_cast<index_t>(std::floor(kb)));
  const double length = scale * g.h(m) / std::abs(dm);
  // plane k: t_k = t_first + k dt, and minor coordinate e in voxel units u_e(k) = a_e + b_e k
  const double dt = g.h(m) / dm;
  const double t_first = (centre0(m) - ray.origin(m)) / dm;
  std::array<int, kMinor> minor;
  std::array<double, kMinor> ua, ub;
  std::array<index_t, kMinor> stride, n_minor;
  for (int c = 0, e = 0; c < D; ++c) {
    if (c == m) continue;
    minor[e] = c;
    ua[e] = (ray.origin(c) + t_first * ray.dir(c) - centre0(c)) * g.inv_h(c);
    ub[e] = dt * ray.dir(c) * g.inv_h(c);
    stride[e] = g.stride[c];
    n_minor[e] = g.n[c];
    ++e;
  }
  // Interior planes -- every corner inside the grid (0 <= u_e <= n_e - 1) -- take the fast path
  // without per-corner tests.  The range is found in floating point, so a plane at its ends may
  // sit a round-off outside; clamping the lower index keeps it in the grid, and the weights
  // then differ from the exact ones by round-off only.
  index_t in_lo = k_lo, in_hi = k_hi;
  for (int e = 0; e < kMinor; ++e) {
    if (n_minor[e] < 2) {
      in_lo = k_hi + 1;
      break;
    }
    const double hi = static_cast<double>(n_minor[e] - 1);
    if (ub[e] == 0.0) {
      if (!(ua[e] >= 0.0 && ua[e] <= hi)) in_lo = k_hi + 1;
      continue;
    }
    double ka_e = (0.0 - ua[e]) / ub[e], kb_e = (hi - ua[e]) / ub[e];
    if (ka_e > kb_e) std::swap(ka_e, kb_e);
    // clamped to the plane range first: the bounds of a ray almost parallel to the planes of
    // this axis can be huge
    const double k_max = static_cast<double>(g.n[m]);
    in_lo = std::max<index_t>(in_lo, static_cast<index_t>(std::ceil(std::clamp(ka_e, -1.0, k_max))));
    in_hi = std::min<index_t>(in_hi, static_cast<index_t>(std::floor(std::clamp(kb_e, -1.0, k_max))));
  }
  if (in_lo > in_hi) {
    in_lo = k_hi + 1;
    in_hi = k_hi;
  }

  JosephSample<D> sample;
  // Corner weights and (gradient policies) their derivatives from the per-axis fractions.
  auto emit = [&](double t, index_t base, const std::array<double, kMinor>& f,
                  const std::array<bool, 2 * kMinor>& valid) {
    sample.count = 0;
    for (int corner = 0; corner < kCorners; ++corner) {
      index_t lin = base;
      double w = 1.0;
      bool ok = true;
      for (int e = 0; e < kMinor; ++e) {
        const int bit = (corner >> e) & 1;
        ok = ok && valid[static_cast<std::size_t>(2 * e + bit)];
        lin += bit * stride[e];
        w *= bit ? f[e] : 1.0 - f[e];
      }
      if (!ok) continue;
      if constexpr (Policy::kGradient) {
        Vec<D> dw = Vec<D>::Zero();
        for (int e = 0; e < kMinor; ++e) {
          double other = 1.0;  // product of the other axes' weights
          for (int e2 = 0; e2 < kMinor; ++e2)
            if (e2 != e) other *= ((corner >> e2) & 1) ? f[e2] : 1.0 - f[e2];
          dw(minor[e]) = (((corner >> e) & 1) ? 1.0 : -1.0) * g.inv_h(minor[e]) * other;
        }
        const std::size_t n = static_cast<std::size_t>(sample.count++);
        sample.voxel[n] = lin;
        sample.weight[n] = w;
        sample.d_weight[n] = dw;
      } else {
        policy(lin, length * w);
      }
    }
    if constexpr (Policy::kGradient) policy.sample(t, sample);
  };
  // Planes near the grid's sides: corners outside the grid are skipped (zero beyond the grid).
  auto checked = [&](index_t k) {
    std::array<double, kMinor> f;
    std::array<bool, 2 * kMinor> valid;
    index_t base = k * g.stride[m];
    for (int e = 0; e < kMinor; ++e) {
      const double u = ua[e] + ub[e] * static_cast<double>(k);
      if (!(u >= -1.0) || !(u < static_cast<double>(n_minor[e]))) return;  // outside the support
      // truncation is floor for u + 1 >= 0, without a libm call on baseline x86-64
      const index_t i = static_cast<index_t>(u + 1.0) - 1;
      f[e] = u - static_cast<double>(i);
      valid[static_cast<std::size_t>(2 * e)] = i >= 0;
      valid[static_cast<std::size_t>(2 * e + 1)] = i + 1 < n_minor[e];
      base += i * stride[e];
    }
    emit(t_first + dt * static_cast<double>(k), base, f, valid);
  };
  for (index_t k = k_lo; k < in_lo && k <= k_hi; ++k) checked(k);
  std::array<bool, 2 * kMinor> all_valid;
  all_valid.fill(true);
  if constexpr (D == 3) {
    // the bulk of the work: interior bilinear samples, written out.  Gradient policies read the
    // four corners themselves and accumulate the interpolant's value and gradient
    // (JosephJacobianPolicy::bilinear); the others get one call per corner.
    const index_t s0 = stride[0], s1 = stride[1], sm = g.stride[m];
    const index_t n0 = n_minor[0] - 2, n1 = n_minor[1] - 2;
    for (index_t k = in_lo; k <= in_hi; ++k) {
      const double kd = static_cast<double>(k);
      const double u0 = ua[0] + ub[0] * kd, u1 = ua[1] + ub[1] * kd;
      const index_t i0 = std::min(std::max(static_cast<index_t>(u0), index_t{0}), n0);
      const index_t i1 = std::min(std::max(static_cast<index_t>(u1), index_t{0}), n1);
      const double f0 = u0 - static_cast<double>(i0), f1 = u1 - static_cast<double>(i1);
      const index_t base = k * sm + i0 * s0 + i1 * s1;
      if constexpr (Policy::kGradient) {
        policy.bilinear(t_first + dt * kd, base, s0, s1, f0, f1);
      } else {
        const double l0 = length * (1.0 - f0), l1 = length * f0;
        policy(base, l0 * (1.0 - f1));
        policy(base + s0, l1 * (1.0 - f1));
        policy(base + s1, l0 * f1);
        policy(base + s0 + s1, l1 * f1);
      }
    }
    in_lo = in_hi + 1;  // done
  }
  for (index_t k = in_lo; k <= in_hi; ++k) {
    std::array<double, kMinor> f;
    index_t base = k * g.stride[m];
    for (int e = 0; e < kMinor; ++e) {
      const double u = ua[e] + ub[e] * static_cast<double>(k);
      const index_t i = std::clamp<index_t>(static_cast<index_t>(u), 0, n_minor[e] - 2);
      f[e] = u - static_cast<double>(i);
      base += i * stride[e];
    }
    emit(t_first + dt * static_cast<double>(k), base, f, all_valid);
  }
  for (index_t k = std::max(in_hi + 1, in_lo); k <= k_hi; ++k) checked(k);
  if constexpr (Policy::kGradient) policy.finish(m, length, ray.dir, g.inv_h);
  return true;
}

// Weights of the sample axes (see walk_joseph) and, for gradient policies, their derivatives
// with respect to the ray direction.  Axis c gets s(x_c), x_c = (rho_c - rho0) / (1 - rho0),
// rho_c = |d_c| / max |d|, with s the smoothstep 3x^2 - 2x^3 clamped to [0, 1], normalised
// to sum 1.  s(1) = 1 for the largest component, s'(0) = s'(1) = 0: the weights are
// continuously differentiable in d, also where the largest component changes.
template <int D>
struct JosephAxisWeights {
  // Below this ratio to the largest component an axis takes no part: the axes blend for rays
  // within ~3 degrees of a diagonal (tan 42 deg = 0.9).
  static constexpr double kRho0 = 0.9;
  std::size_t count = 0;             // axes with a non-zero weight, listed first
  std::array<int, D> axis{};
  std::array<double, D> weight{};
  std::array<Vec<D>, D> d_weight{};  // d weight / d dir

  static JosephAxisWeights make(const Vec<D>& d, bool with_derivatives) {
    JosephAxisWeights out;
    int big = 0;
    for (int c = 1; c < D; ++c)
      if (std::abs(d(c)) > std::abs(d(big))) big = c;
    const double d_big = std::abs(d(big));
    if (d_big == 0.0) return out;
    std::array<double, D> raw{};
    std::array<Vec<D>, D> d_raw{};
    double total = 0.0;
    Vec<D> d_total = Vec<D>::Zero();
    for (int c = 0; c < D; ++c) {
      const double x = (std::abs(d(c)) / d_big - kRho0) / (1.0 - kRho0);
      if (!(x > 0.0)) continue;
      const double xc = std::min(x, 1.0);
      const std::size_t n = out.count++;
      out.axis[n] = c;
      raw[n] = xc * xc * (3.0 - 2.0 * xc);
      d_raw[n].setZero();
      if (with_derivatives && c != big && x < 1.0) {
        // rho_c = |d_c| / |d_big|: d rho_c = sign(d_c) dd_c / |d_big| - |d_c| sign(d_big) dd_big / d_big^2
        const double ds_dx = 6.0 * xc * (1.0 - xc) / (1.0 - kRho0);
        d_raw[n](c) = ds_dx * std::copysign(1.0, d(c)) / d_big;
        d_raw[n](big) = -ds_dx * std::abs(d(c)) * std::copysign(1.0, d(big)) / (d_big * d_big);
      }
      total += raw[n];
      d_total += d_raw[n];
    }
    for (std::size_t n = 0; n < out.count; ++n) {
      out.weight[n] = raw[n] / total;
      if (with_derivatives) out.d_weight[n] = (d_raw[n] - out.weight[n] * d_total) / total;
    }
    return out;
  }
};

// Joseph's model.  The classic method samples along the ray's major axis, which jumps where
// two components of the direction swap size -- and with it the projection, by the difference of
// the two interpolations: a grain rotating under a ray near a diagonal (every 45-degree view)
// then has a discontinuous P(q), where Gauss-Newton stalls.  Here rays near a diagonal are
// sampled along each competing axis and the sweeps averaged with the smooth weights of
// JosephAxisWeights, so P is continuous (and C1 through the weights) in the ray's direction;
// away from diagonals it is the classic sweep.  Gradient policies get one sweep per axis on
// copies of themselves and combine them with policy.blend(parts, weights).
template <int D, class Policy>
inline bool walk_joseph(const Ray<D>& ray, const VoxelGrid<D>& g, Policy& policy) {
  const auto w = JosephAxisWeights<D>::make(ray.dir, Policy::kGradient);
  if (w.count == 0) return false;
  if (w.count == 1) return walk_joseph_along<D>(ray, g, w.axis[0], 1.0, policy);
  bool met = false;
  if constexpr (Policy::kGradient) {
    std::array<Policy, D> parts;
    parts.fill(policy);
    for (std::size_t n = 0; n < w.count; ++n) met = walk_joseph_along<D>(ray, g, w.axis[n], 1.0, parts[n]) || met;
    if (met) policy.blend(parts, w);
  } else {
    for (std::size_t n = 0; n < w.count; ++n) met = walk_joseph_along<D>(ray, g, w.axis[n], w.weight[n], policy) || met;
  }
  return met;
}

// ---- Method selection --------------------------------------------------------------------
// Small function objects so projector loops are templated on the traversal; each thread owns
// one (Siddon keeps its crossing buffer there).
// Each returns whether the ray met the grid box.
struct JacobsWalk {
  template <int D, class Policy>
  bool operator()(const Ray<D>& r, const VoxelGrid<D>& g, Policy& p) { return walk_jacobs<D>(r, g, p); }
};

struct SiddonWalk {
  std::vector<double> alphas;
  template <int D, class Policy>
  bool operator()(const Ray<D>& r, const VoxelGrid<D>& g, Policy& p) { return walk_siddon<D>(r, g, p, alphas); }
};

struct NaiveWalk {
  template <int D, class Policy>
  bool operator()(const Ray<D>& r, const VoxelGrid<D>& g, Policy& p) {
    if constexpr (D == 2) {
      return walk_naive(r, g, p);
    } else {
      throw std::invalid_argument("the naive chord algorithm is 2D only");
    }
  }
};

struct JosephWalk {
  template <int D, class Policy>
  bool operator()(const Ray<D>& r, const VoxelGrid<D>& g, Policy& p) { return walk_joseph<D>(r, g, p); }
};

enum class Method { jacobs, siddon, naive, joseph };

// Calls f(walk) with the traversal object for `method`, so callers write their loop once.
template <class F>
inline void with_walk(Method method, F&& f) {
  switch (method) {
    case Method::jacobs: f(JacobsWalk{}); break;
    case Method::siddon: f(SiddonWalk{}); break;
    case Method::naive: f(NaiveWalk{}); break;
    case Method::joseph: f(JosephWalk{}); break;
  }
}

// ---- Policies ----------------------------------------------------------------------------
template <class T>
struct ForwardPolicy {
  static constexpr bool kCrossings = false;
  static constexpr bool kGradient = false;
  const T* mu;
  double sum = 0.0;
  void operator()(index_t voxel, double length) { sum += static_cast<double>(mu[voxel]) * length; }
};

struct AdjointPolicy {
  static constexpr bool kCrossings = false;
  static constexpr bool kGradient = false;
  double* out;
  double value = 0.0;
  void operator()(index_t voxel, double length) { out[voxel] += value * length; }
};

}  // namespace grainlab::tomo
