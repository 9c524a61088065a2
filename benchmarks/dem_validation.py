"""The DEM engine's validation errors, measured: the scenes of tests/dem, errors printed, not asserted.

The tests check each case against a tolerance derived from the numerics; this script reports
how far inside it the engine is, one JSON line per case, for closing notes and the README:

  hertz_collision        undamped head-on impact at dt = T/2000: peak force, duration, rebound speed
                         against Hertz's closed form (dem.hertz_collision)
  restitution            zeta = 0.98 at T/2000 and T/4000 and their Richardson extrapolation,
                         against the scaled collision equation solved by SciPy
  energy_conservation    agitated FCC crystal, no friction or damping, dt = 5e-4 of the contact
                         period: largest |E - E0| / E0 over 1e5 steps
  fcc_stress             FCC crystal compressed isotropically by 1e-3: (4.6) against the analytic
                         Hertz crystal
  stress_control         isotropic stress control of the FCC crystal to 1 MPa: the stress error and
                         the lattice constant against the analytic Hertz crystal at that pressure
  lammps_impacts         two-grain impacts side by side with LAMMPS (pair_style granular): largest
                         force difference over the history / largest force, damped head-on and
                         frictional oblique with spin (needs the lammps module)

    PYTHONPATH=$PWD/python:$PWD python benchmarks/dem_validation.py
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import grainlab.dem as dem  # noqa: E402
from common import emit  # noqa: E402
from tests.dem.helpers import agitated_crystal  # noqa: E402
from tests.dem.test_contact_law import collide, crossings  # noqa: E402
from tests.dem.test_lammps_crosscheck import R1, R2, side_by_side  # noqa: E402
from tests.dem.test_stress import D, fcc_stress  # noqa: E402

SEED = 20261213   # the tests' rng fixture


def hertz_collision():
    col, _, t, h, f, v = collide(dem.Material(damping_ratio=0.0, mu=0.3), 0.1)
    start, end = crossings(t, h)[:2]
    return {"max_force_rel_error": f.max() / col.max_force - 1, "duration_rel_error": (end - start) / col.duration - 1,
            "max_overlap_rel_error": h.max() / col.max_overlap - 1,
            "rebound_speed_rel_error": (v[-1, 1, 0] - v[-1, 0, 0]) / 0.1 - 1}


def restitution():
    zeta = 0.98
    expected = dem.restitution_from_damping(zeta)
    e = [(collide(dem.Material(damping_ratio=zeta, mu=0.0), 1.0, steps_per_contact=n)[-1][-1, :, 0] @ [-1, 1]) / 1.0
         for n in (2000, 4000)]
    return {"zeta": zeta, "expected": expected, "e_T_over_2000": e[0], "e_T_over_4000": e[1],
            "rel_error_T_over_4000": e[1] / expected - 1, "richardson_rel_error": (2 * e[1] - e[0]) / expected - 1}


def energy_conservation():
    packing, material, skin = agitated_crystal(np.random.default_rng(SEED), mu=0.0, zeta=0.0, skin_fraction=0.1)
    sim = dem.Simulation(packing, material, skin=skin, time_step_fraction=5e-4)
    e0 = sim.energies()["total"]
    errors = []
    sim.run(steps=100_000, callback=lambda s: errors.append(abs(s.energies()["total"] - e0) / e0), every=2000)
    return {"n": packing.n, "steps": 100_000, "max_rel_energy_error": max(errors), "list_builds": int(sim._core.n_builds)}


def fcc_stress_error():
    mat = dem.Material(mu=0.3)
    a = math.sqrt(2) * D * (1 - 1e-3)
    sigma = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a), mat).stress()
    expected = fcc_stress(mat, a)
    return {"diagonal_rel_error": float(np.abs(np.diag(sigma) / expected - 1).max()),
            "off_diagonal_over_diagonal": float(np.abs(sigma - np.diag(np.diag(sigma))).max() / expected)}


def stress_control():
    mat = dem.Material(mu=0.3)
    target = 1e6
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=math.sqrt(2) * D * (1 - 1e-4)), mat)
    report = sim.compress(target, "isotropic", inertial_number=1e-3, max_steps=400_000)
    a_expected = brentq(lambda a: fcc_stress(mat, a) - target, math.sqrt(2) * D * 0.9, math.sqrt(2) * D * (1 - 1e-12))
    return {"converged": bool(report.converged), "steps": sim.steps,
            "stress_rel_error": float(np.abs(np.diag(sim.stress()) / target - 1).max()),
            "lattice_rel_error": float(np.abs(sim.cell / 3 / a_expected - 1).max()),
            "overlap_rel_error": float(np.abs((math.sqrt(2) * D - sim.cell / 3) / (math.sqrt(2) * D - a_expected) - 1).max())}


def lammps_impacts():
    import lammps_peer
    if not lammps_peer.available():
        return {"skipped": "LAMMPS Python module not installed (pip install 'lammps[mpi]')"}
    ours, theirs, *_ = side_by_side(lammps_peer, mu=0.3, zeta=0.5, v_n=0.2, v_t=0.0, spin=(0, 0, 0))
    head_on = float(np.abs(ours - theirs).max() / np.abs(theirs).max())
    ours, theirs, w_ours, w_theirs, h_max = side_by_side(
        lammps_peer, mu=0.3, zeta=0.0, v_n=0.2, v_t=0.15, spin=np.array([[0, 0, 40.0], [0, 0, -25.0]]))
    return {"damped_head_on_max_force_diff_rel": head_on,
            "oblique_max_force_diff_rel": float(np.abs(ours - theirs).max() / np.abs(theirs).max()),
            "oblique_max_spin_diff_rel": float(np.abs(w_ours - w_theirs).max() / np.abs(w_theirs).max()),
            "oblique_lever_arm_bound_3h_over_R": 3 * h_max / min(R1, R2)}


def main():
    for name, case in [("hertz_collision", hertz_collision), ("restitution", restitution),
                       ("energy_conservation", energy_conservation), ("fcc_stress", fcc_stress_error),
                       ("stress_control", stress_control), ("lammps_impacts", lammps_impacts)]:
        t = time.perf_counter()
        emit({"bench": "dem_validation", "case": name, **case(), "wall_s": time.perf_counter() - t})


if __name__ == "__main__":
    main()
