// Voxel grids, detectors and rays in the sample frame (thesis sec. 2.3-2.4).
//
// A grid stores voxels with x fastest: the NumPy array [z, y, x] (3D) or [z, x] (2D) is read
// with axis 0 of the kernel = x.  Points are (x, y, z) in 3D and (x, z) in 2D.  The detector
// is described per angle by vectors already expressed in the sample frame (Python applies
// R_theta^T, eq. (2.8)), so ideal and calibrated geometries use the same kernels.
#pragma once

#include <array>
#include <cmath>

#include "grainlab/common/types.hpp"

namespace grainlab::tomo {

template <int D>
struct VoxelGrid {
  std::array<index_t, D> n{};       // voxels per axis, axis 0 = x
  std::array<index_t, D> stride{};  // linear-index step per axis (x fastest)
  Vec<D> h;                         // voxel size per axis
  Vec<D> inv_h;                     // 1 / h, so per-ray set-up multiplies instead of dividing
  Vec<D> lower;                     // lower corner of the grid box
  Vec<D> upper_corner;              // upper corner (lower + n h), kept to spare per-ray work

  // n_xyz: voxel counts in (x, [y,] z) order; first_centre: centre of voxel 0.
  static VoxelGrid make(const index_t* n_xyz, const double* h_xyz, const double* first_centre) {
    VoxelGrid g;
    index_t s = 1;
    for (int c = 0; c < D; ++c) {
      g.n[c] = n_xyz[c];
      g.stride[c] = s;
      s *= n_xyz[c];
      g.h(c) = h_xyz[c];
      g.inv_h(c) = 1.0 / h_xyz[c];
      g.lower(c) = first_centre[c] - 0.5 * h_xyz[c];
      g.upper_corner(c) = g.lower(c) + static_cast<double>(n_xyz[c]) * h_xyz[c];
    }
    return g;
  }
  index_t size() const {
    index_t s = 1;
    for (int c = 0; c < D; ++c) s *= n[c];
    return s;
  }
  const Vec<D>& upper() const { return upper_corner; }
};

// origin + t * dir for t in [t_lo, t_hi]; dir is a unit vector so t is arc length and the
// radiological path is a plain sum of mu times segment lengths (2.17).
template <int D>
struct Ray {
  Vec<D> origin;
  Vec<D> dir;
  double t_lo;
  double t_hi;
};

template <int D>
struct DetectorGeometry {
  bool cone = false;          // cone/fan beam (point source) or parallel beam
  index_t n_angles = 0;
  index_t rows = 1;           // 1 in 2D
  index_t cols = 0;
  const double* source_or_direction = nullptr;  // n_angles x D
  const double* det_center = nullptr;           // n_angles x D
  const double* det_u = nullptr;                // n_angles x D, column step
  const double* det_v = nullptr;                // n_angles x D, row step (3D only)

  Vec<D> vec(const double* base, index_t a) const {
    return Eigen::Map<const Vec<D>>(base + a * D);
  }

  // Detector point at fractional pixel indices (row, col); pixel (i, j) is centred at
  // det_center + (j - (cols-1)/2) det_u + (i - (rows-1)/2) det_v.
  Vec<D> pixel_point(index_t a, double row, double col) const {
    Vec<D> p = vec(det_center, a) + (col - 0.5 * static_cast<double>(cols - 1)) * vec(det_u, a);
    if constexpr (D == 3) p += (row - 0.5 * static_cast<double>(rows - 1)) * vec(det_v, a);
    return p;
  }

  // Unit normal of the detector line/plane.
  Vec<D> normal(index_t a) const {
    Vec<D> nrm;
    if constexpr (D == 3) {
      nrm = Vec<3>(vec(det_u, a)).cross(Vec<3>(vec(det_v, a)));
    } else {
      const Vec<2> u = vec(det_u, a);
      nrm << -u(1), u(0);
    }
    return nrm.normalized();
  }

  // Fractional (row, col) of a detector point p (inverse of pixel_point); det_u and det_v
  // need not be orthogonal, so solve the 2 x 2 Gram system.
  void point_to_pixel(index_t a, const Vec<D>& p, double& row, double& col) const {
    const Vec<D> u = vec(det_u, a);
    const Vec<D> w = p - vec(det_center, a);
    if constexpr (D == 3) {
      const Vec<D> v = vec(det_v, a);
      const double uu = u.dot(u), uv = u.dot(v), vv = v.dot(v);
      const double wu = w.dot(u), wv = w.dot(v);
      const double det = uu * vv - uv * uv;
      col = (wu * vv - wv * uv) / det + 0.5 * static_cast<double>(cols - 1);
      row = (wv * uu - wu * uv) / det + 0.5 * static_cast<double>(rows - 1);
    } else {
      col = w.dot(u) / u.dot(u) + 0.5 * static_cast<double>(cols - 1);
      row = 0.0;
    }
  }
};

// The rays of one detector row at one angle: the per-angle vectors are read once per row
// rather than once per ray.  Parallel beam: the full line through the pixel.  Cone beam: the
// segment from the source to the pixel (the detector bounds the physical ray).
template <int D>
struct DetectorRow {
  bool cone;
  Vec<D> first;  // pixel (i, 0) of this row
  Vec<D> u;      // column step
  Vec<D> v;      // row step (zero in 2D)
  Vec<D> source_or_direction;

  DetectorRow(const DetectorGeometry<D>& geo, index_t a, index_t i)
      : cone(geo.cone), u(geo.vec(geo.det_u, a)), source_or_direction(geo.vec(geo.source_or_direction, a)) {
    first = geo.pixel_point(a, static_cast<double>(i), 0.0);
    if constexpr (D == 3) {
      v = geo.vec(geo.det_v, a);
    } else {
      v.setZero();
    }
  }

  // Ray through fractional column `col`, shifted by `drow` rows.
  Ray<D> ray(double col, double drow = 0.0) const {
    const Vec<D> p = first + col * u + drow * v;
    if (cone) {
      const Vec<D> w = p - source_or_direction;
      const double len = w.norm();
      return Ray<D>{source_or_direction, w * (1.0 / len), 0.0, len};
    }
    return Ray<D>{p, source_or_direction, -kInf, kInf};
  }
};

// Slab clipping of the ray's [t_lo, t_hi] to an axis-aligned box, given 1/d per component
// (inf where d is 0).  A zero component means the ray runs inside or outside that slab for
// all t.  entry_axis / exit_axis (optional) receive the axis of the box face where the clipped ray
// starts / ends, or -1 where it starts / ends at its own t_lo / t_hi (source, detector).
template <int D>
inline bool clip_to_box_inv(const Vec<D>& o, const Vec<D>& d, const Vec<D>& inv_d, const Vec<D>& lo,
                            const Vec<D>& hi, double& t0, double& t1, int* entry_axis = nullptr,
                            int* exit_axis = nullptr) {
  if (entry_axis) *entry_axis = -1;
  if (exit_axis) *exit_axis = -1;
  for (int c = 0; c < D; ++c) {
    if (d(c) != 0.0) {
      const double inv = inv_d(c);
      double ta = (lo(c) - o(c)) * inv;
      double tb = (hi(c) - o(c)) * inv;
      if (ta > tb) std::swap(ta, tb);
      if (ta > t0) {
        t0 = ta;
        if (entry_axis) *entry_axis = c;
      }
      if (tb < t1) {
        t1 = tb;
        if (exit_axis) *exit_axis = c;
      }
    } else if (o(c) < lo(c) || o(c) >= hi(c)) {
      // Half-open box, like the voxels: a line running exactly along the upper face belongs
      // to the (absent) next voxel, one along the lower face to the first voxel.
      return false;
    }
  }
  return t1 > t0;
}

template <int D>
inline bool clip_to_box(const Vec<D>& o, const Vec<D>& d, const Vec<D>& lo, const Vec<D>& hi,
                        double& t0, double& t1) {
  return clip_to_box_inv<D>(o, d, d.cwiseInverse(), lo, hi, t0, t1);
}

template <int D>
inline bool point_in_box(const Vec<D>& p, const Vec<D>& lo, const Vec<D>& hi) {
  for (int c = 0; c < D; ++c)
    if (p(c) < lo(c) || p(c) > hi(c)) return false;
  return true;
}

}  // namespace grainlab::tomo
