// Contact laws of the DEM: small structs with one evaluate(), so the contact loop is written
// once and templated on the law (as LAMMPS's granular sub-models, without string parsing).
//
// HertzMindlin is the simplified Hertz-Mindlin model of thesis sec. 4.2 (Agnolin & Roux 2007a):
//   F_N = E~ sqrt(d) / 3 h^{3/2}                            (4.2), d = 4 R_i R_j / (R_i + R_j)
//   K_N = dF_N/dh = E~ sqrt(d) / 2 h^{1/2}                   (4.3)
//   dF_T = -K_T du_T,  K_T = (2 - 2 nu) / (2 - nu) K_N       (4.4)
// with h = R_i + R_j - |r_ij| the overlap (the thesis's -h_ij).  Details that the equations
// leave to the implementation, and our choices:
//  * Rescaling (Elata & Berryman 1996): when K_T decreases (the contact unloads), F_T is first
//    multiplied by K_T(new)/K_T(old), so the stored tangential energy F_T^2 / (2 K_T) cannot grow
//    on unloading: a closed normal-load cycle at fixed tangential displacement creates no energy.
//  * Coulomb: F_T projected radially onto |F_T| <= mu F_N^elastic, after the increment.
//  * Objectivity: before the increment, the stored F_T is carried with the pair's rigid motion:
//    brought into the current tangent plane (projected, its magnitude restored: the normal
//    turns by a small angle per step) and then turned about the normal by the mean spin of the
//    two grains (Kuhn & Chang 2006).
//  * Lever arms are R - h/2 (the contact point is the middle of the overlap), so a rigid
//    rotation of an overlapping pair gives exactly zero tangential slip.
//  * Normal viscous damping F_v = 2 zeta sqrt(m_ij K_N) dh/dt.  Because K_N ~ h^{1/2}, the
//    scaled collision equation has no velocity left in it: the restitution is
//    velocity-independent (Tsuji et al. 1992) and a function of zeta only
//    (grainlab.dem.material.restitution_from_damping tabulates it).  The total normal force
//    is clipped at zero: a damped contact never pulls.
#pragma once

#include <algorithm>
#include <cmath>

#include "grainlab/dem/cell.hpp"

namespace grainlab::dem {

// History carried by a pair from step to step and across neighbour-list rebuilds.
// Only what the law reads: the contact loop streams it every step.  (The previous normal is not
// needed: the stored F_T is turned into the current tangent plane by projection, below.)
struct PairHistory {
  Vec3 tangential = Vec3::Zero();  // F_T exerted by i on j, in the tangent plane
  double kt = 0.0;                 // K_T at the previous step (0: not in contact)
};

// What a pair's kinematics are at the current step (built by the contact loop).
struct PairKinematics {
  Vec3 n;            // unit normal i -> j
  double overlap;    // h > 0 in contact
  double ri, rj;     // radii
  double sqrt_d;     // sqrt(d_ij), d_ij = 4 R_i R_j / (R_i + R_j)   (per pair, cached at list builds)
  double mass;       // m_ij = m_i m_j / (m_i + m_j)                  (idem)
  Vec3 dv;           // v_j - v_i including the affine part eps_dot o r_ij
  Vec3 wi, wj;       // spins
  double dt;
};

// Result of one pair: force on j from i (on i it is the opposite) and the two torques.
struct PairForce {
  Vec3 force = Vec3::Zero();
  Vec3 torque_i = Vec3::Zero();
  Vec3 torque_j = Vec3::Zero();
  double normal_force = 0.0;     // total (elastic + viscous, clipped) normal force
  double elastic_normal_force = 0.0;
  double overlap = 0.0;
  double kn = 0.0;               // K_N, for time-step and stiffness estimates
  double kt = 0.0;
  double dashpot = 0.0;          // its coefficient, F_N = max(0, F_N^elastic - dashpot x opening speed)
  bool sliding = false;
};

#if defined(__GNUC__)
#define GRAINLAB_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define GRAINLAB_ALWAYS_INLINE inline
#endif

struct HertzMindlin {
  double e_tilde = 0.0;        // E / (1 - nu^2)
  double kt_over_kn = 0.0;     // (2 - 2 nu) / (2 - nu)
  double friction = 0.0;       // mu
  double damping_ratio = 0.0;  // zeta

  // Inlined into the contact loop: it runs once per contact per step.
  GRAINLAB_ALWAYS_INLINE PairForce evaluate(const PairKinematics& c, PairHistory& hist) const {
    PairForce out;
    const double h = c.overlap;
    const double sqrt_dh = c.sqrt_d * std::sqrt(h);
    const double fn_elastic = e_tilde * sqrt_dh * h / 3.0;
    const double kn = 0.5 * e_tilde * sqrt_dh;
    const double kt = kt_over_kn * kn;
    const Vec3& n = c.n;
    const double ai = c.ri - 0.5 * h, aj = c.rj - 0.5 * h;

    // Velocity of j's contact point relative to i's; its normal part closes the gap.
    const Vec3 v_rel = c.dv - (ai * c.wi + aj * c.wj).cross(n);
    const double vn = v_rel.dot(n);
    const Vec3 v_t = v_rel - vn * n;

    Vec3 ft = hist.tangential;
    if (hist.kt > 0.0) {
      // Objectivity: follow the rolling of the normal, keeping |F_T| ...
      const double ft2_old = ft.squaredNorm();
      if (ft2_old > 0.0) {
        const double fn_part = ft.dot(n);
        ft -= fn_part * n;
        // |F_T| restored: factor 1/sqrt(1 - x), x = (F_T.n)^2/|F_T|^2 ~ (normal rotation per
        // step)^2; the series is exact to round-off for x < 1e-6 (next term 5/16 x^3).
        const double x = fn_part * fn_part / ft2_old;
        if (x < 1e-6) {
          ft *= 1.0 + x * (0.5 + 0.375 * x);
        } else if (x < 1.0) {
          ft *= 1.0 / std::sqrt(1.0 - x);
        }
      }
      // ... then the twist of the pair about it.
      const double twist = 0.5 * c.dt * (c.wi + c.wj).dot(n);
      if (twist != 0.0) {
        // Per-step twists are tiny: the series is exact to round-off below 1e-3 rad (t^6/720).
        double cs, sn;
        if (std::abs(twist) < 1e-3) {
          const double t2 = twist * twist;
          cs = 1.0 - 0.5 * t2 * (1.0 - t2 / 12.0);
          sn = twist * (1.0 - t2 / 6.0 * (1.0 - t2 / 20.0));
        } else {
          cs = std::cos(twist);
          sn = std::sin(twist);
        }
        ft = cs * ft + sn * n.cross(ft);
      }
      // Unloading: scale with the stiffness (no energy from a normal-load cycle).
      if (kt < hist.kt) ft *= kt / hist.kt;
    }
    ft -= kt * c.dt * v_t;
    const double limit = friction * fn_elastic;
    const double ft2 = ft.squaredNorm();
    if (ft2 > limit * limit) {
      ft *= limit / std::sqrt(ft2);
      out.sliding = true;
    }

    out.dashpot = 2.0 * damping_ratio * std::sqrt(c.mass * kn);
    const double fn = std::max(0.0, fn_elastic - out.dashpot * vn);
    out.force = fn * n + ft;
    const Vec3 nxft = n.cross(ft);
    out.torque_i = -ai * nxft;
    out.torque_j = -aj * nxft;
    out.normal_force = fn;
    out.elastic_normal_force = fn_elastic;
    out.overlap = h;
    out.kn = kn;
    out.kt = kt;

    hist.tangential = ft;
    hist.kt = kt;
    return out;
  }

  // Normal + tangential energy stored in a contact that evaluate() just gave `f`, with the
  // tangential force `ft` it stored (kept out of evaluate: only the last step of a run asks).
  static double elastic_energy(const PairForce& f, const Vec3& ft) {
    return 0.4 * f.elastic_normal_force * f.overlap + 0.5 * ft.squaredNorm() / f.kt;  // kt > 0: h > 0
  }
};

}  // namespace grainlab::dem
