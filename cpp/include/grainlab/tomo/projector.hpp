// Forward projection and its exact adjoint for a voxel volume (the SART operator, (2.38)).
//
// Work is split into tiles of (angle, detector row, block of columns); every tile is computed
// by one thread in a fixed order, so the forward projection is bitwise identical for any
// thread count.  The adjoint scatters into one private double buffer per thread; the buffers
// are summed in thread order, which makes it reproducible and thread-count independent up to
// round-off, with no atomics.  Memory: n_threads x n_voxels x 8 bytes during a back-projection.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/tomo/geometry.hpp"
#include "grainlab/tomo/ray_walk.hpp"

namespace grainlab::tomo {

inline constexpr index_t kColumnBlock = 32;

// Shares the detector tiles among the threads of the enclosing parallel region:
// body(angle, row, col_begin, col_end).  Gathers (forward) may balance load dynamically since
// each pixel is computed by one thread alone; scatters into per-thread buffers need the
// static schedule so that the same tiles land in the same buffer on every run.
template <bool StaticSchedule, int D, class Body>
inline void for_each_detector_tile(const DetectorGeometry<D>& geo, Body&& body) {
  const index_t n_blocks = (geo.cols + kColumnBlock - 1) / kColumnBlock;
  const index_t n_tiles = geo.n_angles * geo.rows * n_blocks;
  auto run = [&](index_t tile) {
    const index_t b = tile % n_blocks;
    const index_t ar = tile / n_blocks;
    const index_t c0 = b * kColumnBlock;
    body(ar / geo.rows, ar % geo.rows, c0, std::min(geo.cols, c0 + kColumnBlock));
  };
  if constexpr (StaticSchedule) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp for schedule(static)
#endif
    for (index_t tile = 0; tile < n_tiles; ++tile) run(tile);
  } else {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp for schedule(dynamic, 4)
#endif
    for (index_t tile = 0; tile < n_tiles; ++tile) run(tile);
  }
}

// Sub-ray offsets in pixel units: the centres of an n x n split of the pixel (midpoint rule;
// n = 1 is the lumped beam through the pixel centre).  In 2D only the column is split.
inline double subray_offset(int k, int n) { return (static_cast<double>(k) + 0.5) / n - 0.5; }

// Integrated beam (3.27): the pixel value is -log of the mean intensity exp(-P_s) over the
// sub-rays.  Shifted by the smallest P so that large attenuations do not underflow.
inline double integrated_beam(const double* p, int count) {
  if (count == 1) return p[0];
  double p_min = p[0];
  for (int s = 1; s < count; ++s) p_min = std::min(p_min, p[s]);
  double mean = 0.0;
  for (int s = 0; s < count; ++s) mean += std::exp(-(p[s] - p_min));
  return p_min - std::log(mean / count);
}

template <int D>
inline int subrays_per_pixel(int n) { return D == 3 ? n * n : n; }

template <int D>
inline Ray<D> subray(const DetectorGeometry<D>& geo, index_t a, index_t i, index_t j, int s, int n) {
  if (n == 1) return geo.ray(a, static_cast<double>(i), static_cast<double>(j));
  const double dc = subray_offset(s % n, n);
  const double dr = (D == 3) ? subray_offset(s / n, n) : 0.0;
  return geo.ray(a, static_cast<double>(i) + dr, static_cast<double>(j) + dc);
}

// out: (n_angles, rows, cols).  Returns the number of (sub-)rays that met the volume box.
template <int D, class T>
index_t project_volume(const T* mu, const VoxelGrid<D>& grid, const DetectorGeometry<D>& geo,
                       Method method, int subrays, T* out) {
  index_t hits = 0;
  const int n_sub = subrays_per_pixel<D>(subrays);
  const Vec<D> lo = grid.lower, hi = grid.upper();
  with_walk(method, [&](auto walk_prototype) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel reduction(+ : hits)
#endif
    {
      auto walk = walk_prototype;
      std::vector<double> p(n_sub);
      for_each_detector_tile<false, D>(geo, [&](index_t a, index_t i, index_t j0, index_t j1) {
        for (index_t j = j0; j < j1; ++j) {
          for (int s = 0; s < n_sub; ++s) {
            const Ray<D> ray = subray<D>(geo, a, i, j, s, subrays);
            double t0 = ray.t_lo, t1 = ray.t_hi;
            if (clip_to_box<D>(ray.origin, ray.dir, lo, hi, t0, t1)) ++hits;
            ForwardPolicy<T> policy{mu};
            walk(ray, grid, policy);
            p[s] = policy.sum;
          }
          out[(a * geo.rows + i) * geo.cols + j] = static_cast<T>(integrated_beam(p.data(), n_sub));
        }
      });
    }
  });
  return hits;
}

// Exact adjoint of project_volume with subrays = 1: out = A^T sino.
template <int D, class T>
void backproject_volume(const T* sino, const VoxelGrid<D>& grid, const DetectorGeometry<D>& geo,
                        Method method, T* out) {
  const index_t n_vox = grid.size();
  std::vector<std::vector<double>> buffers;
  with_walk(method, [&](auto walk_prototype) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel
#endif
    {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp single
#endif
      buffers.resize(static_cast<std::size_t>(team_size()));
      std::vector<double>& mine = buffers[static_cast<std::size_t>(thread_id())];
      mine.assign(static_cast<std::size_t>(n_vox), 0.0);
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp barrier
#endif
      auto walk = walk_prototype;
      AdjointPolicy policy{mine.data()};
      for_each_detector_tile<true, D>(geo, [&](index_t a, index_t i, index_t j0, index_t j1) {
        for (index_t j = j0; j < j1; ++j) {
          const double y = static_cast<double>(sino[(a * geo.rows + i) * geo.cols + j]);
          if (y == 0.0) continue;
          policy.value = y;
          walk(geo.ray(a, static_cast<double>(i), static_cast<double>(j)), grid, policy);
        }
      });
      // for_each_detector_tile ends with the implicit barrier of its omp for.
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp for schedule(static)
#endif
      for (index_t k = 0; k < n_vox; ++k) {
        double s = 0.0;
        for (const auto& b : buffers)
          if (!b.empty()) s += b[static_cast<std::size_t>(k)];
        out[k] = static_cast<T>(s);
      }
    }
  });
}

}  // namespace grainlab::tomo
