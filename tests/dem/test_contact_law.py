"""The Hertz-Mindlin contact law (4.2)-(4.4) against closed forms, pair by pair.

Dynamic tests integrate a binary collision with velocity Verlet, whose errors are O((w dt)^2):
with dt = T/2000 (T the Hertz duration) that is ~1e-6 relative, and event times (contact start
and end) are located by linear interpolation of the gap, O(dt^2) as well.  Kinematic tests use
grains too heavy to accelerate (helpers.heavy), so the imposed motion is exact and the law is
checked to round-off, or to the geometric order of the imposed path where stated.
"""
import math

import numpy as np
import pytest

import grainlab.dem as dem

from .helpers import BOX, R, heavy, pair

EPS_X = np.finfo(float).eps * BOX   # position round-off in the test cell


def collide(material, v_n, v_t=0.0, steps_per_contact=2000, radii=(R, R)):
    col = dem.hertz_collision(material, radii[0], radii[1], v_n)
    vel = [[0.5 * v_n, 0.5 * v_t, 0.0], [-0.5 * v_n, -0.5 * v_t, 0.0]]
    sim = pair(material, overlap=-1e-12, radii=radii, velocities=vel, time_step=col.duration / steps_per_contact)
    rec = []

    def record(s):
        x = s.positions
        gap = np.linalg.norm(x[1] - x[0]) - sum(radii)
        c = s.contacts()
        rec.append((s.time, -gap, c["normal_force"][0] if len(c["i"]) else 0.0, s.velocities.copy()))

    record(sim)
    sim.run(steps=int(1.5 * steps_per_contact), callback=record, every=1)
    t = np.array([r[0] for r in rec])
    h = np.array([r[1] for r in rec])
    f = np.array([r[2] for r in rec])
    v = np.array([r[3] for r in rec])
    return col, sim, t, h, f, v


def crossings(t, h):
    """Times where the overlap changes sign, linearly interpolated."""
    k = np.nonzero(np.sign(h[1:]) != np.sign(h[:-1]))[0]
    return t[k] - h[k] * (t[k + 1] - t[k]) / (h[k + 1] - h[k])


def test_head_on_hertz_collision_matches_closed_form():
    mat = dem.Material(damping_ratio=0.0, mu=0.3)
    col, sim, t, h, f, v = collide(mat, 0.1)
    inside = h > 0
    # Force-overlap curve (4.2) at every step: the overlap the force implies equals the one the
    # positions give, to the round-off of positions in a 1 cm cell (a few eps x L).
    np.testing.assert_allclose((f[inside] / col.stiffness_coefficient) ** (2 / 3), h[inside], rtol=0, atol=8 * EPS_X)
    start, end = crossings(t, h)[:2]
    assert end - start == pytest.approx(col.duration, rel=1e-5)
    assert f.max() == pytest.approx(col.max_force, rel=1e-5)
    assert h.max() == pytest.approx(col.max_overlap, rel=1e-5)
    # elastic: the relative normal velocity comes back reversed
    assert (v[-1, 1, 0] - v[-1, 0, 0]) == pytest.approx(0.1, rel=1e-6)


@pytest.mark.parametrize("zeta", [0.1, 0.98])
def test_restitution_matches_the_damping_setting_and_is_velocity_independent(zeta):
    """The viscous force sees the half-step velocity (velocity Verlet, as LAMMPS), which makes the
    restitution first order in dt (6e-4 at T/2000 for zeta = 0.98, halving with dt); the
    Richardson extrapolation 2 e(dt/2) - e(dt) removes that term."""
    mat = dem.Material(damping_ratio=zeta, mu=0.0)
    expected = dem.restitution_from_damping(zeta)     # scipy solve_ivp of the scaled equation
    for v_n in (0.01, 1.0):
        e = []
        for n in (2000, 4000):
            *_, v = collide(mat, v_n, steps_per_contact=n)
            e.append((v[-1, 1, 0] - v[-1, 0, 0]) / v_n)
        assert abs(e[1] - expected) < 1e-3 * expected                  # O(dt) at T/4000
        assert 2 * e[1] - e[0] == pytest.approx(expected, rel=1e-4)


def test_damped_collision_never_pulls():
    *_, f, _ = collide(dem.Material(damping_ratio=3.0, mu=0.0), 0.1)
    assert f.min() >= 0.0


def test_polydisperse_pair_uses_effective_diameter():
    mat = dem.Material(damping_ratio=0.0)
    col, sim, t, h, f, v = collide(mat, 0.2, radii=(0.5e-3, 0.6e-3))
    d = 4 * 0.5e-3 * 0.6e-3 / 1.1e-3
    inside = h > 0
    np.testing.assert_allclose((f[inside] / (mat.E_tilde * math.sqrt(d) / 3)) ** (2 / 3), h[inside], rtol=0, atol=8 * EPS_X)
    start, end = crossings(t, h)[:2]
    assert end - start == pytest.approx(col.duration, rel=1e-5)


# --------------------------------------------------------------------------- Mindlin, kinematic
def loaded_pair(mu=0.3, overlap=1e-6, **kw):
    mat = heavy(dem.Material(mu=mu, damping_ratio=0.0, **kw))
    return mat, pair(mat, overlap=overlap, time_step=1e-6)


def hertz(mat, h, d=2 * R):
    k = mat.E_tilde * math.sqrt(d) / 3
    return k * h**1.5, 1.5 * k * h**0.5


def tangential(sim):
    return sim.contacts()["tangential_force"][0]


def test_mindlin_stick_slope_then_coulomb_sliding():
    mat, sim = loaded_pair()
    h = 1e-6
    fn, kn = hertz(mat, h)
    kt = mat.kt_over_kn * kn
    vt = 1e-3                     # m/s, grain 1 slides along +y: 1e-9 m per step
    sim.set_velocities([[0, 0, 0], [0, vt, 0]])
    u, ft, hs = [], [], []

    def rec(s):
        x = s.positions
        u.append(x[1, 1] - x[0, 1])
        ft.append(tangential(s))
        hs.append(2 * R - np.linalg.norm(x[1] - x[0]))

    sim.run(steps=400, callback=rec, every=1)
    u, ft, hs = np.array(u), np.array(ft), np.array(hs)
    u_slide = mat.mu * fn / kt
    # Stick: slope K_T (the force on grain 1 opposes its slip).  The straight imposed path opens
    # the contact by u^2 / 4R (2e-5 of h at u = u_slide / 2), the order of this check.
    stick = u < 0.5 * u_slide
    np.testing.assert_allclose(-ft[stick, 1] / u[stick], kt, rtol=5e-5)
    # Sliding: |F_T| = mu F_N at the current overlap, to round-off
    slide = u > 1.1 * u_slide
    assert slide.sum() > 50
    np.testing.assert_allclose(np.linalg.norm(ft[slide], axis=1), mat.mu * hertz(mat, hs[slide])[0], rtol=1e-9)
    assert sim.contacts()["sliding"][0]


def test_normal_unloading_rescales_tangential_force_and_creates_no_energy():
    mat, sim = loaded_pair(mu=10.0, overlap=2e-6)        # mu large: elastic throughout
    dt = 1e-6
    # 1. tangential load at h1 = 2e-6: u = 1e-9 m
    sim.set_velocities([[0, 0, 0], [0, 1e-9 / (100 * dt), 0]])
    sim.run(steps=100)
    k1 = mat.kt_over_kn * hertz(mat, 2e-6)[1]
    ft1 = tangential(sim)
    energy_loaded = ft1 @ ft1 / (2 * k1)
    # 2. normal unloading to h0 = 1e-6: grain 1 moves away along the (sheared) normal exactly
    n = sim.contacts()["branch"][0]
    n /= np.linalg.norm(n)
    sim.set_velocities([[0, 0, 0], n * 1e-6 / (100 * dt)])
    energies = []
    sim.run(steps=100, callback=lambda s: energies.append(
        tangential(s) @ tangential(s) / (2 * mat.kt_over_kn * hertz(mat, 2 * R - np.linalg.norm(s.positions[1] - s.positions[0]))[1])),
        every=1)
    k0 = mat.kt_over_kn * hertz(mat, 1e-6)[1]
    ft0 = tangential(sim)
    # rescaling rule: F_T follows K_T down, so the stored energy F_T^2 / 2K_T decreases
    np.testing.assert_allclose(np.linalg.norm(ft0), np.linalg.norm(ft1) * k0 / k1, rtol=1e-6)
    assert energies[-1] < energy_loaded and np.all(np.diff(energies) <= 1e-30)
    # without rescaling the stored energy would have grown by k1 / k0 = sqrt(2)
    assert ft1 @ ft1 / (2 * k0) == pytest.approx(energy_loaded * math.sqrt(2), rel=1e-6)


def test_closed_load_cycle_returns_no_work():
    """u out at h0, load to h1, unload to h0, u back: the driver gets no energy back (W <= 0)."""
    mat, sim = loaded_pair(mu=10.0, overlap=1e-6)
    dt = 1e-6
    work = 0.0
    legs = [(0, 1e-9), (-1e-6, 0), (1e-6, 0), (0, -1e-9)]   # (dx along separation, dy tangential)
    for dx, dy in legs:
        sim.set_velocities([[0, 0, 0], [dx / (100 * dt), dy / (100 * dt), 0]])
        for _ in range(100):
            x0 = sim.positions[1].copy()
            f_before = sim.forces[1].copy()
            sim.run(steps=1)
            work += 0.5 * (f_before + sim.forces[1]) @ (sim.positions[1] - x0)   # trapezoid, O(step^2)
    elastic_now = sim.energies()["elastic"]
    fn0 = hertz(mat, 1e-6)[0]
    # the contact gives the driver back at most what it stored minus what it still stores
    assert work + elastic_now - 0.4 * fn0 * 1e-6 <= 1e-6 * 0.4 * fn0 * 1e-6


def sheared_pair():
    """A loaded pair (h = 1e-6 m) sheared elastically by 1e-9 m along y: (material, sim, F_T)."""
    mat, sim = loaded_pair(mu=10.0)
    sim.set_velocities([[0, 0, 0], [0, 1e-9 / 100e-6, 0]])
    sim.run(steps=100)
    return mat, sim, tangential(sim).copy()


def test_objectivity_rigid_rotation_of_a_loaded_pair():
    mat, sim, ft0 = sheared_pair()
    fn0 = sim.contacts()["normal_force"][0]
    # rotate the pair rigidly by 90 degrees about z through its centre: exact chords per step
    c = 0.5 * (sim.positions[0] + sim.positions[1])
    n_steps, omega_dt = 2000, (math.pi / 2) / 2000
    rot = np.array([[math.cos(omega_dt), -math.sin(omega_dt), 0], [math.sin(omega_dt), math.cos(omega_dt), 0], [0, 0, 1]])
    # grains follow exact chords of the circle; the spin sin(phi)/dt matches the chord speed, so
    # the driver itself adds no slip (an exact spin phi/dt would add (phi^2/6) Omega r)
    for _ in range(n_steps):
        x = sim.positions
        sim.set_velocities(((x - c) @ rot.T - (x - c)) / 1e-6, spins=np.tile([0, 0, math.sin(omega_dt) / 1e-6], (2, 1)))
        sim.run(steps=1)
    ft1 = tangential(sim)
    c1 = sim.contacts()
    np.testing.assert_allclose(c1["normal_force"][0], fn0, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ft1), np.linalg.norm(ft0), rtol=1e-6)
    # and the force turned with the pair: F_T0 rotated by 90 degrees about z
    np.testing.assert_allclose(ft1, np.array([-ft0[1], ft0[0], ft0[2]]), atol=1e-6 * np.linalg.norm(ft0))


def test_objectivity_twist_about_the_normal():
    mat, sim, ft0 = sheared_pair()
    # Both grains spin about the contact normal (the exact branch direction: the pair was sheared,
    # so it is tilted by u / 2R from x): a rigid twist, no slip, the stored force turns with it.
    n = sim.contacts()["branch"][0]
    n /= np.linalg.norm(n)
    theta = math.pi / 3
    sim.set_velocities(np.zeros((2, 3)), spins=np.tile(n * theta / (1000 * 1e-6), (2, 1)))
    sim.run(steps=1000)
    ft1 = tangential(sim)
    expected = math.cos(theta) * ft0 + math.sin(theta) * np.cross(n, ft0)
    # per step the twist is applied as an exact rotation: only round-off accumulates
    np.testing.assert_allclose(ft1, expected, rtol=0, atol=1e-12 * np.linalg.norm(ft0))
