// The numeric types that cross between NumPy and the kernels, fixed in one place.
//
// Arrays arrive from Python as C-contiguous buffers (validated there), so kernels take raw
// pointers plus extents; index arithmetic is 64-bit because detector x angle x voxel counts
// overflow 32 bits on realistic scans.  Geometry is always computed in double: the cost is
// nil next to the memory traffic of the voxel data, and it keeps float32 volumes accurate
// to their own rounding.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <limits>

namespace grainlab {

using index_t = std::int64_t;

template <int D>
using Vec = Eigen::Matrix<double, D, 1>;
template <int D>
using Mat = Eigen::Matrix<double, D, D>;

inline constexpr double kInf = std::numeric_limits<double>::infinity();

}  // namespace grainlab
