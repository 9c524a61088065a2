// Cache-friendly copy of a volume for tracing.
//
// Rays along e_z (the beam direction near theta = 0) step through memory with the plane
// stride nx*ny.  For the power-of-two sizes of real scans (128^3, 256^3, ...) that stride is a
// multiple of 4 KiB, so every voxel of such a ray maps to the same cache set of L1 and L2:
// neighbouring rays, which read the same lines, then miss to L3.  Padding the row and plane
// pitches to odd multiples of a cache line spreads a ray over all sets.  Large buffers are
// also offered to the kernel as huge pages (Linux madvise), because a ray along e_z touches a
// new 4 KiB page at every voxel.
#pragma once

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <new>

#ifdef __linux__
#include <sys/mman.h>
#endif

#include "grainlab/tomo/geometry.hpp"

namespace grainlab::tomo {

struct FreeDeleter {
  void operator()(void* p) const { std::free(p); }
};

// Zero-initialised storage of n elements: cache-line aligned, and 2 MiB-aligned with huge
// pages requested once it spans at least one huge page.
template <class T>
std::unique_ptr<T[], FreeDeleter> allocate_for_tracing(std::size_t n) {
  constexpr std::size_t kHuge = std::size_t{1} << 21;
  constexpr std::size_t kLine = 64;
  const std::size_t raw = std::max<std::size_t>(n * sizeof(T), 1);
  const std::size_t align = raw >= kHuge ? kHuge : kLine;
  const std::size_t bytes = ((raw + align - 1) / align) * align;
  void* p = std::aligned_alloc(align, bytes);
  if (!p) throw std::bad_alloc();
#ifdef __linux__
  if (align == kHuge) madvise(p, bytes, MADV_HUGEPAGE);
#endif
  std::memset(p, 0, bytes);
  return std::unique_ptr<T[], FreeDeleter>(static_cast<T*>(p));
}

// Row pitch: the smallest px >= nx with px * sizeof(T) an odd multiple of 64 bytes; plane
// pitch px * py with py >= ny odd, so that the plane pitch is an odd multiple of 64 bytes too.
template <int D, class T>
VoxelGrid<D> padded_grid(const VoxelGrid<D>& g) {
  constexpr index_t line = 64 / static_cast<index_t>(sizeof(T));
  VoxelGrid<D> p = g;
  index_t px = ((g.n[0] + line - 1) / line) * line;
  if ((px / line) % 2 == 0) px += line;
  p.stride[0] = 1;
  p.stride[1] = px;
  if constexpr (D == 3) {
    const index_t py = (g.n[1] % 2 == 1) ? g.n[1] : g.n[1] + 1;
    p.stride[2] = px * py;
  }
  return p;
}

template <int D>
index_t storage_size(const VoxelGrid<D>& g) {
  return g.stride[D - 1] * g.n[D - 1];
}

// Contiguous (x fastest) <-> padded copies.
template <int D, class Src, class Dst>
void copy_layout(const Src* src, const VoxelGrid<D>& from, Dst* dst, const VoxelGrid<D>& to) {
  const index_t nz = (D == 3) ? from.n[2] : 1;
  const index_t ny = from.n[1];
#ifdef GRAINLAB_HAS_OPENMP
#pragma omp parallel for collapse(2) schedule(static)
#endif
  for (index_t k = 0; k < nz; ++k) {
    for (index_t j = 0; j < ny; ++j) {
      const index_t a = (D == 3 ? k * from.stride[D - 1] : 0) + j * from.stride[1];
      const index_t b = (D == 3 ? k * to.stride[D - 1] : 0) + j * to.stride[1];
      for (index_t i = 0; i < from.n[0]; ++i) dst[b + i] = static_cast<Dst>(src[a + i]);
    }
  }
}

// A volume in the padded layout, ready for ray walks.
template <int D, class T>
struct TracingVolume {
  VoxelGrid<D> grid;
  std::unique_ptr<T[], FreeDeleter> data;

  TracingVolume(const T* contiguous, const VoxelGrid<D>& g)
      : grid(padded_grid<D, T>(g)), data(allocate_for_tracing<T>(static_cast<std::size_t>(storage_size(grid)))) {
    copy_layout<D>(contiguous, g, data.get(), grid);
  }
};

}  // namespace grainlab::tomo
