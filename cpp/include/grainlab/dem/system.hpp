// The DEM system: grain state in a periodic cell, the contact loop, the integrator and the
// cell control (thesis sec. 4.2).
//
// Time integration is velocity Verlet (as LAMMPS's fix nve/sphere): half kick, drift, forces
// at the new positions with the half-step velocities, half kick.  Translations integrate the
// fluctuating velocity v' (cell.hpp); the affine part enters the contacts through
// eps_dot o r_ij in the relative velocity.
//
// Determinism (results independent of the thread count, bit for bit):
//  * each grain adds its pairs' forces in one fixed order (the pairs where it is second, then
//    those where it is first, each in list order): on one thread straight from the contact
//    loop, on several from a per-grain row of loads (GrainLoad); no atomics, the same sums;
//  * sums over pairs (stress, energy, stiffness) are taken per fixed block of pairs and the
//    blocks added in order, so the partition does not depend on the team size.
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

  // Per pair, what the last evaluation gave, for output: the force on j (contact_force, where
  // `touching`), the total normal force and the sliding flag.
  std::vector<double> pair_normal_force;
  std::vector<char> touching, sliding;
  Vec3 contact_force(index_t p) const {
    return loads_in_rows ? grain_load[load_slot_second[p]].force : pair_force[p];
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
    // Grain g's row of loads: its pairs as second (list order), then as first (list order).
    const index_t n = size();
    load_offset.assign(n + 1, 0);
    for (index_t g = 0; g < n; ++g)
      load_offset[g + 1] = load_offset[g] + (list.second_offset[g + 1] - list.second_offset[g]) +
                           (list.first_offset[g + 1] - list.first_offset[g]);
    load_slot_first.resize(n_pairs);
    load_slot_second.resize(n_pairs);
#pragma omp parallel for schedule(static)
    for (index_t g = 0; g < n; ++g) {
      index_t k = load_offset[g];
      for (index_t q = list.second_offset[g]; q < list.second_offset[g + 1]; ++q) load_slot_second[list.second_pairs[q]] = k++;
      for (index_t p = list.first_offset[g]; p < list.first_offset[g + 1]; ++p) load_slot_first[p] = k++;
    }
    grain_load.assign(2 * n_pairs, GrainLoad{});
    load_written.assign(n_pairs, 0);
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
    // One thread: each pair adds its force to its two grains as it goes (no pair buffer to
    // write and read back).  Several: pairs store their loads and grains gather them.  Both
    // add a grain's pairs in the same order, so the two paths agree bit for bit.
    loads_in_rows = max_threads() > 1;
    if (loads_in_rows) {
      pair_pass<false>(dt, want_voigt, all_measures);
    } else {
      pair_pass<true>(dt, want_voigt, all_measures);
    }
    gather_and_kick(loads_in_rows, kick_dt, kick_keep);
  }

  // sum m v' v'^T / V over fixed blocks of grains, added in block order.
  static constexpr index_t kGrainBlock = 256;
  // Sums over pairs are taken per fixed block of pairs, added in block order (small blocks:
  // they are also the unit the threads share, and the last one is short).
  static constexpr index_t kPairBlock = 256;

 private:
  // Several threads: what each pair adds to each of its grains, stored in that grain's row of
  // `grain_load` (its pairs as second, then as first, each in list order), so that a grain
  // reads its loads contiguously in the order pair_pass<true> adds them.  The first grain's
  // force is stored negated (x + (-F) is x - F exactly).  A pair out of contact holds zeros
  // (load_written says which pairs hold a contact's load), which add exactly nothing: the grain
  // sums start at +0 and so are never -0.
  struct GrainLoad {
    Vec3 force = Vec3::Zero(), torque = Vec3::Zero();
  };
  std::vector<GrainLoad> grain_load;
  std::vector<Vec3> pair_force;   // one thread: the force on j
  bool loads_in_rows = false;     // the last evaluation filled grain_load, not pair_force
  std::vector<index_t> load_offset, load_slot_first, load_slot_second;
  std::vector<char> load_written;

  // The contact loop.  kScatter (one thread only): forces and torques go straight into the
  // grains in pair order.  For grain i that order is: the pairs where i is second (their first
  // grain is smaller, so they come earlier in the list), then the pairs where i is first --
  // exactly the order of i's row of loads, which gather_and_kick() sums.
  template <bool kScatter>
  void pair_pass(double dt, bool want_voigt, bool all_measures) {
    const index_t n_pairs = list.size();
    const Vec3 eps_dot = cell.strain_rate();
    if constexpr (kScatter) {
      std::fill(force.begin(), force.end(), Vec3::Zero());
      std::fill(torque.begin(), torque.end(), Vec3::Zero());
    }
    const index_t n_blocks = (n_pairs + kPairBlock - 1) / kPairBlock;
    std::vector<Measures> partial(n_blocks);
#pragma omp parallel for schedule(static) if (!kScatter)
    for (index_t bk = 0; bk < n_blocks; ++bk) {
      Measures acc;
      const index_t p_end = std::min(n_pairs, (bk + 1) * kPairBlock);
      for (index_t p = bk * kPairBlock; p < p_end; ++p) {
        const index_t i = list.first[p], j = list.second[p];
        const Vec3 r = cell.branch(s[i], s[j]);
        const double sum_r = radius[i] + radius[j];
        const double dist2 = r.squaredNorm();
        PairHistory& hist = history[p];
        if (dist2 >= sum_r * sum_r) {
          if (hist.kt != 0.0) hist = PairHistory{};
          touching[p] = 0;
          if constexpr (!kScatter) {
            if (load_written[p]) {
              grain_load[load_slot_first[p]] = GrainLoad{};
              grain_load[load_slot_second[p]] = GrainLoad{};
              load_written[p] = 0;
            }
          }
          continue;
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
        pair_normal_force[p] = f.normal_force;
        touching[p] = 1;
        sliding[p] = f.sliding;
        if constexpr (kScatter) {
          pair_force[p] = f.force;
          force[i] -= f.force;
          force[j] += f.force;
          torque[i] += f.torque_i;
          torque[j] += f.torque_j;
        } else {
          grain_load[load_slot_first[p]] = GrainLoad{-f.force, f.torque_i};
          grain_load[load_slot_second[p]] = GrainLoad{f.force, f.torque_j};
          load_written[p] = 1;
        }
        acc.contact_stress.noalias() += f.force * r.transpose();
        if (want_voigt) {
          const Vec3 n2 = c.n.cwiseProduct(c.n);
          const Vec3 n4 = n2.cwiseProduct(n2);
          acc.voigt_modulus += (f.kn * n4 + f.kt * n2.cwiseProduct(Vec3::Ones() - n2)) * dist2;
          if (f.normal_force > 0.0) acc.affine_viscosity += (f.dashpot * dist2) * n4;
        }
        if (all_measures) {
          // only the equilibrium test reads it, after a run: the normal force without the
          // affine part of the opening speed
          const double opening_fluctuation = c.dv.dot(c.n) - c.n.dot(eps_dot.cwiseProduct(r));
          const double fn_static = std::max(0.0, f.elastic_normal_force - f.dashpot * opening_fluctuation);
          acc.affine_viscous_stress.noalias() += ((f.normal_force - fn_static) * c.n) * r.transpose();
          acc.elastic_energy += Law::elastic_energy(f, hist.tangential);
          acc.max_kn_over_mass = std::max(acc.max_kn_over_mass, f.kn / c.mass);
          acc.max_overlap_fraction = std::max(acc.max_overlap_fraction, 0.5 * c.overlap / std::min(c.ri, c.rj));
        }
        ++acc.contacts;
        acc.sliding += f.sliding ? 1 : 0;
      }
      partial[bk] = acc;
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

  // With `gather` (several threads), each grain first sums its row of loads.  With kick_dt,
  // the second half kick and the kinetic stress at the kicked velocities follow in the same
  // pass, over fixed blocks of grains (partial sums added in block order).
  void gather_and_kick(bool gather, double kick_dt, double keep) {
    const bool kick = kick_dt != 0.0;
    if (!gather && !kick) return;
    const index_t n = size();
    const index_t n_gblocks = (n + kGrainBlock - 1) / kGrainBlock;
    std::vector<std::array<double, 6>> kinetic(kick ? n_gblocks : 0);
#pragma omp parallel for schedule(static)
    for (index_t bk = 0; bk < n_gblocks; ++bk) {
      std::array<double, 6> acc{};
      for (index_t i = bk * kGrainBlock; i < std::min(n, (bk + 1) * kGrainBlock); ++i) {
        if (gather) {
          Vec3 f = Vec3::Zero(), tq = Vec3::Zero();
          for (index_t k = load_offset[i]; k < load_offset[i + 1]; ++k) {
            f += grain_load[k].force;
            tq += grain_load[k].torque;
          }
          force[i] = f;
          torque[i] = tq;
        }
        if (kick) {
          v[i] += (0.5 * kick_dt / mass[i]) * force[i];
          w[i] += (0.5 * kick_dt / inertia[i]) * torque[i];
          if (keep != 1.0) {
            v[i] *= keep;
            w[i] *= keep;
          }
          add_kinetic(acc, i);
        }
      }
      if (kick) kinetic[bk] = acc;
    }
    if (kick) set_kinetic_stress(kinetic);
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
