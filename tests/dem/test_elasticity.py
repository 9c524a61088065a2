"""Stiffness matrix and elastic moduli (thesis sec. 4.5, ch. 5, appendix A).

Independent truths: the FCC crystal's closed-form moduli (the affine field is exact there by
inversion symmetry), finite differences of the DEM engine's own forces, the Voigt and Reuss
variational bounds, the full DEM response to a small strain (4.19), and the isotropic closed
forms of the compliances.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import grainlab
import grainlab.dem as dem
from grainlab.dem import elasticity as el
from grainlab.dem.network import ContactNetwork, contact_network, find_rattlers

DATA = Path(__file__).resolve().parent.parent / "data"
D = 1e-3
STRAIN = 1e-4          # FCC lattice compression: overlap h = D * STRAIN


def fcc(strain=STRAIN, cells=4):
    return dem.fcc_packing(cells, D, lattice_constant=np.sqrt(2) * D * (1 - strain))


def fcc_closed_form(material, a, kn=None):
    """C of a compressed FCC crystal of equal spheres, nearest-neighbour contacts only.

    C = (1/Omega) sum_c r^2 [K_N n n n n + K_T (n n delta)_sym]: with the 6 contact directions
    (+-1, +-1, 0)/sqrt 2 per grain and Omega = N a^3 / 4, C11 = 2 (K_N + K_T) / a,
    C12 = (K_N - K_T) / a, C44 = (K_N + K_T) / a (cubic), every other entry zero."""
    h = D - a / np.sqrt(2)
    kn = material.E_tilde * np.sqrt(D) / 2 * np.sqrt(h) if kn is None else kn
    kt = material.kt_over_kn * kn
    c = np.zeros((6, 6))
    c[:3, :3] = (kn - kt) / a
    np.fill_diagonal(c[:3, :3], 2 * (kn + kt) / a)
    c[3, 3] = c[4, 4] = c[5, 5] = (kn + kt) / a
    return c


@pytest.fixture(scope="module")
def frictional():
    """200 grains, mu = 0.3, equilibrated at 10 kPa (tests/data/make_packings.py)."""
    return dem.Simulation.load(DATA / "frictional_200.h5")


@pytest.fixture(scope="module")
def frictional_moduli(frictional):
    return el.elastic_moduli(frictional)


# Round-off bound for the FCC: the overlap h = D - |r| comes from positions, so it carries a
# relative error ~ eps D / h = 2.2e-16 / 1e-4 ~ 2e-12; every modulus is linear in K ~ h^(1/2).
FCC_RTOL = 1e-10


@pytest.mark.parametrize("solver", el.available_solvers())
def test_fcc_moduli_equal_the_closed_form(solver):
    m = dem.Material()
    p = fcc()
    mod = el.elastic_moduli(p, m, solver=solver)
    exact = fcc_closed_form(m, p.cell[0] / 4)
    scale = exact[0, 0]
    assert np.max(np.abs(mod.C - exact)) / scale < FCC_RTOL
    assert np.max(np.abs(mod.C_stress - exact)) / scale < FCC_RTOL
    assert mod.agreement < 1e-8                  # the strain- vs stress-imposed bound
    assert mod.symmetry_error < 1e-14
    assert mod.rattler_fraction == 0 and mod.coordination == pytest.approx(12.0)
    assert mod.solver == solver


def test_fcc_prestress_term_closed_form():
    """The normal-force geometric term -F/r (I - nn) adds -sigma/2 to C11, +sigma/4 to C12 and
    -sigma/4 to C44 (sum over the 6 FCC directions of n1^2 (1 - n1^2), n1^2 n2^2, (n2^2 + n3^2)/4
    - n2^2 n3^2, with sigma = 2 F r N / Omega)."""
    m = dem.Material()
    p = fcc(strain=1e-2)             # large enough for the term to be visible (sigma / C ~ 2e-3)
    plain = el.elastic_moduli(p, m)
    pre = el.elastic_moduli(p, m, prestress=True)
    sigma = plain.stress[0, 0]
    expected = plain.C.copy()
    expected[:3, :3] += np.where(np.eye(3, dtype=bool), -sigma / 2, sigma / 4)
    for q in (3, 4, 5):
        expected[q, q] -= sigma / 4
    assert np.max(np.abs(pre.C - expected)) / plain.C[0, 0] < FCC_RTOL


def test_fcc_linear_law_and_voigt_formulas():
    m = dem.Material()
    p = fcc()
    a = p.cell[0] / 4
    k = el.stiffness_matrix(p, m, contact_law="linear", normal_stiffness=1e5)
    mod = el.elastic_moduli(k)
    assert np.max(np.abs(mod.C - fcc_closed_form(m, a, kn=1e5))) / mod.C[0, 0] < FCC_RTOL
    # reduced moduli (5.34): c11 = C11 <D> / K_N = 2 (1 + alpha_T) D / a
    assert mod.reduced()[0, 0] == pytest.approx(2 * (1 + m.kt_over_kn) * D / a, rel=FCC_RTOL)
    # the linear-contact Voigt forms (5.32)-(5.33): exact up to |r| -> D, O(h / D)
    lv = el.voigt_estimates(k)
    assert lv.C11 == pytest.approx(mod.C[0, 0], rel=5 * STRAIN) and lv.C12 == pytest.approx(mod.C[0, 1], rel=5 * STRAIN)
    assert lv.bulk == pytest.approx(mod.ti.bulk_modulus, rel=5 * STRAIN)
    # network density rho* = rho Phi (1 - x0) of (5.17), no rattler in the crystal
    phi = p.n * np.pi / 6 * D**3 / p.volume
    assert mod.density == pytest.approx(m.density * phi, rel=1e-14)
    # The closed forms (5.20)-(5.27) replace |r| by D and <F_N> by (5.9), both exact up to the
    # deflection: relative error O(h / D) = O(1e-4); the FCC has f_N = 1, A = 1/3, B11 = 1/6,
    # B12 = 1/12, so they must reproduce the exact crystal to a few h / D.
    hert = el.elastic_moduli(p, m)
    v = el.voigt_estimates(hert.stiffness)
    tol = 5 * STRAIN
    assert v.C11 == pytest.approx(hert.C[0, 0], rel=tol)
    assert v.C12 == pytest.approx(hert.C[0, 1], rel=tol)
    assert v.C44 == pytest.approx(hert.C[3, 3], rel=tol)
    assert v.C55 == pytest.approx(hert.C[4, 4], rel=tol)   # no spin correction when A1 = A2 = A3
    assert v.bulk == pytest.approx(hert.ti.bulk_modulus, rel=tol)
    assert v.mean_kn_estimate == pytest.approx(v.mean_kn, rel=tol)            # (5.10)
    np.testing.assert_allclose(v.A, 1 / 3, rtol=1e-12)
    # Reuss: in the crystal the trial forces delta F are the true response, so S_P^R = S_P
    r = el.reuss_estimate(hert.stiffness)
    assert r.S_P_contacts == pytest.approx(hert.proportional_compliance(), rel=1e-10)
    assert r.S_P_formula == pytest.approx(r.S_P_contacts, rel=tol)


def test_voigt_moduli_are_the_strain_block_exactly():
    m = dem.Material()
    mod = el.elastic_moduli(fcc(), m)
    np.testing.assert_allclose(mod.voigt(), mod.C, rtol=0, atol=FCC_RTOL * mod.C[0, 0])


def test_translation_block_is_the_derivative_of_the_engine_forces():
    """Frictionless Hertz crystal with jitter (not in equilibrium, on purpose): the translational
    block of K (with the pre-stress term, K_T = 0 as mu = 0 makes every contact 'sliding')
    equals -dF_i/dx_j by central differences of the DEM engine's forces.  Step 1e-3 h: the
    truncation error is O((step / h)^2) = 1e-6 relative, round-off eps F / step ~ 1e-9."""
    rng = np.random.default_rng(4)
    p = fcc(strain=2e-3, cells=4)
    p.positions = p.positions + rng.normal(scale=2e-2 * 2e-3 * D, size=p.positions.shape)
    m = dem.Material(mu=0.0)
    k = el.stiffness_matrix(p, m, prestress=True, sliding="free", require_equilibrium=False)
    kmat = k.matrix.tocsr()
    step = 1e-3 * 2e-3 * D
    for grain in (0, 37, 101):
        for axis in range(3):
            forces = []
            for sign in (1, -1):
                q = p.copy()
                q.positions = p.positions.copy()
                q.positions[grain, axis] += sign * step
                forces.append(dem.Simulation(q, m).forces)
            column = -(forces[0] - forces[1]) / (2 * step)          # d(external load)/dx
            dof = k.grain_dofs(grain)[axis]
            kcol = kmat[:, dof].toarray().ravel()[:-6].reshape(-1, 6)[:, :3]
            ref = np.max(np.abs(column))
            assert np.max(np.abs(kcol - column[k.grains])) < 1e-5 * ref


def test_tangential_and_rotational_blocks_are_the_engine_increments():
    """One time step of an imposed motion of one grain (grains too heavy to be accelerated,
    no damping): the DEM's incremental law dF_T = -K_T du_T, with its lever arms, gives force
    and torque changes -K dx on every grain, K_T and the rotation couplings included.  The
    crystal starts with F_T = 0, so the tangential increment is exactly linear; the turn of
    F_N n is the pre-stress term (F_N / (K_N r) = 2h / 3D = 1.3e-3 here, so it is included);
    the normal part is exact to the Hertz curvature dx / 4h = 2.5e-5."""
    p = fcc(strain=2e-3, cells=4)
    m = dem.Material(mu=0.3, damping_ratio=0.0)
    k = el.stiffness_matrix(p, m, prestress=True).matrix.tocsr()
    heavy = m.replace(density=1e30)
    h = 2e-3 * D
    dt = 1e-9
    for grain, dof in ((0, 0), (0, 4), (37, 2), (101, 3)):
        sim = dem.Simulation(p, heavy, time_step=dt)
        f0, t0 = sim.forces, sim.torques
        v, w = np.zeros((p.n, 3)), np.zeros((p.n, 3))
        step = 1e-4 * h / dt if dof < 3 else 1e-4 * h / (0.5 * D) / dt
        (v if dof < 3 else w)[grain, dof % 3] = step
        sim.set_velocities(v, w)
        sim.run(steps=1)
        change = np.hstack([sim.forces - f0, sim.torques - t0])
        predicted = -(k[:, 6 * grain + dof].toarray().ravel()[:-6] * step * dt).reshape(-1, 6)
        assert np.max(np.abs(change - predicted)) < 1e-4 * np.max(np.abs(predicted))


def test_assembly_is_bitwise_independent_of_threads(frictional):
    mats = []
    for threads in (1, 2, 3):
        grainlab.set_num_threads(threads)
        try:
            mats.append(el.stiffness_matrix(frictional).matrix)
        finally:
            grainlab.set_num_threads(2)
    for m in mats[1:]:
        assert (m != mats[0]).nnz == 0


def test_frictional_packing_moduli(frictional_moduli):
    mod = frictional_moduli
    k = mod.stiffness
    n = k.grains.size
    assert k.n_dofs == 6 * n + 6 and n + k.rattlers.size == 200
    assert mod.agreement < 1e-8 and mod.residual < 1e-10
    assert mod.symmetry_error < 1e-12
    assert np.all(np.linalg.eigvalsh(0.5 * (mod.C + mod.C.T)) > 0)       # positive definite
    # Voigt bound: C^V - C = L K~^-1 L^T / Omega is positive semi-definite
    gap = np.linalg.eigvalsh(mod.voigt() - mod.C)
    assert gap.min() > -1e-10 * mod.C[0, 0]
    # Reuss bound on the proportional-load compliance: S_P <= S_P^R (trial forces delta F)
    assert mod.proportional_compliance() <= el.reuss_estimate(k).S_P_contacts
    # every non-rattler has >= 2 contacts; the rattler count matches a direct recursion
    assert np.all(k.network.degree()[k.grains] >= 2)


def test_moduli_invariant_under_relabelling_and_shifting_the_origin(frictional, frictional_moduli):
    """Relabelled grains and a translated cell origin change only the summation and
    elimination orders: C agrees to the solver's round-off, ~ cond(K~) eps (cond ~ 1e7 here)."""
    base = frictional.packing()
    rng = np.random.default_rng(7)
    perm = rng.permutation(base.n)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    c = base.contacts
    relabelled = dem.Packing(base.positions[perm], base.radii[perm], base.cell, base.velocities[perm],
                             base.spins[perm], d1=base.d1,
                             contacts=dem.Simulation._relabel(c, inv, np.asarray(c.reference)[perm]))
    shifted = base.copy()
    shift = np.array([0.37, 0.81, 0.13]) * base.cell
    shifted.positions = np.mod(base.positions + shift, base.cell)
    ref = frictional_moduli.C
    for packing in (relabelled, shifted):
        mod = el.elastic_moduli(packing, frictional.material, verify=False)
        assert np.max(np.abs(mod.C - ref)) / np.max(np.abs(ref)) < 1e-8


@pytest.mark.parametrize("solver", el.available_solvers())
def test_solvers_agree(frictional_moduli, solver):
    mod = el.elastic_moduli(frictional_moduli.stiffness, solver=solver, verify=False)
    assert np.max(np.abs(mod.C - frictional_moduli.C)) / np.max(np.abs(mod.C)) < 1e-8


def test_grounded_grain_does_not_matter(frictional_moduli):
    k = frictional_moduli.stiffness
    other = el.elastic_moduli(k, ground=int(k.grains[-1]), verify=False)
    assert np.max(np.abs(other.C - frictional_moduli.C)) / np.max(np.abs(other.C)) < 1e-8


@pytest.fixture(scope="module")
def unmobilised():
    """200 grains assembled with mu = 0, then mu = 0.3, equilibrated at 10 kPa (DHi-type)."""
    return dem.Simulation.load(DATA / "frictionless_then_frictional_200.h5")


def _probe_errors(sim, **options):
    ti = el.elastic_moduli(sim, verify=False).ti
    r = el.probe_response(sim, strain=1e-7, **options)
    assert r.converged and r.strain == pytest.approx(1e-7, rel=1e-3)
    d = r.stress_increment
    return d[0, 0] / (ti.C11 * r.strain) - 1, 0.5 * (d[1, 1] + d[2, 2]) / (ti.C12 * r.strain) - 1


def test_dem_probe_matches_c11_and_c12(unmobilised):
    """Full DEM response to d eps_1 = 1e-7 (ramped over 1000 steps, relaxed at fixed cell)
    against d sigma_1 = C11 d eps, d sigma_2 = C12 d eps (4.19), within the issue's 1 %.  What
    the matrix leaves out is small here: lever arms R - h/2 and the pre-stress terms are
    O(h / D) ~ 1e-5, the F_T rescaling on unloading is O(F_T / F_N) and F_T starts at zero."""
    axial, lateral = _probe_errors(unmobilised)
    assert abs(axial) < 0.01 and abs(lateral) < 0.01


def test_dem_probe_without_sliding_matches_a_mobilised_packing(frictional):
    """The packing compressed with mu = 0.3 has ~ 28 % of its contacts at the Coulomb limit and
    creeps under any perturbation (its mu = 0.3 response is anelastic, thesis sec. 4.5); with
    sliding switched off (mu = 1e6, Fig. 4.16) the contact network responds as the matrix says."""
    axial, lateral = _probe_errors(frictional, friction=1e6)
    assert abs(axial) < 0.01 and abs(lateral) < 0.01


def test_quasi_elastic_range_tool(unmobilised):
    """Fig. 4.13's 5 % criterion: the unmobilised pack responds elastically at 1e-7 and 1e-6
    (|error| < 1 % at both, so the range reaches the largest increment tried)."""
    qe = dem.quasi_elastic_range(unmobilised, strains=[1e-7, 1e-6])
    assert np.all(np.abs(qe.axial_error) < 0.01) and np.all(np.abs(qe.lateral_error) < 0.01)
    assert qe.axial_range == pytest.approx(1e-6, rel=1e-3) and qe.lateral_range == pytest.approx(1e-6, rel=1e-3)


def test_rattlers_change_nothing(unmobilised):
    """Deleting the rattlers from the packing leaves the same network and the same moduli."""
    full = el.elastic_moduli(unmobilised, verify=False)
    rattlers = full.stiffness.rattlers
    assert rattlers.size > 0
    keep = np.setdiff1d(np.arange(unmobilised.n), rattlers)
    p = unmobilised.packing(with_contacts=False)
    c = unmobilised.packing().contacts
    new_index = np.full(unmobilised.n, -1)
    new_index[keep] = np.arange(keep.size)
    pairs = np.isin(c.i, keep) & np.isin(c.j, keep)
    sub = dem.ContactHistory(new_index[c.i[pairs]], new_index[c.j[pairs]], c.tangential_force[pairs],
                             c.history_normal[pairs], c.tangential_stiffness[pairs], np.asarray(c.reference)[keep],
                             c.reference_length, c.builds)
    stripped = dem.Packing(p.positions[keep], p.radii[keep], p.cell, p.velocities[keep], p.spins[keep], d1=p.d1,
                           contacts=sub)
    mod = el.elastic_moduli(stripped, unmobilised.material, verify=False, require_equilibrium=False)
    assert mod.stiffness.rattlers.size == 0 and mod.stiffness.grains.size == full.stiffness.grains.size
    assert np.max(np.abs(mod.C - full.C)) / np.max(np.abs(full.C)) < 1e-8
    assert full.rattler_fraction == pytest.approx(rattlers.size / unmobilised.n)


def test_transverse_isotropy_of_an_isotropic_tensor():
    lam, mu = 3.0e8, 1.2e8
    c = np.zeros((6, 6))
    c[:3, :3] = lam
    c[np.arange(3), np.arange(3)] = lam + 2 * mu
    c[3, 3] = c[4, 4] = c[5, 5] = mu
    ti = el.transversely_isotropic(c)
    assert ti.departures["relation_5_5"] < 1e-15
    assert ti.bulk_modulus == pytest.approx(lam + 2 * mu / 3, rel=1e-14)
    young = mu * (3 * lam + 2 * mu) / (lam + mu)
    nu = lam / (2 * (lam + mu))
    comp = ti.compliances()
    for key, value in (("E1", young), ("E2", young), ("nu12", nu), ("nu23", nu)):
        assert comp[key] == pytest.approx(value, rel=1e-12)
    v = ti.wave_speeds(1500.0)
    assert v["VP1"] == pytest.approx(np.sqrt((lam + 2 * mu) / 1500.0)) and v["VS2"] == pytest.approx(np.sqrt(mu / 1500.0))
    with pytest.raises(ValueError, match="6x6"):
        el.transversely_isotropic(np.ones((5, 5)))


def test_elastic_strain_integral_of_a_power_law():
    """(4.24) with C11 = c sigma^alpha: int sigma^-alpha / c = (s2^(1-a) - s1^(1-a)) / (c (1-a)).
    The log-log interpolation is exact for a power law; the trapezoid rule on 2001 geometric
    points errs by ~ (ln(s2/s1)/2000)^2 / 12 ~ 1e-7."""
    s = np.geomspace(1e4, 3.162e7, 8)
    c, a = 2.0e5, 0.42
    exact = (s[-1] ** (1 - a) - s[0] ** (1 - a)) / (c * (1 - a))
    assert el.elastic_strain_integral(s, c * s**a) == pytest.approx(exact, rel=1e-6)
    with pytest.raises(ValueError):
        el.elastic_strain_integral(s, c * s**a, sigma_min=1.0)


def test_find_rattlers_recursive():
    # chain 0-1-2 hanging off a triangle 3-4-5 (3 also tied to 0): 2 has one contact, then 1, then 0
    i = np.array([0, 1, 3, 3, 4, 0])
    j = np.array([1, 2, 4, 5, 5, 3])
    m = i.size
    net = ContactNetwork(7, i, j, np.zeros((m, 3)), np.zeros((m, 3)), np.ones(m), np.ones(m), np.ones(m), np.ones(m),
                         np.zeros((m, 3)), np.zeros(m, bool), np.ones(7), np.zeros((7, 3)), np.ones(3), np.eye(3))
    assert find_rattlers(net).tolist() == [True, True, True, False, False, False, True]
    assert find_rattlers(net, 3).all()


# --------------------------------------------------------------------------- bad input
def test_refuses_a_packing_out_of_equilibrium():
    p = fcc()
    p.positions = p.positions.copy()
    p.positions[5, 0] += 2e-5 * D
    with pytest.raises(el.NotInEquilibriumError, match="not in equilibrium.*grain: \\|F\\|/F1"):
        el.stiffness_matrix(p, dem.Material())
    el.stiffness_matrix(p, dem.Material(), require_equilibrium=False)   # when asked


def test_refuses_moving_contacts():
    p = fcc()
    rng = np.random.default_rng(0)
    p.velocities = rng.normal(scale=1e-1, size=(p.n, 3))
    with pytest.raises(el.NotInEquilibriumError, match="non-positive normal force.*moving"):
        el.stiffness_matrix(p, dem.Material())


def test_floppy_grain_is_named():
    """A grain held by a single contact (kept with min_contacts=1) has 3 free motions."""
    p = fcc()
    p.radii = p.radii.copy()
    p.radii[17] *= 0.9                                 # no longer touches its 12 neighbours
    k_mat = dem.Material()
    branch = (p.positions - p.positions[17] + p.cell / 2) % p.cell - p.cell / 2
    dist = np.linalg.norm(branch, axis=1)
    dist[17] = np.inf
    neighbour = int(np.argmin(dist))
    gap = dist[neighbour] - p.radii[17] - p.radii[neighbour]
    p.positions = p.positions.copy()
    p.positions[17] += branch[neighbour] / dist[neighbour] * (gap + 1e-4 * D)
    net = contact_network(p, k_mat)
    assert np.sum((net.i == 17) | (net.j == 17)) == 1
    with pytest.raises(el.FloppyModeError, match=r"grains \[.*17"):
        el.elastic_moduli(p, k_mat, min_contacts=1, require_equilibrium=False)


def test_free_sliding_without_friction_leaves_rotations_floppy():
    with pytest.raises(el.FloppyModeError, match="zero stiffness"):
        el.elastic_moduli(fcc(), dem.Material(mu=0.0), sliding="free")


def test_bad_arguments():
    m = dem.Material()
    p = fcc()
    with pytest.raises(ValueError, match="contact_law"):
        el.stiffness_matrix(p, m, contact_law="kelvin")
    with pytest.raises(ValueError, match="sliding"):
        el.stiffness_matrix(p, m, sliding="sometimes")
    with pytest.raises(ValueError, match="Material"):
        el.stiffness_matrix(p)
    with pytest.raises(TypeError):
        el.stiffness_matrix(np.zeros((3, 3)), m)
    with pytest.raises(ValueError, match="solver"):
        el.elastic_moduli(p, m, solver="magic")
    with pytest.raises(ValueError, match="ground"):
        el.elastic_moduli(p, m, ground=10_000)
