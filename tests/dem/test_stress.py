"""Stress tensor (4.6) and stress control on the FCC crystal, whose Hertz response is analytic.

In an FCC crystal of lattice constant a, each sphere has 12 neighbours at a / sqrt(2) along
<110>; under isotropic compression each contact carries F = E~ sqrt(D) / 3 h^{3/2} with
h = D - a / sqrt(2), and (4.6) sums to sigma = 8 F (a / sqrt 2) / a^3 = 4 sqrt(2) F / a^2 on the
diagonal, zero off it.
"""
import math

import numpy as np
import pytest
from scipy.optimize import brentq

import grainlab.dem as dem

D = 1e-3


def fcc_stress(material, a):
    h = D - a / math.sqrt(2)
    return 4 * math.sqrt(2) * material.E_tilde * math.sqrt(D) / 3 * h**1.5 / a**2


@pytest.mark.parametrize("strain", [1e-4, 1e-3, 4e-3])
def test_fcc_stress_matches_hertz_crystal(strain):
    mat = dem.Material(mu=0.3)
    a = math.sqrt(2) * D * (1 - strain)
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a), mat)
    sigma = sim.stress()
    expected = fcc_stress(mat, a)
    # exact up to the round-off of h = D - |r| (eps |r| / h relative, x 1.5 for the power)
    tol = 1.5 * 8 * np.finfo(float).eps * D / (D - a / math.sqrt(2))
    np.testing.assert_allclose(np.diag(sigma), expected, rtol=tol)
    assert np.max(np.abs(sigma - np.diag(np.diag(sigma)))) <= tol * expected
    assert sim.coordination_number() == 12


def test_isotropic_stress_control_reaches_target_and_hertz_lattice():
    mat = dem.Material(mu=0.3)
    target = 1e6
    a0 = math.sqrt(2) * D * (1 - 1e-4)
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a0), mat)
    report = sim.compress(target, "isotropic", inertial_number=1e-3, max_steps=400_000)
    assert report.converged, str(report)
    sigma = sim.stress()
    np.testing.assert_allclose(np.diag(sigma), target, rtol=1e-4)
    # the lattice it settled at is the analytic Hertz crystal at this pressure (an FCC stays
    # affine under isotropic load: all cell lengths equal)
    a_expected = brentq(lambda a: fcc_stress(mat, a) - target, math.sqrt(2) * D * 0.9, math.sqrt(2) * D * (1 - 1e-12))
    np.testing.assert_allclose(sim.cell / 3, a_expected, rtol=1e-4 * (a_expected / (math.sqrt(2) * D - a_expected)) / 1.5)


def test_oedometric_stress_control_moves_only_axis_one():
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=math.sqrt(2) * D * (1 - 1e-4)), dem.Material(mu=0.3))
    cell0 = sim.cell
    report = sim.compress(2e5, "oedometric", max_steps=400_000)
    assert report.converged, str(report)
    assert sim.stress()[0, 0] == pytest.approx(2e5, rel=1e-4)
    assert sim.cell[1] == cell0[1] and sim.cell[2] == cell0[2] and sim.cell[0] < cell0[0]
    assert sim.inertial_number() < 1e-3


def test_strain_rate_control_follows_exponential_cell():
    sim = dem.Simulation(dem.fcc_packing(3, D), dem.Material(mu=0.3))
    l0 = sim.cell[0]
    sim.strain(1e-2, axis=0, steps=1000)     # eps_dot = -Ldot/L = 1e-2 /s
    assert sim.cell[0] == pytest.approx(l0 * math.exp(-1e-2 * sim.time), rel=1e-12)
    assert sim.strain_rate()[0] == pytest.approx(1e-2, rel=1e-12)
    assert sim.cell[1] == l0 and sim.cell[2] == l0


def test_kinetic_stress_term(rng):
    p = dem.fcc_packing(3, D, lattice_constant=1.6 * D)           # a gas: no contact
    p.velocities = rng.normal(size=(p.n, 3))
    sim = dem.Simulation(p, dem.Material())
    sim.run(steps=10)
    assert sim.n_contacts == 0
    v = sim.velocities
    kinetic = np.einsum("i,ia,ib->ab", sim.masses, v, v) / np.prod(sim.cell)
    np.testing.assert_allclose(sim.stress(), kinetic, rtol=1e-13)
