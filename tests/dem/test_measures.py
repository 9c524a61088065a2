"""Internal-state measures (thesis sec. 4.3-4.4) on constructed networks with known answers.

Statistical tolerances: for m normals uniform on the sphere, <n1^2> has standard deviation
sqrt(Var(n1^2) / m) = sqrt(4/45 / m); tests allow 5 of them.
"""
from __future__ import annotations

import numpy as np
import pytest

import grainlab.dem as dem
from grainlab.dem import measures as ms
from grainlab.dem.network import ContactNetwork

M = 200_000
SIGMA_N2 = np.sqrt(4.0 / 45.0 / M)


def network(normals, forces, tangential=None):
    m = len(normals)
    n = np.asarray(normals, float)
    t = np.zeros((m, 3)) if tangential is None else tangential
    return ContactNetwork(2 * m, np.arange(m), np.arange(m, 2 * m), n, n * 1e-3, np.full(m, 1e-3), np.full(m, 1e-7),
                          np.asarray(forces, float), np.asarray(forces, float), t, np.zeros(m, bool),
                          np.full(2 * m, 5e-4), np.zeros((2 * m, 3)), np.ones(3), np.eye(3))


def isotropic_normals(rng, m=M):
    v = rng.normal(size=(m, 3))
    return v / np.linalg.norm(v, axis=1)[:, None]


def test_isotropic_normals_have_no_fabric():
    fab = ms.fabric_legendre(isotropic_normals(np.random.default_rng(1)))
    assert abs(fab["c2"]) < 5 * SIGMA_N2
    assert abs(fab["A2"]) < 5 * 15 / 4 * SIGMA_N2


def test_cubic_lattice_fabric_is_exact():
    """Normals +-e1, +-e2, +-e3: <n1^2> = 1/3 and <n1^4> = 1/3 exactly, so c~2 = A2 = 0 and
    A4 = (1/3 - 1/5) 315/64 = 21/32."""
    normals = np.vstack([np.eye(3), -np.eye(3)])
    fab = ms.fabric_legendre(normals)
    assert fab["c2"] == pytest.approx(0.0, abs=1e-15) and fab["A2"] == pytest.approx(0.0, abs=1e-14)
    assert fab["A4"] == pytest.approx(21 / 32, rel=1e-14)


def test_legendre_coefficients_of_a_known_density():
    """|n1| drawn from P(u) = 1 + A2 (3u^2 - 1) + A4 (35u^4 - 30u^2 + 3) by rejection."""
    a2, a4 = 0.15, 0.05
    rng = np.random.default_rng(2)
    u = rng.random(4 * M)
    p = 1 + a2 * (3 * u**2 - 1) + a4 * (35 * u**4 - 30 * u**2 + 3)
    u = u[rng.random(u.size) * p.max() < p][:M]
    phi = rng.random(u.size) * 2 * np.pi
    s = np.sqrt(1 - u**2)
    normals = np.column_stack([u * rng.choice([-1, 1], u.size), s * np.cos(phi), s * np.sin(phi)])
    fab = ms.fabric_legendre(normals)
    # sd of the A2 estimate 15/4 sd(u^2) <~ 15/4 * 0.3 / sqrt(M); of A4 (315/64) sd(u^4) <~ 5 * 0.3 / sqrt(M)
    assert fab["A2"] == pytest.approx(a2, abs=5 * 15 / 4 * 0.3 / np.sqrt(M))
    assert fab["A4"] == pytest.approx(a4, abs=5 * 5 * 0.3 / np.sqrt(M) + 5 * 15 / 4 * 0.3 / np.sqrt(M))


def test_force_anisotropy_of_a_known_angular_force_law():
    """F(u) = 1 + b (3u^2 - 1) on isotropic normals: f~2 = b int_0^1 (3u^4 - u^2) du = 4b/15.
    Bin averaging of a smooth F over 20 bins errs by O(b / 20^2) ~ 1e-3 b."""
    b = 0.3
    normals = isotropic_normals(np.random.default_rng(3))
    u = np.abs(normals[:, 0])
    forces = 1 + b * (3 * u**2 - 1)
    f2 = ms.force_anisotropy(network(normals, forces), bins=20)
    assert f2 == pytest.approx(4 * b / 15, abs=2e-3 * b + 5 * SIGMA_N2)
    # the first-order estimate <f n1^2> - <n1^2> = b (<3u^4> - <u^2>) = 4b/15 on isotropic normals
    assert ms.force_anisotropy(network(normals, forces), method="first_order") == pytest.approx(
        4 * b / 15, abs=5 * b * np.sqrt(1.0 / M))
    # uniform forces: no force anisotropy, whatever the fabric
    assert ms.force_anisotropy(network(normals, np.ones(M)), bins=20) == pytest.approx(0.0, abs=5 * SIGMA_N2)
    with pytest.raises(ValueError, match="empty"):
        ms.force_anisotropy(network(np.array([[1.0, 0, 0]]), [1.0]), bins=4)


def test_force_moments_and_k0_estimate():
    forces = np.array([1.0, 2.0, 3.0, 6.0])
    z = ms.force_moments(network(np.tile([1.0, 0, 0], (4, 1)), forces), [2.0, 1 / 3])
    assert z[0] == pytest.approx(np.mean(forces**2) / 3.0**2)
    assert z[1] == pytest.approx(np.mean(forces ** (1 / 3)) / 3.0 ** (1 / 3))
    assert ms.k0_estimate(0.0, 0.0) == 1.0


@pytest.mark.parametrize("a2, b", [(0.2, 0.0), (0.0, 0.3), (0.25, 0.2), (-0.15, 0.1)])
def test_k0_estimate_against_the_summed_normal_force_stress(a2, b):
    """(4.16)-(4.17) against the stress summed over the contacts (equal lengths, normal forces):
    a contact density 1 + a2 (3u^2 - 1) (rejection sampling) and forces 1 + b (3u^2 - 1).  With
    the first-order f~2 the estimate is exact for such a network, so it must match the summed
    ratio to round-off; with the binned (4.14) f~2 it differs by the neglected c~2 x f~2 term."""
    rng = np.random.default_rng(5)
    n = isotropic_normals(rng, 4 * M)
    u = np.abs(n[:, 0])
    density = 1.0 + a2 * (3.0 * u**2 - 1.0)
    n = n[rng.random(n.shape[0]) * density.max() < density]
    u = np.abs(n[:, 0])
    forces = 1.0 + b * (3.0 * u**2 - 1.0)
    sigma = np.einsum("c,ca,cb->ab", forces, n, n)
    k0 = 0.5 * (sigma[1, 1] + sigma[2, 2]) / sigma[0, 0]
    net = network(n, forces)
    c2 = ms.fabric_legendre(n)["c2"]
    f2 = ms.force_anisotropy(net, method="first_order")
    assert ms.k0_estimate(c2, f2) == pytest.approx(k0, rel=1e-12)
    # the printed denominator 2 + 3 s is off by ~ 3 s / 2 for these anisotropies
    s = c2 + f2
    if abs(s) > 0.02:
        assert abs((2 - 3 * s) / (2 + 3 * s) - k0) > 0.5 * abs(s)


def test_mobilisation():
    normals = np.tile([1.0, 0, 0], (3, 1))
    tangential = np.array([[0, 0.3, 0], [0, 0, 0.15], [0, 0, 0]])
    r = ms.mobilisation(network(normals, [1.0, 1.0, 1.0], tangential), 0.3)
    np.testing.assert_allclose(r, [1.0, 0.5, 0.0])


def test_stress_parts_of_one_contact():
    # a contact along e1 (branch 1 mm) with F_N = 2 N and F_T = 0.3 N along e2, in a unit cell
    net = network([[1.0, 0, 0]], [2.0], np.array([[0, 0.3, 0]]))
    normal, tangential = net.stress_parts()
    expected_n, expected_t = np.zeros((3, 3)), np.zeros((3, 3))
    expected_n[0, 0] = 2.0 * 1e-3
    expected_t[1, 0] = 0.3 * 1e-3           # F_T (x) l: force component 2, branch component 1
    np.testing.assert_array_equal(normal, expected_n)
    np.testing.assert_array_equal(tangential, expected_t)


def test_stress_parts_add_up_to_the_engines_contact_stress(rng):
    """A frictional crystal agitated until its contacts slide: the two parts, summed here over
    the network, add up to the stress the C++ pair loop sums (another order: round-off), and
    the tangential part is really there."""
    from .helpers import agitated_crystal
    packing, material, skin = agitated_crystal(rng, mu=0.3, zeta=0.5)
    sim = dem.Simulation(packing, material, skin=skin)
    sim.run(steps=300)
    net = dem.network.contact_network(sim)
    normal, tangential = net.stress_parts()
    scale = np.abs(net.stress).max()
    np.testing.assert_allclose(normal + tangential, net.stress, rtol=0, atol=1e-12 * scale)
    assert np.abs(tangential).max() > 1e-3 * scale
    st = ms.internal_state(sim)
    lateral = 0.5 * (normal[1, 1] + normal[2, 2]) / normal[0, 0]
    assert st.K0_normal == pytest.approx(lateral, rel=1e-14)


def test_internal_state_of_the_fcc_crystal():
    """Compressed FCC: z = z* = 12, no rattler, K0 = 1, c~2 = f~2 = 0, A4 = (1/6 - 1/5 ...)
    from its 6 directions, <F_N> by (4.8) exact up to |r| = D (h / D = 1e-4)."""
    d = 1e-3
    p = dem.fcc_packing(4, d, lattice_constant=np.sqrt(2) * d * (1 - 1e-4))
    st = ms.internal_state(p, dem.Material())
    assert st.coordination == pytest.approx(12) and st.coordination_star == pytest.approx(12)
    assert st.rattler_fraction == 0 and st.K0 == pytest.approx(1.0, abs=1e-12)
    assert st.K0_normal == pytest.approx(1.0, abs=1e-12)   # frictionless: all of the stress
    assert abs(st.c2) < 1e-14 and np.isnan(st.f2)          # only 2 of the 10 |n1| bins hold contacts
    assert abs(st.f2_first_order) < 1e-12 and st.K0_estimate == pytest.approx(1.0, abs=1e-10)
    # 6 directions (+-1, +-1, 0)/sqrt 2 ...: <n1^4> = 1/6, <n1^2> = 1/3 -> A4 = (1/6 - 1/5) 315/64
    assert st.A4 == pytest.approx((1 / 6 - 1 / 5) * 315 / 64, rel=1e-12)
    assert st.mean_normal_force_estimate == pytest.approx(st.mean_normal_force, rel=3e-4)
    assert st.Z2 == pytest.approx(1.0) and st.void_ratio == pytest.approx(1 / st.solid_fraction - 1)


def test_neighbour_anisotropy_counts_pairs_within_a_gap():
    """Simple cubic lattice of spacing D (1 + g): no contact, the 6 axis neighbours at gap g D,
    12 diagonal ones at (sqrt 2 (1 + g) - 1) D."""
    d, g = 1e-3, 0.01
    k = 6
    grid = np.stack(np.meshgrid(*(np.arange(k),) * 3, indexing="ij"), -1).reshape(-1, 3)
    a = d * (1 + g)
    p = dem.Packing((grid + 0.5) * a, np.full(grid.shape[0], d / 2), np.full(3, k * a))
    out = ms.neighbour_anisotropy(p, [0.0, 1.5 * g * d, 0.5 * d])
    np.testing.assert_allclose(out["z"], [0.0, 6.0, 18.0])
    assert out["c2"][1] == pytest.approx(0.0, abs=1e-14)     # axis neighbours: <n1^2> = 1/3
    assert out["c2"][2] == pytest.approx(0.0, abs=1e-14)     # + 12 face diagonals: still 1/3


def test_fabric_histogram_of_isotropic_normals_is_flat():
    """Uniform on the sphere: |n1| is uniform on [0, 1], density 1 in every bin (binomial
    sd sqrt(bins / M) ~ 0.01 for 20 bins), and both Legendre fits are 1 to their own error."""
    h = ms.fabric_histogram(isotropic_normals(np.random.default_rng(5)), bins=20)
    assert np.max(np.abs(h["density"] - 1)) < 5 * np.sqrt(20 / M)
    assert np.max(np.abs(h["order2"] - 1)) < 5 * 15 / 4 * SIGMA_N2 * 2
    assert np.sum(h["density"] * np.diff(h["edges"])) == pytest.approx(1.0)


def test_mobilisation_profile():
    """Two contacts along e1 (u = 1): one sliding, one at half; one across (u = 0) unloaded."""
    normals = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    tangential = np.array([[0, 0.3, 0], [0, 0, 0.15], [0, 0, 0]])
    prof = ms.mobilisation_profile(network(normals, [1.0, 1.0, 1.0], tangential), 0.3, bins=2)
    np.testing.assert_allclose(prof["mean"], [0.0, 0.75])
    np.testing.assert_allclose(prof["sliding"], [0.0, 0.5])
    np.testing.assert_allclose(prof["count"], [1, 2])
    with pytest.raises(ValueError, match="mu > 0"):
        ms.mobilisation_profile(network(normals, [1.0, 1.0, 1.0], tangential), 0.0)
