// Rotation vectors and tensors, thesis eq. (2.12) (Rodrigues).
#pragma once

#include <cmath>

#include "grainlab/common/types.hpp"

namespace grainlab {

// Omega = I + sin(w)/w [w]x + (1 - cos(w))/w^2 [w]x^2 for the rotation vector w (radians).
// Near w = 0 the two coefficients are replaced by their Taylor series so the map stays
// smooth (the parametrisation itself is singular only at |w| = 2 pi, cf. sec. 2.3).
inline Mat<3> rodrigues(const Vec<3>& w) {
  const double t2 = w.squaredNorm();
  double a, b;
  if (t2 < 1e-8) {
    a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0;
    b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0;
  } else {
    const double t = std::sqrt(t2);
    a = std::sin(t) / t;
    b = (1.0 - std::cos(t)) / t2;
  }
  Mat<3> k;
  k << 0.0, -w(2), w(1), w(2), 0.0, -w(0), -w(1), w(0), 0.0;
  return Mat<3>::Identity() + a * k + b * k * k;
}

// In the Oxz plane a rotation by w about e_y acts on (x, z) as [[c, s], [-s, c]]: the
// restriction of rodrigues((0, w, 0)), and the same form as the stage rotation (2.8).
inline Mat<2> rotation_about_y(double w) {
  Mat<2> r;
  r << std::cos(w), std::sin(w), -std::sin(w), std::cos(w);
  return r;
}

}  // namespace grainlab
