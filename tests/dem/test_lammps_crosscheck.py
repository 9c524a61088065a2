"""Side by side with LAMMPS (pair_style granular, fix nve/sphere): the same two-grain impacts.

The LAMMPS side (benchmarks/lammps_peer.py) maps our model onto
``hertz/material ... damping coeff_restitution tangential mindlin_rescale/force ... limit_damping``,
which reproduces the Hertz force, the sqrt(m K_N) damping (for zeta < sqrt(5/6)), the Mindlin
stiffness and the unloading rescale exactly, with the same velocity-Verlet scheme.  Two
documented model differences remain, and set the tolerances:
  * slip velocity lever arms: LAMMPS uses R, we use R - h/2 (so a rigid rotation of an
    overlapping pair gives no slip): a relative difference O(h/R) in the tangential increments;
  * the Coulomb cap: LAMMPS mu |F_N total|, we mu F_N elastic; identical without damping.
Everything else agrees to round-off.
"""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

import grainlab.dem as dem

_PEER = Path(__file__).resolve().parents[2] / "benchmarks" / "lammps_peer.py"


@pytest.fixture(scope="module")
def lammps_peer():
    if not _PEER.exists():
        pytest.skip("benchmarks/lammps_peer.py not in this tree")
    spec = importlib.util.spec_from_file_location("lammps_peer", _PEER)
    peer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer)
    if not peer.available():
        pytest.skip("LAMMPS Python module not installed (pip install 'lammps[mpi]')")
    return peer


R1, R2, RHO, E, NU = 0.5e-3, 0.6e-3, 2500.0, 70e9, 0.3


def side_by_side(peer, mu, zeta, v_n, v_t, spin, steps_per_contact=400):
    material = dem.Material(E=E, nu=NU, mu=mu, density=RHO, damping_ratio=zeta)
    duration = dem.hertz_collision(material, R1, R2, v_n).duration
    dt = duration / steps_per_contact
    steps = int(1.6 * steps_per_contact)
    ref = peer.two_grain_impact(R1, R2, RHO, E, NU, mu, zeta, v_n, v_t, dt, steps, spin=spin)
    offset = np.array([4e-3, 5e-3, 5e-3])
    packing = dem.Packing(np.array([ref["position1"][0], ref["position2"][0]]) + offset, [R1, R2], [1.2e-2] * 3,
                          velocities=[ref["velocity1"][0], ref["velocity2"][0]],
                          spins=[ref["omega1"][0], ref["omega2"][0]])
    sim = dem.Simulation(packing, material, time_step=dt)
    ours = [sim.forces[1].copy()]
    omega = [sim.spins.copy()]
    sim.run(steps=steps, callback=lambda s: (ours.append(s.forces[1].copy()), omega.append(s.spins.copy())), every=1)
    ours = np.array(ours)
    n = ref["position2"] - ref["position1"]
    n /= np.linalg.norm(n, axis=1)[:, None]
    theirs = ref["normal_force"][:, None] * n + ref["tangential_force"]
    h_max = ref["overlap"].max()
    return ours, theirs, np.array(omega), np.stack([ref["omega1"], ref["omega2"]], 1), h_max


def test_damped_head_on_impact_matches_lammps_to_round_off(lammps_peer):
    ours, theirs, *_ = side_by_side(lammps_peer, mu=0.3, zeta=0.5, v_n=0.2, v_t=0.0, spin=(0, 0, 0))
    scale = np.abs(theirs).max()
    assert scale > 0
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9 * scale)


def test_frictional_oblique_impact_with_spin_matches_lammps(lammps_peer):
    # sticks, slides and spins; undamped so both Coulomb caps coincide
    ours, theirs, w_ours, w_theirs, h_max = side_by_side(
        lammps_peer, mu=0.3, zeta=0.0, v_n=0.2, v_t=0.15, spin=np.array([[0, 0, 40.0], [0, 0, -25.0]]))
    scale = np.abs(theirs).max()
    tol = 3 * h_max / min(R1, R2)                     # lever-arm difference, O(h / R)
    assert 1e-6 < tol < 1e-2
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=tol * scale)
    np.testing.assert_allclose(w_ours, w_theirs, rtol=0, atol=tol * np.abs(w_theirs).max())
    # the tangential force was really exercised (a third of the normal peak at least)
    tangential = np.linalg.norm(theirs[:, 1:], axis=1)
    assert tangential.max() > 0.3 * 0.3 * np.abs(theirs[:, 0]).max()
