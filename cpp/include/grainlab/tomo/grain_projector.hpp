// Per-grain Lagrangian projection, thesis eqs. (2.9)-(2.14) and Fig. 2.8.
//
// Grain i keeps the voxels of its reference sub-volume (bounding box of its label).  Its
// motion q_i = (u, w) moves a reference point X to x = Omega (X - x0) + u + x0 (2.6), with
// Omega = exp([w]x) (2.12) and x0 the centre of mass.  Instead of resampling the voxels, each
// ray is carried back into the grain's reference frame, X = Omega^T (x - u - x0) + x0 (2.11),
// and traced through the unmoved sub-volume; the projection is the sum over grains (2.10).
//
// Only the rays whose pixels lie in the grain's footprint are traced: the moved bounding box
// is convex, so its projection is the convex hull of its projected corners and the bounding
// rectangle of those corners (widened by half a pixel so that sub-rays are covered) contains
// every pixel whose ray can meet the grain.
//
// Determinism: every pixel is computed by one thread, summing its grains in grain order, so
// the result is bitwise identical for any thread count.  The integrated beam (3.27) sums the
// grains per sub-ray first, then averages intensities: exp(-P) is not additive over grains.
#pragma once

#include <algorithm>
#include <array>
#include <string>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/common/rotation.hpp"
#include "grainlab/tomo/geometry.hpp"
#include "grainlab/tomo/projector.hpp"
#include "grainlab/tomo/ray_walk.hpp"

namespace grainlab::tomo {

template <int D>
inline constexpr int kGrainDofs = (D == 3) ? 6 : 3;

template <int D, class T>
struct GrainSetView {
  index_t n_grains = 0;
  const T* data = nullptr;                // all grains' voxels, concatenated (x fastest)
  const index_t* offsets = nullptr;       // n_grains + 1 offsets into data
  const index_t* shapes = nullptr;        // n_grains x D voxel counts, (x, [y,] z) order
  const double* first_centres = nullptr;  // n_grains x D, centre of each grain's voxel 0
  const double* centres = nullptr;        // n_grains x D, rotation centre x0 (centre of mass)
  Vec<D> h;                               // voxel size

  VoxelGrid<D> grid(index_t g) const {
    return VoxelGrid<D>::make(shapes + g * D, h.data(), first_centres + g * D);
  }
  const T* voxels(index_t g) const { return data + offsets[g]; }
  Vec<D> centre(index_t g) const { return Eigen::Map<const Vec<D>>(centres + g * D); }
};

template <int D>
struct GrainMotion {
  Mat<D> omega;  // rotation tensor of the grain
  Vec<D> u;      // translation
  Vec<D> x0;     // centre of rotation

  // q: (u_x, u_y, u_z, w_x, w_y, w_z) in 3D, (u_x, u_z, w) in 2D (w about e_y).
  static GrainMotion from_q(const double* q, const Vec<D>& x0) {
    GrainMotion m;
    m.x0 = x0;
    if constexpr (D == 3) {
      m.u << q[0], q[1], q[2];
      m.omega = rodrigues(Vec<3>(q[3], q[4], q[5]));
    } else {
      m.u << q[0], q[1];
      m.omega = rotation_about_y(q[2]);
    }
    return m;
  }
  Vec<D> to_current(const Vec<D>& X) const { return omega * (X - x0) + u + x0; }
  Vec<D> to_reference(const Vec<D>& x) const { return omega.transpose() * (x - u - x0) + x0; }
  Ray<D> to_reference(const Ray<D>& r) const {
    return Ray<D>{to_reference(r.origin), omega.transpose() * r.dir, r.t_lo, r.t_hi};
  }
};

// Pixel rectangle [row0, row1) x [col0, col1); empty when row0 == row1 or col0 == col1.
struct Footprint {
  index_t row0, row1, col0, col1;
  bool contains(index_t i, index_t j) const { return i >= row0 && i < row1 && j >= col0 && j < col1; }
};

// The box the grain's model is supported on: its voxels for the chord walks, widened by half a
// voxel for Joseph's interpolation (see ray_walk.hpp).
template <int D>
inline Vec<D> support_margin(const VoxelGrid<D>& grid, Method method) {
  return method == Method::joseph ? Vec<D>(0.5 * grid.h) : Vec<D>(Vec<D>::Zero());
}

template <int D>
Footprint grain_footprint(const DetectorGeometry<D>& geo, index_t a, const VoxelGrid<D>& grid,
                          const GrainMotion<D>& motion, const Vec<D>& margin) {
  const Vec<D> lo = grid.lower - margin, hi = grid.upper() + margin;
  const Vec<D> nrm = geo.normal(a);
  const Vec<D> dc = geo.vec(geo.det_center, a);
  const Footprint full{0, geo.rows, 0, geo.cols};
  double rmin = kInf, rmax = -kInf, cmin = kInf, cmax = -kInf;
  for (int k = 0; k < (1 << D); ++k) {
    Vec<D> corner;
    for (int c = 0; c < D; ++c) corner(c) = (k >> c) & 1 ? hi(c) : lo(c);
    const Vec<D> x = motion.to_current(corner);
    Vec<D> p;
    if (geo.cone) {
      const Vec<D> src = geo.vec(geo.source_or_direction, a);
      const double den = (x - src).dot(nrm);
      const double num = (dc - src).dot(nrm);
      // A corner level with or behind the source (as seen from the detector) projects to
      // infinity: fall back to the whole detector, which is always safe.
      if (!(den * num > 0.0)) return full;
      p = src + (num / den) * (x - src);
    } else {
      const Vec<D> d = geo.vec(geo.source_or_direction, a);
      p = x + ((dc - x).dot(nrm) / d.dot(nrm)) * d;
    }
    double row, col;
    geo.point_to_pixel(a, p, row, col);
    rmin = std::min(rmin, row);
    rmax = std::max(rmax, row);
    cmin = std::min(cmin, col);
    cmax = std::max(cmax, col);
  }
  // Pixel j spans [j - 1/2, j + 1/2] in column coordinates.
  constexpr double kSlack = 1e-9;
  auto first = [](double v) { return static_cast<index_t>(std::ceil(v - 0.5 - kSlack)); };
  auto last = [](double v) { return static_cast<index_t>(std::floor(v + 0.5 + kSlack)) + 1; };
  auto clampi = [](double v, index_t n) { return std::clamp<double>(v, 0.0, static_cast<double>(n)); };
  Footprint f;
  f.col0 = static_cast<index_t>(clampi(static_cast<double>(first(cmin)), geo.cols));
  f.col1 = static_cast<index_t>(clampi(static_cast<double>(last(cmax)), geo.cols));
  if constexpr (D == 3) {
    f.row0 = static_cast<index_t>(clampi(static_cast<double>(first(rmin)), geo.rows));
    f.row1 = static_cast<index_t>(clampi(static_cast<double>(last(rmax)), geo.rows));
  } else {
    f.row0 = 0;
    f.row1 = 1;
  }
  if (f.col1 < f.col0) f.col1 = f.col0;
  if (f.row1 < f.row0) f.row1 = f.row0;
  return f;
}

template <int D, class T>
std::vector<GrainMotion<D>> grain_motions(const GrainSetView<D, T>& gs, const double* q) {
  std::vector<GrainMotion<D>> m;
  m.reserve(static_cast<std::size_t>(gs.n_grains));
  for (index_t g = 0; g < gs.n_grains; ++g) m.push_back(GrainMotion<D>::from_q(q + g * kGrainDofs<D>, gs.centre(g)));
  return m;
}

// footprints: n_grains x n_angles.  Throws if a cone-beam source lies inside a moved grain box.
template <int D, class T>
std::vector<Footprint> grain_footprints(const GrainSetView<D, T>& gs, const std::vector<GrainMotion<D>>& motions,
                                        const DetectorGeometry<D>& geo, Method method = Method::jacobs) {
  if (geo.cone) {
    for (index_t g = 0; g < gs.n_grains; ++g) {
      const VoxelGrid<D> grid = gs.grid(g);
      const Vec<D> margin = support_margin(grid, method);
      for (index_t a = 0; a < geo.n_angles; ++a) {
        const Vec<D> s = motions[g].to_reference(Vec<D>(geo.vec(geo.source_or_direction, a)));
        if (point_in_box<D>(s, grid.lower - margin, grid.upper() + margin))
          throw std::invalid_argument("the X-ray source lies inside the bounding box of grain " + std::to_string(g) +
                                      " at angle index " + std::to_string(a));
      }
    }
  }
  std::vector<Footprint> fp(static_cast<std::size_t>(gs.n_grains * geo.n_angles));
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(static)
#endif
  for (index_t g = 0; g < gs.n_grains; ++g) {
    const VoxelGrid<D> grid = gs.grid(g);
    const Vec<D> margin = support_margin(grid, method);
    for (index_t a = 0; a < geo.n_angles; ++a)
      fp[static_cast<std::size_t>(g * geo.n_angles + a)] = grain_footprint<D>(geo, a, grid, motions[g], margin);
  }
  return fp;
}

// Grains whose footprint covers each detector row, per angle, in grain order (CSR).
struct RowBuckets {
  std::vector<std::vector<index_t>> start;  // [angle][row] -> offset, rows + 1 entries
  std::vector<std::vector<index_t>> grains; // [angle] -> grain ids
};

inline RowBuckets bucket_rows(const std::vector<Footprint>& fp, index_t n_grains, index_t n_angles, index_t rows) {
  RowBuckets b;
  b.start.resize(static_cast<std::size_t>(n_angles));
  b.grains.resize(static_cast<std::size_t>(n_angles));
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for schedule(static)
#endif
  for (index_t a = 0; a < n_angles; ++a) {
    auto& start = b.start[a];
    auto& ids = b.grains[a];
    start.assign(static_cast<std::size_t>(rows + 1), 0);
    for (index_t g = 0; g < n_grains; ++g) {
      const Footprint& f = fp[static_cast<std::size_t>(g * n_angles + a)];
      if (f.col1 == f.col0) continue;
      for (index_t r = f.row0; r < f.row1; ++r) ++start[r + 1];
    }
    for (index_t r = 0; r < rows; ++r) start[r + 1] += start[r];
    ids.resize(static_cast<std::size_t>(start[rows]));
    std::vector<index_t> fill(start.begin(), start.end() - 1);
    for (index_t g = 0; g < n_grains; ++g) {
      const Footprint& f = fp[static_cast<std::size_t>(g * n_angles + a)];
      if (f.col1 == f.col0) continue;
      for (index_t r = f.row0; r < f.row1; ++r) ids[fill[r]++] = g;
    }
  }
  return b;
}

// out: (n_angles, rows, cols) projection of all grains moved by q (n_grains x dofs).
// subray_paths (optional): the radiological path of every sub-ray, (n_pixels, n_sub), summed
// over grains -- what the integrated-beam Jacobian weighs its sub-rays with.
template <int D, class T>
void project_grains(const GrainSetView<D, T>& gs, const double* q, const DetectorGeometry<D>& geo,
                    Method method, int subrays, T* out, std::vector<Footprint>* footprints_out = nullptr,
                    double* subray_paths = nullptr) {
  const auto motions = grain_motions(gs, q);
  const auto fp = grain_footprints(gs, motions, geo, method);
  const RowBuckets buckets = bucket_rows(fp, gs.n_grains, geo.n_angles, geo.rows);
  std::vector<VoxelGrid<D>> grids;
  grids.reserve(static_cast<std::size_t>(gs.n_grains));
  for (index_t g = 0; g < gs.n_grains; ++g) grids.push_back(gs.grid(g));
  const int n_sub = subrays_per_pixel<D>(subrays);

  with_walk(method, [&](auto walk_prototype) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel
#endif
    {
      auto walk = walk_prototype;
      std::vector<double> p(n_sub);
      std::vector<index_t> tile_grains;
      for_each_detector_tile<false, D>(geo, [&](index_t a, index_t i, index_t j0, index_t j1) {
        const DetectorRow<D> row(geo, a, i);
        const auto& start = buckets.start[a];
        const auto& ids = buckets.grains[a];
        tile_grains.clear();
        for (index_t k = start[i]; k < start[i + 1]; ++k) {
          const Footprint& f = fp[static_cast<std::size_t>(ids[k] * geo.n_angles + a)];
          if (f.col0 < j1 && f.col1 > j0) tile_grains.push_back(ids[k]);
        }
        for (index_t j = j0; j < j1; ++j) {
          for (int s = 0; s < n_sub; ++s) {
            const Ray<D> ray = subray<D>(row, j, s, subrays);
            double sum = 0.0;
            for (const index_t g : tile_grains) {
              const Footprint& f = fp[static_cast<std::size_t>(g * geo.n_angles + a)];
              if (j < f.col0 || j >= f.col1) continue;
              ForwardPolicy<T> policy{gs.voxels(g)};
              walk(motions[g].to_reference(ray), grids[g], policy);
              sum += policy.sum;
            }
            p[s] = sum;
          }
          const index_t pixel = (a * geo.rows + i) * geo.cols + j;
          if (subray_paths) std::copy(p.begin(), p.end(), subray_paths + pixel * n_sub);
          out[pixel] = static_cast<T>(integrated_beam(p.data(), n_sub));
        }
      });
    }
  });
  if (footprints_out) *footprints_out = fp;
}

}  // namespace grainlab::tomo
