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


@pytest.mark.parametrize("cell_mass_fraction", [None, 1e-4])
def test_isotropic_stress_control_reaches_target_and_hertz_lattice(cell_mass_fraction):
    mat = dem.Material(mu=0.3)
    target = 1e6
    a0 = math.sqrt(2) * D * (1 - 1e-4)
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a0), mat)
    cell_mass = None if cell_mass_fraction is None else cell_mass_fraction * float(sim.masses.sum())
    report = sim.compress(target, "isotropic", inertial_number=1e-3, max_steps=400_000, cell_mass=cell_mass)
    assert report.converged, str(report)
    if cell_mass is not None:
        # the light cell is in the regime where the contacts' dashpots, taken explicitly in the
        # cell's equation of motion, would be unstable (dt c_v / M > 2, c_v = A eta / L): the
        # cell update must take them implicitly to get here
        c_v = sim.cell[0] ** 2 * np.array(sim._core.affine_viscosity)[0] / sim.cell[0]
        assert sim.dt * c_v / cell_mass > 2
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


def test_affine_viscosity_is_the_dashpot_stress_per_strain_rate():
    """The cell update takes the contacts' dashpots implicitly through affine_viscosity,
    eta_a = (1/V) sum eta_N n_a^4 |r|^2 = -d sigma_aa / d eps_dot_a.  On a compressed FCC crystal
    at rest: 16 of the 24 contacts per cube have n_1^2 = 1/2 and |r|^2 = a^2 / 2, so
    eta_1 = 2 eta_N / a with eta_N = 2 zeta sqrt(m_ij K_N), m_ij = m / 2; and a cell strain rate
    changes sigma_11 by exactly -eta_1 eps_dot_1 (the dashpots are linear; none is clipped)."""
    mat = dem.Material(mu=0.3, damping_ratio=0.98)
    a = math.sqrt(2) * D * (1 - 1e-3)
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a), mat)
    h = D - a / math.sqrt(2)
    kn = 0.5 * mat.E_tilde * math.sqrt(D * h)
    eta_n = 2 * mat.damping_ratio * math.sqrt(0.5 * float(mat.mass(D / 2)) * kn)
    eta = np.array(sim._core.affine_viscosity)
    # K_N and m_ij to round-off (h = D - |r| relative eps |r| / h, halved by the square root)
    tol = 8 * np.finfo(float).eps * D / h
    np.testing.assert_allclose(eta, 2 * eta_n / a, rtol=tol)

    sigma0 = np.array(sim._core.stress)
    eps_dot = 1e-7 / sim.dt                       # small: the viscous force stays below 1 % of F_N
    sim._core.cell_rate = np.array([eps_dot * sim.cell[0], 0.0, 0.0])
    sim._core.compute_forces(0.0)                 # no time step: the tangential springs stay put
    dsigma = np.array(sim._core.stress)[0, 0] - sigma0[0, 0]
    viscous_share = eta[0] * eps_dot / sigma0[0, 0]
    assert 1e-4 < viscous_share < 1e-2
    # round-off of the difference of two stresses, relative to the difference
    np.testing.assert_allclose(dsigma, -eta[0] * eps_dot, rtol=64 * np.finfo(float).eps / viscous_share)


def test_static_stress_is_the_stress_with_the_cell_stopped(rng):
    """static_stress() removes exactly what the dashpots give the cell's strain rate: it equals
    the stress of the same grains, same velocities, in a cell at rest (a fresh evaluation with
    no cell rate), to round-off, while stress() differs from it by the viscous part."""
    mat = dem.Material(mu=0.3, damping_ratio=0.98)
    a = math.sqrt(2) * D * (1 - 1e-3)
    sim = dem.Simulation(dem.fcc_packing(3, D, lattice_constant=a), mat)
    v = rng.normal(size=(sim.n, 3)) * 1e-6
    sim._core.velocities = v
    sim._set_control(modes=["stress"] * 3, target_stress=[1e6] * 3)
    sim._core.cell_rate = np.array([-3e-7, 1e-7, 2e-7]) / sim.dt * sim.cell   # strain rates ~1e-7 per step
    sim._core.compute_forces(0.0)
    moving = np.array(sim._core.contact_stress)
    static = sim.static_stress() - np.array(sim._core.kinetic_stress)
    sim._core.cell_rate = np.zeros(3)
    sim._core.compute_forces(0.0)
    at_rest = np.array(sim._core.contact_stress)
    scale = np.abs(at_rest).max()
    assert np.abs(moving - at_rest).max() > 1e-4 * scale           # the cell's motion shows in stress()
    np.testing.assert_allclose(static, at_rest, rtol=0, atol=64 * np.finfo(float).eps * scale)
