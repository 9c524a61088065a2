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


def _load_benchmark(name):
    """A script of benchmarks/ as a module (they are not a package)."""
    spec = importlib.util.spec_from_file_location(name, _PEER.parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def lammps_peer():
    if not _PEER.exists():
        pytest.skip("benchmarks/lammps_peer.py not in this tree")
    peer = _load_benchmark("lammps_peer")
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


def test_oedometric_strain_path_matches_lammps_to_first_order_in_the_time_step(lammps_peer, dhi_workdir):
    """A periodic pack compressed along x at a constant strain rate, y and z fixed, friction on:
    the deforming cell, the affine motion and the stress (4.6) against ``fix deform ... remap v``.

    Start: the 150-grain DHi state (frictionless equilibrium, so no tangential history to lose
    in LAMMPS's data file), then mu = 0.3, undamped (both Coulomb caps coincide).  LAMMPS moves
    its box at the end of a step (fix deform, end_of_step), so the pairs across the x boundary
    see the image offset of the previous step, off by eps_dot L1 dt: a difference D(dt) of first
    order in dt (we take the images of the current cell).  Checked: the step-0 stresses agree to
    round-off; D halves with dt (the second-order remainder moves the ratio by a few %); and the
    Richardson limit 2 D(dt/2) - D(dt), what is left at dt -> 0, is within the lever-arm
    difference 3 h_max / R of the two-grain test.
    """
    _, prep = dhi_workdir
    sim0 = prep.simulation
    study = _load_benchmark("study_k0_lammps")
    material = sim0.material.replace(mu=0.3, damping_ratio=0.0)
    rate, dt0 = 0.5, 1e-7
    differences, contacts = [], []
    for dt, steps in ((dt0, 4000), (dt0 / 2, 8000)):
        ours = study.grainlab_path(sim0, material, dt, sim0.skin, rate, steps, steps // 4)
        theirs = lammps_peer.oedometric_strain_path(
            sim0.positions, sim0.radii, sim0.cell, material.density, material.E, material.nu, material.mu, 0.0,
            dt, sim0.skin, rate, steps, steps // 4, velocities=sim0.velocities, spins=sim0.spins)
        # L1(t): LAMMPS's exp(-eps_dot t) against our stepwise integration of Ldot = -eps_dot L
        np.testing.assert_allclose(ours["strain"], theirs["strain"], rtol=rate * dt, atol=0)
        differences.append(ours["stress"] - theirs["stress"])
        contacts.append((ours["contacts"], theirs["contacts"]))
        scale = np.abs(theirs["stress"]).max()
    d1, d2 = differences
    assert theirs["stress"][-1, 0] > 3 * theirs["stress"][0, 0]          # a real compression
    np.testing.assert_allclose(d1[0], 0.0, atol=1e-12 * scale)         # same state, summed in another order
    lag = np.abs(d1).max()
    assert lag > 1e-6 * scale                                            # the box lag is resolved
    assert 0.45 < np.abs(d2).max() / lag < 0.55                          # first order in dt
    h_max = max(ours["max_overlap"])
    tol = 3 * h_max / sim0.radii.min()
    assert 1e-6 < tol < 1e-2
    np.testing.assert_allclose(2 * d2 - d1, 0.0, atol=tol * scale)      # the dt -> 0 limit
    for ours_z, theirs_z in contacts:                                    # the same contact network
        np.testing.assert_array_equal(ours_z, theirs_z)
