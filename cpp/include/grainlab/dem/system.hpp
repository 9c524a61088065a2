// The DEM system: grain state in a periodic cell, the contact loop, the integrator and the
// cell control (thesis sec. 4.2).
//
// Time integration is velocity Verlet (as LAMMPS's fix nve/sphere): half kick, drift, forces
// at the new positions with the half-step velocities, half kick.  Translations integrate the
// fluctuating velocity v' (cell.hpp); the affine part enters the contacts through
// eps_dot o r_ij in the relative velocity.
//
// Determinism (results independent of the thread count, bit for bit):
//  * each grain adds its pairs' forces in one fixed order, pair-list order (the pairs where it is
//    second, then those where it is first: pairs are grouped by their first, smaller grain).
//    Threads own contiguous ranges of grains; a pair whose two grains lie in different ranges
//    (a "cross" pair) is evaluated first, by any thread, and its owners add its load when their
//    walk reaches it -- the same sums in the same order as on one thread, with no atomics;
//  * sums over pairs (stress, energy, stiffness) are taken per fixed block of grains (the pairs
//    whose first grain is in the block) and the blocks added in order, so the partition does
//    not depend on the team size.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "grainlab/common/parallel.hpp"
#include "grainlab/dem/cell.hpp"
#include "grainlab/dem/contact_law.hpp"
#include "grainlab/dem/neighbours.hpp"

namespace grainlab::dem {

// How each cell length moves.  Strain rates follow the thesis's sign: eps_dot = -Ldot/L > 0
// compresses.
enum class AxisControl : int { fixed = 0, strain_rate = 1, stress = 2 };

struct CellControl {
  std::array<AxisControl, 3> mode{AxisControl::fixed, AxisControl::fixed, AxisControl::fixed};
  Vec3 strain_rate = Vec3::Zero();     // for strain_rate axes
  Vec3 target_stress = Vec3::Zero();   // sigma_aa targets for stress axes (compression > 0)
  double cell_mass = 1.0;              // M in M d2L/dt2 = A (sigma - target) - c dL/dt
  double cell_damping_ratio = 1.0;     // c = 2 zeta_c sqrt(M k_cell), k_cell from the contacts
  double max_strain_rate = kInf;       // |Ldot/L| cap (from a requested inertial number)
};

// Sums over pairs and grains at the last force evaluation.  Energy, stiffest contact and largest
// overlap only where all measures were asked (every call from Python; the last step of run()).
struct Measures {
  Mat3 contact_stress = Mat3::Zero();  // (1/V) sum F_ij r_ij^T   (4.6), compression > 0
  Mat3 kinetic_stress = Mat3::Zero();  // (1/V) sum m v' v'^T
  Vec3 voigt_modulus = Vec3::Zero();   // (1/V) sum (K_N n_a^4 + K_T n_a^2 (1 - n_a^2)) |r|^2
  // What the dashpots make of the cell's own motion (the affine part eps_dot o r of the relative
  // velocities), where a stress-controlled axis needs it: (1/V) sum eta_N n_a^4 |r|^2 over
  // unclipped contacts, -d sigma_aa / d eps_dot_a (advance_cell_rate takes it implicitly), and
  // the stress those forces make now (with all measures only), which a moving light cell can
  // hold against a static error (the equilibrium test removes it).
  Vec3 affine_viscosity = Vec3::Zero();
  Mat3 affine_viscous_stress = Mat3::Zero();
  double elastic_energy = 0.0;
  double max_kn_over_mass = 0.0;       // max K_N / m_ij over contacts (time step)
  double max_overlap_fraction = 0.0;   // max h / (2 min(R_i, R_j)): a blow-up shows here first
  index_t contacts = 0;
  index_t sliding = 0;
};

template <class Law>
class System {
 public:
  // State (public: the bindings copy it in and out; kernels below keep it consistent).
  std::vector<Vec3> s, v, w, force, torque;   // reduced positions, v', spin, force, torque
  std::vector<double> radius, mass, inertia;
  PeriodicCell cell;
  NeighbourList list;
  std::vector<PairHistory> history;           // one per listed pair
  Law law;
  CellControl control;
  Measures measures;
  double skin = 0.0;
  // Optional drag on the fluctuating velocities and spins, dv/dt = -drag_rate v (1/s): zero in
  // every physical run; the equilibration's last stage may switch it on (Simulation.equilibrate,
  // final_drag) to damp the slow, nearly undamped modes a stiffness-proportional dashpot leaves.
  // Applied as exact decays of half a step around the velocity-Verlet step (Strang splitting).
  double drag_rate = 0.0;
  double time = 0.0;
  index_t steps = 0;

  // Per pair, what the last evaluation gave, for output: the force on j (where
  // `touching`), the total normal force and the sliding flag.  Written only by evaluations with
  // all measures (the last step of run(), every call from Python): the contact loop streams
  // enough memory without them.
  std::vector<Vec3> pair_force;
  std::vector<double> pair_normal_force;
  std::vector<char> touching, sliding;
  bool outputs_current = false;   // false after a new list (a load) until an evaluation fills them

  // The per-pair outputs of the stored state, when no evaluation has filled them since the list
  // was installed (a state loaded from a file): each contact evaluated on a copy of its history
  // with dt = 0 (the stored F_T in the current tangent plane, no increment), nothing else
  // changed.  The dashpot term sees the stored (end-of-step) velocities, not the half-step ones
  // the run's last evaluation saw: the difference is that of one half kick.
  void refresh_outputs() {
    const Vec3 eps_dot = cell.strain_rate();
    const index_t n_pairs = list.size();
#pragma omp parallel for schedule(static)
    for (index_t p = 0; p < n_pairs; ++p) {
      PairHistory copy = history[p];
      visit_pair(p, list.first[p], list.second[p], 0.0, eps_dot, true, copy,
                 [](const PairForce&, const Vec3&, const Vec3&, const Vec3&, double) {});
    }
    outputs_current = true;
  }

  index_t size() const { return static_cast<index_t>(s.size()); }

  // Per-pair constants of the contact law, recomputed whenever the list changes.
  std::vector<double> pair_sqrt_d, pair_mass;

  void rebuild() {
    list.build(s, radius, cell, skin, history);
    list_changed();
  }

  // After a new pair list: its constants, and per-pair buffers cleared (their slots now belong
  // to other pairs).
  void list_changed() {
    const index_t n_pairs = list.size();
    pair_sqrt_d.resize(n_pairs);
    pair_mass.resize(n_pairs);
#pragma omp parallel for schedule(static)
    for (index_t p = 0; p < n_pairs; ++p) {
      const index_t i = list.first[p], j = list.second[p];
      pair_sqrt_d[p] = std::sqrt(4.0 * radius[i] * radius[j] / (radius[i] + radius[j]));
      pair_mass[p] = mass[i] * mass[j] / (mass[i] + mass[j]);
    }
    pair_force.assign(n_pairs, Vec3::Zero());
    pair_normal_force.assign(n_pairs, 0.0);
    touching.assign(n_pairs, 0);
    sliding.assign(n_pairs, 0);
    ranges.team = 0;  // the threads' ranges follow the list
    outputs_current = false;
  }

  // Forces at the current positions (and half-step velocities); fills `measures`.  The list
  // is checked here unless the caller already did (run() does it inside the drift).  The
  // energy, stiffest-contact and largest-overlap measures are taken only when `all_measures`
  // (run() asks on its last step), and the Voigt sums only then or when a stress-controlled
  // axis needs them for the cell damping.
  // With kick_dt, also the second half kick of the step and the kinetic stress after it.
  void compute_forces(double dt, bool list_checked = false, bool all_measures = true, double kick_dt = 0.0,
                      double kick_keep = 1.0) {
    if (!list_checked && list.needs_rebuild(s, cell)) rebuild();
    bool stress_control = false;
    for (int a = 0; a < 3; ++a) stress_control |= control.mode[a] == AxisControl::stress;
    const bool want_voigt = all_measures || stress_control;
    pair_pass(dt, want_voigt, all_measures);
    if (all_measures) outputs_current = true;
    if (kick_dt != 0.0) kick(kick_dt, kick_keep);
  }

  // sum m v' v'^T / V over fixed blocks of grains, added in block order.
  static constexpr index_t kGrainBlock = 256;
  // Sums over pairs are taken per fixed block of this many first grains (their pairs are
  // consecutive in the list), added in block order.  Blocks are also the unit of the threads'
  // ranges: small, so that the ranges balance.
  static constexpr index_t kPairSumGrains = 64;

 private:
  // The threads' ranges of grains, for a team size and the current list.  Range t holds grains
  // [grain_begin[t], grain_begin[t+1]) and their pairs as first grain; a pair whose second grain
  // lies beyond its first's range is a cross pair, evaluated before the ranges are walked.
  struct ThreadRanges {
    int team = 0;                            // 0: to be made
    std::vector<index_t> grain_begin;        // team + 1 bounds, multiples of kPairSumGrains
    std::vector<index_t> cross_pairs;        // pair indices, increasing
    std::vector<std::int32_t> cross_slot;    // per pair: its index in cross_pairs, or -1
  };
  ThreadRanges ranges;

  // A cross pair's evaluation, kept for its owners' walks.
  struct CrossResult {
    PairForce f;
    Vec3 r, n, dv;
    double dist2 = 0.0;
    bool touching = false;
  };
  std::vector<CrossResult> cross_results;

  // Ranges balanced by the grains' pair counts (as first plus as second).  That weight is what
  // a thread walks when all its pairs are internal; a cross pair is evaluated in the shared
  // first phase and then costs each owner one read, and splitting its weight evenly between its
  // two grains keeps the two walks equal for a team of two, where the cross pairs are the
  // slab faces between the two halves of the (spatially sorted) grains.
  void make_ranges(int team) {
    const index_t n = size(), n_pairs = list.size();
    const index_t n_blocks = (n + kPairSumGrains - 1) / kPairSumGrains;
    std::vector<index_t> cumulative(n_blocks + 1, 0);
    for (index_t b = 0; b < n_blocks; ++b) {
      const index_t g0 = b * kPairSumGrains, g1 = std::min(n, g0 + kPairSumGrains);
      cumulative[b + 1] = cumulative[b] + (list.first_offset[g1] - list.first_offset[g0]) +
                          (list.second_offset[g1] - list.second_offset[g0]);
    }
    ranges.grain_begin.assign(team + 1, n);
    ranges.grain_begin[0] = 0;
    index_t b = 0;
    for (int t = 1; t < team; ++t) {
      const double target = static_cast<double>(cumulative[n_blocks]) * t / team;
      while (b < n_blocks && cumulative[b + 1] <= target) ++b;
      // the nearer of the two block bounds around the target
      if (b < n_blocks && cumulative[b + 1] - target < target - cumulative[b]) ++b;
      ranges.grain_begin[t] = std::min(n, std::max(b * kPairSumGrains, ranges.grain_begin[t - 1]));
    }
    ranges.cross_pairs.clear();
    ranges.cross_slot.assign(n_pairs, -1);
    for (int t = 0; t + 1 < team; ++t) {
      const index_t end = ranges.grain_begin[t + 1];
      for (index_t p = list.first_offset[ranges.grain_begin[t]]; p < list.first_offset[end]; ++p)
        if (list.second[p] >= end) {
          ranges.cross_slot[p] = static_cast<std::int32_t>(ranges.cross_pairs.size());
          ranges.cross_pairs.push_back(p);
        }
    }
    cross_results.resize(ranges.cross_pairs.size());
    ranges.team = team;
  }

  // One pair at the current positions, on `hist` (its history, or a copy that refresh_outputs
  // throws away).  Out of contact: the history cleared.  In contact: the law evaluated, then
  // on_contact(f, r, n, dv, dist2).  With `outputs`, the per-pair output arrays written too.
  template <class OnContact>
  GRAINLAB_ALWAYS_INLINE void visit_pair(index_t p, index_t i, index_t j, double dt, const Vec3& eps_dot,
                                         bool outputs, PairHistory& hist, OnContact&& on_contact) {
    const Vec3 r = cell.branch(s[i], s[j]);
    const double sum_r = radius[i] + radius[j];
    const double dist2 = r.squaredNorm();
    if (dist2 >= sum_r * sum_r) {
      if (hist.kt != 0.0) hist = PairHistory{};
      if (outputs) touching[p] = 0;
      return;
    }
    const double dist = std::sqrt(dist2);
    PairKinematics c;
    c.n = r * (1.0 / dist);
    c.overlap = sum_r - dist;
    c.ri = radius[i];
    c.rj = radius[j];
    c.sqrt_d = pair_sqrt_d[p];
    c.mass = pair_mass[p];
    c.dv = v[j] - v[i] + eps_dot.cwiseProduct(r);
    c.wi = w[i];
    c.wj = w[j];
    c.dt = dt;
    const PairForce f = law.evaluate(c, hist);
    if (outputs) {
      pair_force[p] = f.force;
      pair_normal_force[p] = f.normal_force;
      touching[p] = 1;
      sliding[p] = f.sliding;
    }
    on_contact(f, r, c.n, c.dv, dist2);
  }

  // What a contact adds to the sums over pairs.
  GRAINLAB_ALWAYS_INLINE void accumulate(Measures& acc, index_t p, index_t i, index_t j, const PairForce& f,
                                         const Vec3& r, const Vec3& n, const Vec3& dv, double dist2,
                                         const Vec3& eps_dot, bool want_voigt, bool all_measures) const {
    acc.contact_stress.noalias() += f.force * r.transpose();
    if (want_voigt) {
      const Vec3 n2 = n.cwiseProduct(n);
      const Vec3 n4 = n2.cwiseProduct(n2);
      acc.voigt_modulus += (f.kn * n4 + f.kt * n2.cwiseProduct(Vec3::Ones() - n2)) * dist2;
      if (f.normal_force > 0.0) acc.affine_viscosity += (f.dashpot * dist2) * n4;
    }
    if (all_measures) {
      // only the equilibrium test reads it, after a run: the normal force without the
      // affine part of the opening speed
      const double opening_fluctuation = dv.dot(n) - n.dot(eps_dot.cwiseProduct(r));
      const double fn_static = std::max(0.0, f.elastic_normal_force - f.dashpot * opening_fluctuation);
      acc.affine_viscous_stress.noalias() += ((f.normal_force - fn_static) * n) * r.transpose();
      acc.elastic_energy += Law::elastic_energy(f, history[p].tangential);
      acc.max_kn_over_mass = std::max(acc.max_kn_over_mass, f.kn / pair_mass[p]);
      acc.max_overlap_fraction = std::max(acc.max_overlap_fraction, 0.5 * f.overlap / std::min(radius[i], radius[j]));
    }
    ++acc.contacts;
    acc.sliding += f.sliding ? 1 : 0;
  }

  // Range t's walk: its grains start from the cross pairs where they are second, then every
  // pair of the range in list order adds its loads (a cross pair's from its stored result, to
  // its first grain only).  kCross: the range has cross pairs to look up (never on one thread).
  template <bool kCross>
  void walk_range(int t, double dt, const Vec3& eps_dot, bool want_voigt, bool all_measures,
                  std::vector<Measures>& partial) {
    const index_t g_begin = ranges.grain_begin[t], g_end = ranges.grain_begin[t + 1];
    const index_t p_begin = list.first_offset[g_begin];
    for (index_t g = g_begin; g < g_end; ++g) {
      Vec3 f = Vec3::Zero(), tq = Vec3::Zero();
      for (index_t q = list.second_offset[g]; q < list.second_offset[g + 1]; ++q) {
        const index_t p = list.second_pairs[q];
        if (p >= p_begin) break;
        const CrossResult& x = cross_results[ranges.cross_slot[p]];
        if (x.touching) {
          f += x.f.force;
          tq += x.f.torque_j;
        }
      }
      force[g] = f;
      torque[g] = tq;
    }
    for (index_t bk = g_begin / kPairSumGrains; bk * kPairSumGrains < g_end; ++bk) {
      Measures acc;
      const index_t p_end = list.first_offset[std::min(g_end, (bk + 1) * kPairSumGrains)];
      for (index_t p = list.first_offset[bk * kPairSumGrains]; p < p_end; ++p) {
        const index_t i = list.first[p], j = list.second[p];
        if constexpr (kCross) {
          const std::int32_t slot = ranges.cross_slot[p];
          if (slot >= 0) {
            const CrossResult& x = cross_results[slot];
            if (x.touching) {
              force[i] -= x.f.force;
              torque[i] += x.f.torque_i;
              accumulate(acc, p, i, j, x.f, x.r, x.n, x.dv, x.dist2, eps_dot, want_voigt, all_measures);
            }
            continue;
          }
        }
        visit_pair(p, i, j, dt, eps_dot, all_measures, history[p], [&](const PairForce& f, const Vec3& r, const Vec3& n, const Vec3& dv,
                                             double dist2) {
          force[i] -= f.force;
          force[j] += f.force;
          torque[i] += f.torque_i;
          torque[j] += f.torque_j;
          accumulate(acc, p, i, j, f, r, n, dv, dist2, eps_dot, want_voigt, all_measures);
        });
      }
      partial[bk] = acc;
    }
  }

  // The contact loop.  Phase 1: the cross pairs, shared evenly by the team, their results
  // stored.  Phase 2: each range walks its grains' pairs (walk_range), adding every load to its
  // own grains only.  A grain's cross pairs as second have their first grain in an earlier
  // range, so they precede all its other pairs in the list: every grain adds its pairs in list
  // order, as one thread does, and the per-block sums see their pairs in list order too.
  void pair_pass(double dt, bool want_voigt, bool all_measures) {
    const int team = std::max(1, max_threads());
    if (ranges.team != team) make_ranges(team);
    const Vec3 eps_dot = cell.strain_rate();
    const index_t n_blocks = (size() + kPairSumGrains - 1) / kPairSumGrains;
    std::vector<Measures> partial(n_blocks);
    if (team == 1) {
      walk_range<false>(0, dt, eps_dot, want_voigt, all_measures, partial);
    } else {
      const index_t n_cross = static_cast<index_t>(ranges.cross_pairs.size());
#pragma omp parallel num_threads(team)
      {
#pragma omp for schedule(static)
        for (index_t k = 0; k < n_cross; ++k) {
          const index_t p = ranges.cross_pairs[k];
          CrossResult& x = cross_results[k];
          x.touching = false;
          visit_pair(p, list.first[p], list.second[p], dt, eps_dot, all_measures, history[p],
                     [&](const PairForce& f, const Vec3& r, const Vec3& n, const Vec3& dv, double dist2) {
                       x.f = f;
                       x.r = r;
                       x.n = n;
                       x.dv = dv;
                       x.dist2 = dist2;
                       x.touching = true;
                     });
        }
#pragma omp for schedule(static, 1)
        for (int t = 0; t < team; ++t) walk_range<true>(t, dt, eps_dot, want_voigt, all_measures, partial);
      }
    }
    Measures total;
    for (const Measures& acc : partial) {
      total.contact_stress += acc.contact_stress;
      total.voigt_modulus += acc.voigt_modulus;
      total.affine_viscosity += acc.affine_viscosity;
      total.affine_viscous_stress += acc.affine_viscous_stress;
      total.elastic_energy += acc.elastic_energy;
      total.max_kn_over_mass = std::max(total.max_kn_over_mass, acc.max_kn_over_mass);
      total.max_overlap_fraction = std::max(total.max_overlap_fraction, acc.max_overlap_fraction);
      total.contacts += acc.contacts;
      total.sliding += acc.sliding;
    }
    const double volume = cell.volume();
    total.contact_stress /= volume;
    total.voigt_modulus /= volume;
    total.affine_viscosity /= volume;
    total.affine_viscous_stress /= volume;
    total.kinetic_stress = measures.kinetic_stress;
    measures = total;
  }

  // The second half kick, and the kinetic stress at the kicked velocities, over fixed blocks
  // of grains (partial sums added in block order).
  void kick(double kick_dt, double keep) {
    const index_t n = size();
    const index_t n_gblocks = (n + kGrainBlock - 1) / kGrainBlock;
    std::vector<std::array<double, 6>> kinetic(n_gblocks);
#pragma omp parallel for schedule(static)
    for (index_t bk = 0; bk < n_gblocks; ++bk) {
      std::array<double, 6> acc{};
      for (index_t i = bk * kGrainBlock; i < std::min(n, (bk + 1) * kGrainBlock); ++i) {
        v[i] += (0.5 * kick_dt / mass[i]) * force[i];
        w[i] += (0.5 * kick_dt / inertia[i]) * torque[i];
        if (keep != 1.0) {
          v[i] *= keep;
          w[i] *= keep;
        }
        add_kinetic(acc, i);
      }
      kinetic[bk] = acc;
    }
    set_kinetic_stress(kinetic);
  }

 public:
  void add_kinetic(std::array<double, 6>& acc, index_t i) const {
    const Vec3 mv = mass[i] * v[i];
    acc[0] += mv(0) * v[i](0);
    acc[1] += mv(1) * v[i](1);
    acc[2] += mv(2) * v[i](2);
    acc[3] += mv(0) * v[i](1);
    acc[4] += mv(0) * v[i](2);
    acc[5] += mv(1) * v[i](2);
  }

  void set_kinetic_stress(const std::vector<std::array<double, 6>>& partial) {
    std::array<double, 6> total{};
    for (const auto& a : partial)
      for (int k = 0; k < 6; ++k) total[k] += a[k];
    const double inv_v = 1.0 / cell.volume();
    Mat3& k = measures.kinetic_stress;
    k << total[0], total[3], total[4], total[3], total[1], total[5], total[4], total[5], total[2];
    k *= inv_v;
  }

  void update_kinetic_stress() {
    const index_t n = size();
    const index_t n_blocks = (n + kGrainBlock - 1) / kGrainBlock;
    std::vector<std::array<double, 6>> partial(n_blocks);
#pragma omp parallel for schedule(static)
    for (index_t bk = 0; bk < n_blocks; ++bk) {
      std::array<double, 6> acc{};
      for (index_t i = bk * kGrainBlock; i < std::min(n, (bk + 1) * kGrainBlock); ++i) add_kinetic(acc, i);
      partial[bk] = acc;
    }
    set_kinetic_stress(partial);
  }

  Mat3 stress() const { return measures.contact_stress + measures.kinetic_stress; }

  // The cell's velocity for the coming step, from the control of each axis.
  void advance_cell_rate(double dt) {
    const Mat3 sigma = stress();
    for (int a = 0; a < 3; ++a) {
      switch (control.mode[a]) {
        case AxisControl::fixed:
          cell.rate(a) = 0.0;
          break;
        case AxisControl::strain_rate:
          cell.rate(a) = -control.strain_rate(a) * cell.length(a);
          break;
        case AxisControl::stress: {
          const double area = cell.volume() / cell.length(a);
          const double k_cell = area * measures.voigt_modulus(a) / cell.length(a);
          const double c = 2.0 * control.cell_damping_ratio * std::sqrt(control.cell_mass * k_cell);
          const double push = area * (sigma(a, a) - control.target_stress(a));
          // Implicit in the damping: the cell's own (c) and the contacts' dashpots, whose normal
          // forces sigma(a, a) holds at the last rate (the affine part of the relative
          // velocities): c_v = A eta_a / L.  Explicit, that second damping is unstable once
          // dt c_v / M > 2, as with a light cell: a 150-grain pack with M = 1e-3 of its mass
          // locked into a period-2 oscillation at the strain-rate cap, its stress 29 % above
          // target from the dashpots alone.  Here M (r' - r) / dt = push - c_v (r' - r) - c r'.
          const double c_v = area * measures.affine_viscosity(a) / cell.length(a);
          const double m = control.cell_mass;
          double rate = (cell.rate(a) * (1.0 + dt * c_v / m) + dt * push / m) / (1.0 + dt * (c + c_v) / m);
          const double cap = control.max_strain_rate * cell.length(a);
          cell.rate(a) = std::clamp(rate, -cap, cap);
          break;
        }
      }
    }
  }

  // n velocity-Verlet steps of size dt.  Returns false (and stops) if the state stopped being
  // finite; the caller then discards it.
  bool run(index_t n_steps, double dt) {
    const index_t n = size();
    const double keep = drag_rate > 0.0 ? std::exp(-0.5 * drag_rate * dt) : 1.0;
    for (index_t step = 0; step < n_steps; ++step) {
      // The cell's rate depends only on the last stress, not on this step's kick: set it first,
      // then kick and drift each grain in one pass.
      advance_cell_rate(dt);
      Vec3 new_length = cell.length + dt * cell.rate;
      for (int a = 0; a < 3; ++a)
        if (control.mode[a] == AxisControl::strain_rate)
          new_length(a) = cell.length(a) * std::exp(-control.strain_rate(a) * dt);  // exact for constant eps_dot
      const Vec3 mid_length = 0.5 * (cell.length + new_length);
      const bool have_list = list.reference.size() == s.size();
      double d2max = have_list ? 0.0 : kInf;
      bool finite = true;
#pragma omp parallel for schedule(static) reduction(max : d2max) reduction(&& : finite)
      for (index_t i = 0; i < n; ++i) {
        if (keep != 1.0) {
          v[i] *= keep;
          w[i] *= keep;
        }
        v[i] += (0.5 * dt / mass[i]) * force[i];
        w[i] += (0.5 * dt / inertia[i]) * torque[i];
        finite = finite && v[i].allFinite() && w[i].allFinite();
        const Vec3 moved = s[i] + dt * v[i].cwiseQuotient(mid_length);
        s[i] = Vec3(PeriodicCell::wrap(moved(0)), PeriodicCell::wrap(moved(1)), PeriodicCell::wrap(moved(2)));
        if (have_list) d2max = std::max(d2max, list.max_displacement2(s[i], i, new_length));
      }
      if (!finite) return false;  // the caller discards the state
      cell.length = new_length;
      for (int a = 0; a < 3; ++a)  // Ldot/L = -eps_dot exactly at the new length
        if (control.mode[a] == AxisControl::strain_rate) cell.rate(a) = -control.strain_rate(a) * cell.length(a);
      if (!have_list || list.needs_rebuild(d2max, cell)) rebuild();
      compute_forces(dt, true, step + 1 == n_steps, dt, keep);   // forces, then the second half kick
      time += dt;
      ++steps;
      if (!cell.length.allFinite() || !std::isfinite(measures.contact_stress.sum())) return false;
    }
    return true;
  }

  // Kinetic energies of the fluctuating motion: translational, rotational.
  std::array<double, 2> kinetic_energy() const {
    double kt = 0.0, kr = 0.0;
    for (index_t i = 0; i < size(); ++i) {
      kt += 0.5 * mass[i] * v[i].squaredNorm();
      kr += 0.5 * inertia[i] * w[i].squaredNorm();
    }
    return {kt, kr};
  }
};

}  // namespace grainlab::dem
