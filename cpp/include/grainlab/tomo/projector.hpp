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
#include "grainlab/tomo/volume_layout.hpp"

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
  // Rows outermost, then angles: the stage turns about e_y, so the rays of one detector row
  // at every angle cross (nearly) the same slab of constant y.  Taking consecutive tiles
  // along the angles keeps that slab in cache instead of streaming the whole volume from
  // memory once per angle.
  auto run = [&](index_t tile) {
    const index_t b = tile % n_blocks;
    const index_t ra = tile / n_blocks;
    const index_t c0 = b * kColumnBlock;
    body(ra % geo.n_angles, ra / geo.n_angles, c0, std::min(geo.cols, c0 + kColumnBlock));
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

// Sub-ray s of n (per axis) of pixel column j in a detector row.
template <int D>
inline Ray<D> subray(const DetectorRow<D>& row, index_t j, int s, int n) {
  if (n == 1) return row.ray(static_cast<double>(j));
  const double dc = subray_offset(s % n, n);
  const double dr = (D == 3) ? subray_offset(s / n, n) : 0.0;
  return row.ray(static_cast<double>(j) + dc, dr);
}

// How the sub-rays of a pixel combine.  integrated: -log of their mean intensity, the
// physical pixel (3.27), non-linear in mu.  mean: the mean of their line integrals, its
// linearisation about equal sub-ray paths (exact to second order in their spread) -- a linear
// operator, so SART can use it as its system matrix with backproject_volume as the adjoint.
enum class Beam { integrated, mean };

// out: (n_angles, rows, cols).  Returns the number of (sub-)rays that met the volume box.
template <int D, class T>
index_t project_volume(const T* mu, const VoxelGrid<D>& grid, const DetectorGeometry<D>& geo,
                       Method method, int subrays, T* out, Beam beam = Beam::integrated) {
  index_t hits = 0;
  const int n_sub = subrays_per_pixel<D>(subrays);
  const TracingVolume<D, T> traced(mu, grid);
  with_walk(method, [&](auto walk_prototype) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel reduction(+ : hits)
#endif
    {
      auto walk = walk_prototype;
      std::vector<double> p(n_sub);
      for_each_detector_tile<false, D>(geo, [&](index_t a, index_t i, index_t j0, index_t j1) {
        const DetectorRow<D> row(geo, a, i);
        T* out_row = out + (a * geo.rows + i) * geo.cols;
        if (n_sub == 1) {  // lumped beam
          for (index_t j = j0; j < j1; ++j) {
            ForwardPolicy<T> policy{traced.data.get()};
            if (walk(row.ray(static_cast<double>(j)), traced.grid, policy)) ++hits;
            out_row[j] = static_cast<T>(policy.sum);
          }
          return;
        }
        for (index_t j = j0; j < j1; ++j) {
          for (int s = 0; s < n_sub; ++s) {
            ForwardPolicy<T> policy{traced.data.get()};
            if (walk(subray<D>(row, j, s, subrays), traced.grid, policy)) ++hits;
            p[s] = policy.sum;
          }
          if (beam == Beam::integrated) {
            out_row[j] = static_cast<T>(integrated_beam(p.data(), n_sub));
          } else {
            double sum = 0.0;
            for (int s = 0; s < n_sub; ++s) sum += p[s];
            out_row[j] = static_cast<T>(sum / n_sub);
          }
        }
      });
    }
  });
  return hits;
}

// Exact adjoint of the linear project_volume (subrays = 1, or Beam::mean): out = A^T sino.
template <int D, class T>
void backproject_volume(const T* sino, const VoxelGrid<D>& grid, const DetectorGeometry<D>& geo,
                        Method method, T* out, int subrays = 1) {
  const int n_sub = subrays_per_pixel<D>(subrays);
  const VoxelGrid<D> padded = padded_grid<D, double>(grid);
  const index_t n_store = storage_size(padded);
  std::vector<std::unique_ptr<double[], FreeDeleter>> buffers;
  with_walk(method, [&](auto walk_prototype) {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel
#endif
    {
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp single
#endif
      buffers.resize(static_cast<std::size_t>(team_size()));
      // each thread allocates (and first-touches) its own buffer
      buffers[static_cast<std::size_t>(thread_id())] = allocate_for_tracing<double>(static_cast<std::size_t>(n_store));
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp barrier
#endif
      auto walk = walk_prototype;
      AdjointPolicy policy{buffers[static_cast<std::size_t>(thread_id())].get()};
      for_each_detector_tile<true, D>(geo, [&](index_t a, index_t i, index_t j0, index_t j1) {
        const DetectorRow<D> row(geo, a, i);
        for (index_t j = j0; j < j1; ++j) {
          const double y = static_cast<double>(sino[(a * geo.rows + i) * geo.cols + j]);
          if (y == 0.0) continue;
          policy.value = y / n_sub;  // exact for the lumped beam (n_sub = 1, subray = pixel centre)
          for (int s = 0; s < n_sub; ++s) walk(subray<D>(row, j, s, subrays), padded, policy);
        }
      });
      // for_each_detector_tile ends with the implicit barrier of its omp for.  Reduce the
      // buffers in thread order, row by row, back into the contiguous layout.
      const index_t nz = (D == 3) ? grid.n[2] : 1;
      const index_t ny = grid.n[1];
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp for collapse(2) schedule(static)
#endif
      for (index_t k = 0; k < nz; ++k) {
        for (index_t j = 0; j < ny; ++j) {
          const index_t src = (D == 3 ? k * padded.stride[2] : 0) + j * padded.stride[1];
          const index_t dst = (D == 3 ? k * grid.stride[2] : 0) + j * grid.stride[1];
          for (index_t i = 0; i < grid.n[0]; ++i) {
            double s = 0.0;
            for (const auto& b : buffers) s += b[src + i];
            out[dst + i] = static_cast<T>(s);
          }
        }
      }
    }
  });
}

}  // namespace grainlab::tomo
