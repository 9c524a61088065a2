// The periodic cuboid cell of the DEM (thesis sec. 4.2, after Agnolin & Roux 2007).
//
// Grains are stored in reduced coordinates s in [0, 1)^3, x = L o s (o: component-wise
// product).  Motion splits into the periodic fluctuation v' = L o ds/dt, which the equations of
// motion integrate, and the affine part eps_dot o x carried by the cell itself, eps_dot = Ldot/L.
// Storing s makes a deforming cell exact: changing L moves every grain affinely at no cost, and
// the nearest periodic image of a pair is found in reduced space, independent of L.
#pragma once

#include <cmath>

#include "grainlab/common/types.hpp"

namespace grainlab::dem {

using Vec3 = Vec<3>;
using Mat3 = Mat<3>;

struct PeriodicCell {
  Vec3 length = Vec3::Ones();     // L_alpha
  Vec3 rate = Vec3::Zero();       // dL_alpha/dt

  double volume() const { return length.prod(); }
  Vec3 strain_rate() const { return rate.cwiseQuotient(length); }  // d(ln L)/dt (extension > 0)

  // Reduced separation s_j - s_i folded to its nearest image, each component in [-1/2, 1/2].
  // Both s are in [0, 1), so |ds| < 1 and one conditional shift is exact (no floor needed).
  static double fold(double d) { return d > 0.5 ? d - 1.0 : (d < -0.5 ? d + 1.0 : d); }
  static Vec3 nearest_image(const Vec3& ds) { return Vec3(fold(ds(0)), fold(ds(1)), fold(ds(2))); }
  // Branch vector r_ij from i to j (nearest image), in metres.
  Vec3 branch(const Vec3& si, const Vec3& sj) const { return length.cwiseProduct(nearest_image(sj - si)); }

  static double wrap(double s) {
    s -= std::floor(s);
    return s >= 1.0 ? 0.0 : s;  // floor of -tiny gives s = 1 exactly in round-off
  }
};

}  // namespace grainlab::dem
