"""Tests of grainlab.tomo.phantoms against independent truth.

Every reference below is computed without the module's ray/quadric code: closed forms (eq. (3.21),
sphere chords, ellipse areas and volumes, hand-computed box chords), scipy.integrate.quad of the
constant or linear field along the ray between boundary crossings found by root finding on the
body's implicit equation, or lattice-counting bounds.
Each tolerance is derived (or, where stated, measured) in the comment next to it.
"""
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from grainlab.tomo.geometry import (ConeBeam3D, Fan2D, Parallel2D, Parallel3D, VectorGeometry,
                                    stage_rotation)
from grainlab.tomo.phantoms import (box_projection, ellipse_image, ellipse_projection,
                                    ellipsoid_projection, ellipsoid_volume, linear_ellipse_image,
                                    linear_ellipse_projection, relative_error, sphere_projection,
                                    sphere_volume, thesis_linear_attenuation)

EPS = np.finfo(np.float64).eps
# max over phi in (0, 1] of |zeta(-1/2, phi)| (Hurwitz zeta), reached at phi = 1: zeta(-1/2) = -0.2079.
# Navot's extension of Euler-Maclaurin: a midpoint/offset rectangle sum of K*sqrt(x) near the end
# x = 0 of its support errs by -zeta(-1/2, phi) K h^(3/2) + O(h^(5/2)), phi the node offset in units of h.
ZETA_HALF = 0.2079


# -- independent helpers ---------------------------------------------------------------------------
def _random_rotation(rng, ndim=3):
    q, r = np.linalg.qr(rng.normal(size=(ndim, ndim)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _perpendicular_frame(d):
    """Unit vectors perpendicular to each row of d (one in 2D, two in 3D)."""
    if d.shape[1] == 2:
        return np.stack([-d[:, 1], d[:, 0]], axis=1), None
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(d, u)


def _random_ray_geometry(rng, n, center, rotation, semi, cone):
    """One-pixel-per-angle VectorGeometry whose rays pass through random interior points.

    Each ray passes through a point at scaled radius <= 0.9 inside the body, so it crosses it
    with a chord of at least 2*sqrt(1 - 0.81)*min(semi): no grazing rays, the boundary crossings
    are transversal and well separated, so the 2001-point scan of _quad_along_ray brackets them.  Cone rays start 30-60 units before that point and stop 20 before to 20 after it; the
    first three stop exactly at the interior point (clipped inside the body), 20 before it
    (before the body, whose extent is < 20 in the tests) and 20 beyond it.
    """
    nd = len(center)
    d = rng.normal(size=(n, nd))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = rng.normal(size=(n, nd))
    w *= (0.9 * rng.uniform(0, 1, (n, 1)) ** (1 / nd)) / np.linalg.norm(w, axis=1, keepdims=True)
    point = center + (w * semi) @ rotation.T
    u, v = _perpendicular_frame(d)
    shape = (1,) if nd == 2 else (1, 1)
    if cone:
        source = point - rng.uniform(30, 60, (n, 1)) * d
        s = rng.uniform(-20, 20, (n, 1))
        s[:3, 0] = [0.0, -20.0, 20.0]
        det = point + s * d
        return VectorGeometry(det_center=det, det_u=u, det_v=v, detector_shape=shape, source=source)
    return VectorGeometry(det_center=point, det_u=u, det_v=v, detector_shape=shape, ray_direction=d)


def _quad_along_ray(field, level, origin, direction, t_lo, t_hi, center, radius):
    """Integral of ``field`` over the part of the ray where ``level <= 0`` (X = origin + t direction).

    ``level`` is the implicit function of a convex body contained in the ball (center, radius),
    vectorised over points (..., ndim).  Its sign changes are bracketed on a grid of 2001 points
    along the ray's chord of the ball (clipped to [t_lo, t_hi]) and refined by brentq; scipy's quad
    then integrates ``field`` (smooth) piece by piece.  (quad straight over the jumps of an
    indicator is not reliable: QUADPACK reported convergence with errors up to 3e-4 there.)
    """
    t_c = float(np.dot(center - origin, direction))
    lo, hi = max(t_c - radius, t_lo), min(t_c + radius, t_hi)
    if hi <= lo:
        return 0.0

    def lev(t):
        return level(origin + np.multiply.outer(t, direction))

    ts = np.linspace(lo, hi, 2001)
    sign = lev(ts) <= 0
    cuts = [brentq(lev, ts[i], ts[i + 1], xtol=1e-14, rtol=4 * EPS)
            for i in np.flatnonzero(sign[1:] != sign[:-1])]
    edges = [lo] + cuts + [hi]
    total = 0.0
    for e0, e1 in zip(edges[:-1], edges[1:]):
        if e1 > e0 and lev(0.5 * (e0 + e1)) <= 0:
            total += quad(lambda t: field(origin + t * direction), e0, e1, epsabs=1e-14, epsrel=1e-13)[0]
    return total


def _level(center, rotation, semi):
    """Implicit function |S^-1 R^T (X - center)|^2 - 1 of an ellipse / ellipsoid."""
    return lambda x: np.sum((((x - center) @ rotation) / semi) ** 2, axis=-1) - 1.0


def _ellipse_vertical_chord(x, a, b, center, angle_deg):
    """Length and midpoint z of the chord of the line x = const through the rotated ellipse.

    From the quadratic form Q = R diag(a^-2, b^-2) R^T: for dx = x - cx the points with
    Q_xx dx^2 + 2 Q_xz dx dz + Q_zz dz^2 <= 1 form dz in mid +- half with mid = -Q_xz dx / Q_zz.
    """
    r = stage_rotation(angle_deg, 2)
    q = r @ np.diag([a ** -2.0, b ** -2.0]) @ r.T
    dx = np.asarray(x, dtype=float) - center[0]
    disc = q[0, 1] ** 2 * dx ** 2 - q[1, 1] * (q[0, 0] * dx ** 2 - 1.0)
    half = np.sqrt(np.maximum(disc, 0.0)) / q[1, 1]
    return 2.0 * half, center[1] - q[0, 1] * dx / q[1, 1]


def _ellipse_321(theta_deg, r, a, b, center=(0.0, 0.0), angle_deg=0.0):
    """Eq. (3.21) in the sample frame.

    At stage angle theta the detector axis is u = R_theta^T e_x = (cos, sin) and the beam
    R_theta^T e_z = (-sin, cos) in (x, z).  The ellipse's local x axis is (cos psi, -sin psi)
    (local -> sample matrix [[c, s], [-s, c]]), so the support half-width along u is R(alpha) with
    alpha = theta + psi and the line sits at r - center.u from the centre.
    """
    th = np.deg2rad(np.asarray(theta_deg, dtype=float))[:, None]
    alpha = th + np.deg2rad(angle_deg)
    big_r = np.sqrt(a ** 2 * np.cos(alpha) ** 2 + b ** 2 * np.sin(alpha) ** 2)
    s = r[None, :] - (center[0] * np.cos(th) + center[1] * np.sin(th))
    x = s / big_r
    return np.where(np.abs(x) <= 1, 2 * a * b / big_r * np.sqrt(np.maximum(1 - x ** 2, 0.0)), 0.0)


def _detector_coords(n, pixel, offset):
    return (np.arange(n) - (n - 1) / 2.0) * pixel + offset


# -- exact projections: closed forms ---------------------------------------------------------------
@pytest.mark.parametrize("center, angle_deg", [((0.0, 0.0), 0.0), ((1.5, -2.25), 25.0), ((-3.0, 0.7), -110.0)])
def test_ellipse_parallel_matches_eq_321(center, angle_deg):
    a, b, mu = 16.0, 12.0, 0.7
    angles = np.arange(0.0, 180.0, 7.5)
    g = Parallel2D(pixel_size=0.37, n_det=101, angles=angles, offset=0.11)
    p = ellipse_projection(g, a, b, center=center, angle_deg=angle_deg, mu=mu)
    assert p.shape == g.projection_shape
    ref = mu * _ellipse_321(angles, _detector_coords(101, 0.37, 0.11), a, b, center, angle_deg)
    # Both sides are closed forms; the only loss is rounding inside a square root that vanishes at
    # the ellipse's edge: P = 2ab/R^2 sqrt(R^2 - s^2) with an O(4 eps a^2) error under the root
    # gives at exact tangency <= 2 mu a^2 / b * sqrt(4 eps) ~ 9e-7 (R >= b), hence atol = 2e-6.
    np.testing.assert_allclose(p, ref, rtol=1e-12, atol=2e-6)
    assert np.count_nonzero(ref) > 0.5 * ref.size


def test_ellipse_parallel_detector_integral_is_area():
    a, b, mu, h = 16.0, 12.0, 0.8, 0.02
    angles = np.arange(0.0, 180.0, 15.0)
    g = Parallel2D(pixel_size=h, n_det=2200, angles=angles, offset=0.37 * h)
    p = ellipse_projection(g, a, b, center=(2.3, -1.7), angle_deg=30.0, mu=mu)
    total = p.sum(axis=1) * h
    # P vanishes like K sqrt(R - |r|) at both support edges, K = 2 sqrt(2) mu a b / R^(3/2) <=
    # 2 sqrt(2) mu a b / min(a, b)^(3/2); elsewhere it is smooth and zero outside, so the rectangle
    # sum errs by <= 2 * ZETA_HALF * K * h^(3/2) (+ O(h^(5/2))): 1.2e-2 here, 2.5e-5 relative.
    # Factor 2 margin for the higher-order terms (the observed error is 0.7x the leading bound).
    k = 2 * math.sqrt(2) * mu * a * b / min(a, b) ** 1.5
    np.testing.assert_allclose(total, mu * math.pi * a * b, rtol=0, atol=2 * 2 * ZETA_HALF * k * h ** 1.5)


def test_ellipsoid_parallel_detector_integral_is_volume(rng):
    semi, mu, h = np.array([15.0, 11.0, 9.0]), 0.5, 0.2
    n = 180
    g = Parallel3D(pixel_size=h, detector_shape=(n, n), angles=[0.0, 37.0, 101.0], offset=(0.3 * h, 0.1 * h))
    p = ellipsoid_projection(g, semi, center=(1.3, -0.4, 0.7), rotation=_random_rotation(rng), mu=mu)
    assert p.shape == (3, n, n)
    assert np.all(p[:, [0, -1], :] == 0) and np.all(p[:, :, [0, -1]] == 0)  # support inside detector
    # The projection vanishes like sqrt(distance) at its elliptic support boundary; the rows that
    # cross it carry a Navot edge error ZETA_HALF K h^(3/2) each, times the row pitch h over ~2c/h
    # rows: O(h^(3/2)) overall (the transverse sum of the smooth row integrals is O(h^2)).
    # The constant for these semi-axes, measured at h = 0.4, 0.2 and 0.1, is <= 8e-4 (relative);
    # tolerance 5e-3 h^(3/2) = 4.5e-4 relative, i.e. > 5x margin.
    vol = 4.0 / 3.0 * math.pi * semi.prod()
    np.testing.assert_allclose(p.sum(axis=(1, 2)) * h * h, mu * vol, rtol=5e-3 * h ** 1.5)


def test_sphere_chords_closed_form():
    radius, mu = 7.5, 1.3
    center = np.array([1.2, -0.8, 2.1])

    def chord_from_distance(g, c):
        o, d, _ = g.rays()
        dist = np.linalg.norm(np.cross(c - o, d), axis=-1)[..., 0]
        return 2 * mu * np.sqrt(np.maximum(radius ** 2 - dist ** 2, 0.0))

    # Near-tangent rays lose half the digits: rounding of O(eps R^2) under the root gives an
    # absolute error ~2 mu sqrt(4 eps R^2) ~ 6e-7, hence atol = 1e-6.
    par = Parallel3D(pixel_size=0.45, detector_shape=(41, 43), angles=[0.0, 33.0, 90.0], offset=(0.1, -0.2))
    p = sphere_projection(par, radius, center, mu)
    # at theta = 0 the ray through pixel (i, j) runs along e_z at (x_j, y_i)
    x = _detector_coords(43, 0.45, 0.1)[None, :]
    y = _detector_coords(41, 0.45, -0.2)[:, None]
    r2 = (x - center[0]) ** 2 + (y - center[1]) ** 2
    np.testing.assert_allclose(p[0], 2 * mu * np.sqrt(np.maximum(radius ** 2 - r2, 0.0)), rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(p, chord_from_distance(par, center), rtol=1e-12, atol=1e-6)
    assert p.max() == pytest.approx(2 * mu * radius, rel=1e-3)

    cone = ConeBeam3D(400.0, 600.0, pixel_size=0.6, detector_shape=(35, 37), angles=[0.0, 71.0, 200.0])
    pc = sphere_projection(cone, radius, center, mu)
    np.testing.assert_allclose(pc, chord_from_distance(cone, center), rtol=1e-12, atol=1e-6)
    assert np.count_nonzero(pc) > 100

    fan = Fan2D(300.0, 500.0, pixel_size=0.5, n_det=61, angles=np.arange(0, 360, 40.0))
    o, d, _ = fan.rays()
    c2 = center[[0, 2]]
    rel = c2 - o[..., 0, :]
    dist = np.abs(rel[..., 0] * d[..., 0, 1] - rel[..., 1] * d[..., 0, 0])
    pf = sphere_projection(fan, radius, c2, mu)
    np.testing.assert_allclose(pf, 2 * mu * np.sqrt(np.maximum(radius ** 2 - dist ** 2, 0.0)), rtol=1e-12, atol=1e-6)


def _parallel_rays(points, directions):
    p = np.asarray(points, dtype=float)
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    u, v = _perpendicular_frame(d)
    return VectorGeometry(det_center=p, det_u=u, det_v=v, detector_shape=(1,) if p.shape[1] == 2 else (1, 1),
                          ray_direction=d)


def test_box_chords_hand_computed():
    # 2D box x in [-2, 3], z in [-1, 4].  Hand values: vertical and horizontal lines cross the full
    # extents (5, 5); the diagonal x = z is inside for x in [-1, 3]: 4 sqrt(2); the direction
    # (3, 4)/5 through O is inside for t in [-5/4, 5]: 6.25; a line above the box misses it, and
    # one lying in the face z = 4 counts as inside (5).
    g2 = _parallel_rays([[0, 0], [0, 1.5], [0, 0], [0, 0], [0, 5], [0, 4]],
                        [[0, 1], [1, 0], [1, 1], [3, 4], [1, 0], [1, 0]])
    mu = 0.9
    np.testing.assert_allclose(box_projection(g2, (-2, -1), (3, 4), mu)[:, 0],
                               mu * np.array([5, 5, 4 * math.sqrt(2), 6.25, 0, 5]), rtol=1e-14, atol=1e-14)
    # 3D box [-1, 1] x [-2, 2] x [0, 3]: along z at (0.5, 0.5): 3; along (1, 1, 1)/sqrt(3) through
    # (0, 0, 1.5) the x slab [-sqrt(3), sqrt(3)] is the tightest: 2 sqrt(3); along y at x = 2: 0;
    # along (1, 2, 0) through (0, 0, 1): y limits t to [-sqrt(5), sqrt(5)] ... x to the same: 2 sqrt(5).
    g3 = _parallel_rays([[0.5, 0.5, -10], [0, 0, 1.5], [2, 0, 1], [0, 0, 1]],
                        [[0, 0, 1], [1, 1, 1], [0, 1, 0], [1, 2, 0]])
    np.testing.assert_allclose(box_projection(g3, (-1, -2, 0), (1, 2, 3))[:, 0, 0],
                               [3, 2 * math.sqrt(3), 0, 2 * math.sqrt(5)], rtol=1e-14, atol=1e-14)
    # Cone rays from (0, 0, -10): to (0, 0, 1) the ray stops inside the box after 1; to (0, 0, -1)
    # it stops before it; to (0.5, 0, 5) it is inside for u in [2/3, 13/15] of |p - s| = sqrt(225.25).
    src = np.array([[0.0, 0, -10]] * 3)
    det = np.array([[0.0, 0, 1], [0, 0, -1], [0.5, 0, 5]])
    gc = VectorGeometry(det_center=det, det_u=[[1.0, 0, 0]] * 3, det_v=[[0.0, 1, 0]] * 3,
                        detector_shape=(1, 1), source=src)
    np.testing.assert_allclose(box_projection(gc, (-1, -2, 0), (1, 2, 3))[:, 0, 0],
                               [1, 0, 0.2 * math.sqrt(225.25)], rtol=1e-13, atol=1e-13)


def test_rotation_conventions():
    # Ellipse: local x maps to R(psi) e_x = (cos psi, -sin psi) in (x, z) with R = [[c, s], [-s, c]].
    psi = 30.0
    ax = np.array([math.cos(math.radians(psi)), -math.sin(math.radians(psi))])
    other = np.array([math.cos(math.radians(psi)), math.sin(math.radians(psi))])
    g = _parallel_rays([[0.0, 0.0], [0.0, 0.0]], [ax, [-ax[1], ax[0]]])
    np.testing.assert_allclose(ellipse_projection(g, 5.0, 0.3, angle_deg=psi)[:, 0], [10.0, 0.6], rtol=1e-13)
    img = ellipse_image((81, 81), 0.1, 5.0, 0.3, angle_deg=psi)
    iz, ix = (np.round((4 * ax[::-1] + 4.0) / 0.1)).astype(int)
    jz, jx = (np.round((4 * other[::-1] + 4.0) / 0.1)).astype(int)
    assert img[iz, ix] == 1.0 and img[jz, jx] == 0.0
    # Ellipsoid: ``rotation`` maps local to sample, so its columns are the local axes.
    rot = _random_rotation(np.random.default_rng(5))
    g3 = _parallel_rays([[0.0, 0.0, 0.0]] * 3, rot.T)
    np.testing.assert_allclose(ellipsoid_projection(g3, (3.0, 2.0, 1.0), rotation=rot)[:, 0, 0], [6, 4, 2],
                               rtol=1e-13)


# -- exact projections against quadrature along random rays ---------------------------------------
@pytest.mark.parametrize("cone", [False, True])
def test_ellipse_and_linear_ellipse_vs_quad(rng, cone):
    a, b = 9.0, 5.0
    center = np.array([1.7, -2.2])
    angle = 37.0
    rot = stage_rotation(angle, 2)
    g = _random_ray_geometry(rng, 24, center, rot, np.array([a, b]), cone)
    grad, mu0 = np.array([0.03, -0.05]), 0.8
    p = ellipse_projection(g, a, b, center, angle, mu=1.3)[:, 0]
    pl = linear_ellipse_projection(g, a, b, grad, mu0, center, angle)[:, 0]
    o, d, t_max = g.rays()
    t_lo = 0.0 if cone else -np.inf
    semi = np.array([a, b])
    ref = np.empty(24)
    ref_l = np.empty(24)
    level = _level(center, rot, semi)
    for k in range(24):
        args = (level, o[k, 0, 0], d[k, 0, 0], t_lo, t_max[k, 0, 0], center, a + 1.0)
        ref[k] = _quad_along_ray(lambda x: 1.3, *args)
        ref_l[k] = _quad_along_ray(lambda x: mu0 + grad @ (x - center), *args)
    # brentq places each boundary crossing to ~1e-14 (the rays cross transversally: they pass
    # through interior points), quad is exact to ~1e-13 on the constant / linear pieces, and the
    # closed form loses ~eps * |t| ~ 1e-14 * 60 in the root sums: atol = 1e-10 (values ~ 1 - 20).
    np.testing.assert_allclose(p, ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(pl, ref_l, rtol=0, atol=1e-10)
    if cone:
        assert ref[0] > 0 and ref[1] == 0 and ref[2] > 0
    else:
        assert np.all(ref > 0)


@pytest.mark.parametrize("cone", [False, True])
def test_ellipsoid_vs_quad(rng, cone):
    semi = np.array([6.0, 4.0, 2.5])
    center = np.array([0.5, -1.0, 2.0])
    rot = _random_rotation(rng)
    n = 16
    g = _random_ray_geometry(rng, n, center, rot, semi, cone)
    p = ellipsoid_projection(g, semi, center, rot, mu=0.6)[:, 0, 0]
    o, d, t_max = g.rays()
    t_lo = 0.0 if cone else -np.inf
    level = _level(center, rot, semi)
    ref = np.array([_quad_along_ray(lambda x: 0.6, level, o[k, 0, 0, 0], d[k, 0, 0, 0],
                                    t_lo, t_max[k, 0, 0, 0], center, semi.max() + 1.0) for k in range(n)])
    # as in the 2D test: crossings to ~1e-14 by brentq, exact quadrature of the constant pieces
    np.testing.assert_allclose(p, ref, rtol=0, atol=1e-10)
    if cone:  # rays 0, 1, 2 stop inside, before and beyond the body
        assert ref[0] > 0 and ref[1] == 0 and ref[2] > 0
    else:
        assert np.all(ref > 0)


def test_cone_rays_are_clipped_to_source_pixel_segment():
    a, b = 6.0, 4.0
    # 2D: the detector at z = -50 lies between the source (z = -100) and the objects at O: zero.
    fan_before = VectorGeometry(det_center=[[0.0, -50.0]], det_u=[[0.5, 0.0]], detector_shape=(21,),
                                source=[[0.0, -100.0]])
    grad, mu0 = thesis_linear_attenuation(a)
    for p in (ellipse_projection(fan_before, a, b), linear_ellipse_projection(fan_before, a, b, grad, mu0),
              sphere_projection(fan_before, 5.0), box_projection(fan_before, (-3, -3), (3, 3))):
        assert p.shape == (1, 21) and np.all(p == 0.0)
    # Objects behind the source (the full line would cross them) are not seen either.
    behind = VectorGeometry(det_center=[[0.0, 100.0]], det_u=[[0.5, 0.0]], detector_shape=(21,),
                            source=[[0.0, -100.0]])
    assert np.all(ellipse_projection(behind, a, b, center=(0.0, -150.0)) == 0.0)
    assert np.all(box_projection(behind, (-3, -153), (3, -147)) == 0.0)
    # Detector through the centre: the central ray only sees the near half of the chord.
    half = VectorGeometry(det_center=[[0.0, 0.0]], det_u=[[1.0, 0.0]], detector_shape=(1,), source=[[0.0, -100.0]])
    assert ellipse_projection(half, a, b)[0, 0] == pytest.approx(b, rel=1e-12)
    assert ellipse_projection(half, a, b, angle_deg=90.0)[0, 0] == pytest.approx(a, rel=1e-12)
    # linear field along the central ray x = 0: integral of mu0 + (2/(7a)) z over z in [-b, 0]
    assert linear_ellipse_projection(half, a, b, grad, mu0)[0, 0] == pytest.approx(
        mu0 * b - grad[1] * b ** 2 / 2, rel=1e-12)
    # 3D: source at z = -100, detector at z = 50; objects beyond the detector or behind the source
    cone = ConeBeam3D(100.0, 150.0, pixel_size=0.5, detector_shape=(9, 11), angles=[0.0])
    assert np.all(ellipsoid_projection(cone, (3, 2, 1), center=(0, 0, 80.0)) == 0.0)
    assert np.all(sphere_projection(cone, 3.0, center=(0, 0, -120.0)) == 0.0)
    assert ellipsoid_projection(cone, (3, 2, 1))[0, 4, 5] == pytest.approx(2.0, rel=1e-12)
    half3 = VectorGeometry(det_center=[[0.0, 0.0, 0.0]], det_u=[[1.0, 0, 0]], det_v=[[0, 1.0, 0]],
                           detector_shape=(1, 1), source=[[0.0, 0.0, -100.0]])
    assert sphere_projection(half3, 3.0)[0, 0, 0] == pytest.approx(3.0, rel=1e-12)


# -- integrated beam ------------------------------------------------------------------------------
def test_subrays_one_is_lumped_and_slab_is_exact():
    a, b = 16.0, 12.0
    angles = np.array([0.0, 40.0])
    g = Parallel2D(1.0, 40, angles, offset=0.3)
    lumped = ellipse_projection(g, a, b, subrays=1)
    np.testing.assert_allclose(lumped, _ellipse_321(angles, _detector_coords(40, 1.0, 0.3), a, b),
                               rtol=1e-12, atol=2e-6)  # atol: see test_ellipse_parallel_matches_eq_321
    # A slab much wider than the detector footprint: every sub-ray has the same chord, so
    # -log(mean(exp(-P))) must give the slab value exactly (theta = 0: rays along e_z, chord = 5
    # computed without rounding) or to rounding (oblique: chord 5 / cos(30 deg)).
    mu = 0.37
    g2 = Parallel2D(1.0, 40, [0.0, 30.0])
    p2 = box_projection(g2, (-500, -2.5), (500, 2.5), mu, subrays=7)
    assert np.all(p2[0] == mu * 5.0)
    np.testing.assert_allclose(p2[1], mu * 5.0 / math.cos(math.radians(30.0)), rtol=1e-14)
    g3 = Parallel3D(1.0, (6, 8), [0.0, 30.0])
    p3 = box_projection(g3, (-500, -500, -2.5), (500, 500, 2.5), mu, subrays=5)
    assert np.all(p3[0] == mu * 5.0)
    np.testing.assert_allclose(p3[1], mu * 5.0 / math.cos(math.radians(30.0)), rtol=1e-14)


def test_integrated_beam_matches_quadrature_of_intensity():
    a, b, mu, h = 16.0, 12.0, 0.1, 1.0
    n = 1000
    g = Parallel2D(h, 40, [0.0], offset=0.3)
    p = ellipse_projection(g, a, b, mu=mu, subrays=n)[0]
    lumped = ellipse_projection(g, a, b, mu=mu)[0]
    r = _detector_coords(40, h, 0.3)

    def profile(x):  # eq. (3.21) at theta = 0: P(x) = mu 2 b sqrt(1 - (x/a)^2)
        return mu * 2 * b * math.sqrt(max(1 - (x / a) ** 2, 0.0))

    # pixel 35 holds the support edge x = a = 16 (it spans [15.3, 16.3]); pixel 20 is interior
    for j in (35, 20, 5, 39):
        lo, hi = r[j] - h / 2, r[j] + h / 2
        pts = [x for x in (-a, a) if lo < x < hi]
        mean_i = quad(lambda x: math.exp(-profile(x)), lo, hi, points=pts or None, epsabs=1e-14,
                      epsrel=1e-13, limit=200)[0] / h
        mean_p = quad(profile, lo, hi, points=pts or None, epsabs=1e-14, epsrel=1e-13, limit=200)[0] / h
        exact = -math.log(mean_i)
        # midpoint rule with n sub-rays (step h/n) on exp(-P), which behaves like
        # 1 - mu K sqrt(a - x) at the edge, K = 2 sqrt(2) b / sqrt(a): Navot error
        # <= ZETA_HALF mu K (h/n)^(3/2) on the integral (the regular end adds O((h/n)^2) ~ 1e-7);
        # divided by h * mean_i for -log.  Factor 2 margin, plus 1e-7 for the regular terms.
        k = 2 * math.sqrt(2) * b / math.sqrt(a)
        tol = 2 * ZETA_HALF * mu * k * (h / n) ** 1.5 / (h * mean_i) + 1e-7
        assert abs(p[j] - exact) <= tol, (j, p[j], exact, tol)
        # Jensen: -log(mean(exp(-P))) <= mean(P), with a visible gap where P varies a lot
        assert p[j] <= mean_p + tol
        if j == 35:
            assert mean_p - p[j] > 100 * tol and abs(lumped[j] - profile(r[j])) < 1e-12


# -- discretisations --------------------------------------------------------------------------------
def test_image_index_and_origin_conventions():
    # [z, x] arrays; default origin centres the image: x centres -3..3, z centres -2..2.
    img = ellipse_image((5, 7), 1.0, 3.01, 0.4)
    ref = np.zeros((5, 7))
    ref[2, :] = 1.0
    np.testing.assert_array_equal(img, ref)
    # rotated by 90 deg, the local x axis runs along -e_z: a column
    img = ellipse_image((5, 7), 1.0, 2.01, 0.4, angle_deg=90.0)
    ref = np.zeros((5, 7))
    ref[:, 3] = 1.0
    np.testing.assert_array_equal(img, ref)
    # origin = centre of pixel [0, 0] in (x, z): the disc at (x, z) = (2, 1) is pixel [z=1, x=2]
    img = ellipse_image((5, 7), 1.0, 0.1, 0.1, center=(2.0, 1.0), origin=(0.0, 0.0), mu=2.5)
    assert img[1, 2] == 2.5 and img.sum() == 2.5
    # a centre exactly on the boundary counts as inside: the unit circle on a unit grid is a plus
    ref = np.array([[0.0, 1, 0], [1, 1, 1], [0, 1, 0]])
    np.testing.assert_array_equal(ellipse_image((3, 3), 1.0, 1.0, 1.0), ref)
    np.testing.assert_array_equal(sphere_volume((3, 3), 1.0, 1.0), ref)
    # per-axis voxel size in (x, z) order: z centres -4, -2, 0, 2, 4
    img = ellipse_image((5, 7), (1.0, 2.0), 0.4, 4.01)
    ref = np.zeros((5, 7))
    ref[:, 3] = 1.0
    np.testing.assert_array_equal(img, ref)
    # 3D [z, y, x]: centre of voxel [z=2, y=1, x=3] with origin (x, y, z) and voxel (0.5, 1, 2)
    vol = sphere_volume((3, 4, 5), (0.5, 1.0, 2.0), 0.2, center=(10 + 3 * 0.5, 20 + 1.0, 30 + 2 * 2.0),
                        origin=(10.0, 20.0, 30.0))
    assert vol[2, 1, 3] == 1.0 and vol.sum() == 1.0
    vol = ellipsoid_volume((3, 4, 5), 1.0, (2.01, 0.3, 0.3))
    # the default origin puts the centre of a (3, 4, 5) grid between y-voxels 1 and 2: no voxel
    # centre has y = 0, so a thin ellipsoid along x at y = z = 0 is empty; shifted by 0.5 in y it
    # fills row [z=1, y=2, :].
    assert vol.sum() == 0.0
    vol = ellipsoid_volume((3, 4, 5), 1.0, (2.01, 0.3, 0.3), center=(0.0, 0.5, 0.0))
    assert vol[1, 2, :].sum() == 5.0 and vol.sum() == 5.0
    assert ellipse_image((5, 7), 1.0, 3.0, 2.0, dtype=np.float32).dtype == np.float32


@pytest.mark.parametrize("k", [1, 3, 10])
def test_ellipse_image_columns_and_area(k):
    a, b, mu = 16.0, 12.0, 0.9
    hx, hz = 1.0, 1.3
    center, angle = np.array([1.37, -0.61]), 28.0
    shape = (36, 46)
    img = ellipse_image(shape, (hx, hz), a, b, center, angle, mu, supersample=k)
    assert np.all(img[[0, -1], :] == 0) and np.all(img[:, [0, -1]] == 0)
    x = (np.arange(shape[1]) - (shape[1] - 1) / 2) * hx
    # Per column: a voxel column averages k sub-columns at x_j + offsets, and in each the number of
    # sub-centres (spacing hz/k) inside a chord of length L is within 1 of L / (hz/k).  So
    # |sum_i img[i, j] hz - mu mean(chords)| < mu hz / k (plus rounding).
    sub = ((np.arange(k) + 0.5) / k - 0.5) * hx
    chords = _ellipse_vertical_chord(x[:, None] + sub[None, :], a, b, center, angle)[0].mean(axis=1)
    col_err = np.abs(img.sum(axis=0) * hz - mu * chords)
    assert np.all(col_err < mu * hz / k * (1 + 1e-9))
    # Area: the column bound over the hit columns plus the midpoint-rule error of the sum of the
    # chords (a parallel projection, see test_ellipse_parallel_detector_integral_is_area) with
    # step hx / k.  Both shrink with k (O(h/k) and O((h/k)^(3/2))).
    r_x = math.hypot(a * math.cos(math.radians(angle)), b * math.sin(math.radians(angle)))
    n_cols = np.count_nonzero(np.abs(x - center[0]) <= r_x + hx / 2)
    kk = 2 * math.sqrt(2) * mu * a * b / min(a, b) ** 1.5
    bound = n_cols * mu * hz / k * hx + 2 * 2 * ZETA_HALF * kk * (hx / k) ** 1.5
    assert abs(img.sum() * hx * hz - mu * math.pi * a * b) <= bound


@pytest.mark.parametrize("k", [1, 4])
def test_linear_ellipse_image(k):
    a, b = 16.0, 8.0
    grad, mu0 = thesis_linear_attenuation(a)
    center, angle, h = np.array([0.4, -0.3]), 15.0, 1.0
    shape = (24, 40)
    img = linear_ellipse_image(shape, h, a, b, grad, mu0, center, angle, supersample=k)
    x = (np.arange(shape[1]) - (shape[1] - 1) / 2) * h
    z = (np.arange(shape[0]) - (shape[0] - 1) / 2) * h
    if k == 1:
        # interior pixel: the field at its centre
        i, j = 12, 20
        assert img[i, j] == pytest.approx(mu0 + grad @ (np.array([x[j], z[i]]) - center), rel=1e-14)
    # Per column (as for the homogeneous ellipse): sub-cells entirely in the chord are exact (the
    # midpoint rule is exact on a linear field); the two partial sub-cells at the chord ends err by
    # <= 2 M hz / k each, M = max |mu| within a voxel of the ellipse.
    m = abs(mu0) + np.linalg.norm(grad) * (max(a, b) + 2 * h)
    sub = ((np.arange(k) + 0.5) / k - 0.5) * h
    xs = x[:, None] + sub[None, :]
    length, zmid = _ellipse_vertical_chord(xs, a, b, center, angle)
    exact_cols = (length * (mu0 + grad[0] * (xs - center[0]) + grad[1] * (zmid - center[1]))).mean(axis=1)
    assert np.all(np.abs(img.sum(axis=0) * h - exact_cols) <= 4 * m * h / k * (1 + 1e-9))
    # Total: the linear part integrates to zero about the centre, so the integral is mu0 pi a b;
    # bound: the column bound plus the Navot edge error of the column sums (coefficient <= M K).
    n_cols = np.count_nonzero(exact_cols != 0) + 2
    kk = 2 * math.sqrt(2) * a * b / min(a, b) ** 1.5
    bound = n_cols * 4 * m * h / k * h + 2 * 2 * ZETA_HALF * m * kk * (h / k) ** 1.5
    assert abs(img.sum() * h * h - mu0 * math.pi * a * b) <= bound


@pytest.mark.parametrize("k", [1, 3])
def test_ellipsoid_volume_columns_and_volume(k):
    semi, mu, h = np.array([9.0, 7.0, 5.0]), 1.0, np.array([1.0, 0.8, 1.1])  # h in (x, y, z)
    center = np.array([0.3, -0.45, 0.2])
    shape = (13, 22, 22)
    vol = ellipsoid_volume(shape, h, semi, center, None, mu, supersample=k)
    x = (np.arange(shape[2]) - (shape[2] - 1) / 2) * h[0]
    y = (np.arange(shape[1]) - (shape[1] - 1) / 2) * h[1]
    sub = (np.arange(k) + 0.5) / k - 0.5
    xs = (x[:, None] + sub * h[0])[None, :, None, :]          # (1, nx, 1, k)
    ys = (y[:, None] + sub * h[1])[:, None, :, None]          # (ny, 1, k, 1)
    q = 1 - ((xs - center[0]) / semi[0]) ** 2 - ((ys - center[1]) / semi[1]) ** 2
    chord = (2 * semi[2] * np.sqrt(np.maximum(q, 0.0))).mean(axis=(2, 3))  # closed form, (ny, nx)
    # per (y, x) column: within mu hz / k (lattice count of the z sub-centres in each sub-column)
    col_err = np.abs(vol.sum(axis=0) * h[2] - mu * chord)
    assert np.all(col_err < mu * h[2] / k * (1 + 1e-9))
    # Volume: column bound over the hit columns plus the 2D midpoint error of summing the
    # chords, O((h/k)^(3/2)); its constant (measured <= 8e-4 relative in
    # test_ellipsoid_parallel_detector_integral_is_volume) is taken as 5e-3.  The column term
    # dominates the bound by far.
    n_cols = np.count_nonzero(chord) + 2 * (shape[1] + shape[2])
    v = 4 / 3 * math.pi * semi.prod()
    bound = n_cols * mu * h[2] / k * h[0] * h[1] + 5e-3 * (h.max() / k) ** 1.5 * mu * v
    assert abs(vol.sum() * h.prod() - mu * v) <= bound


def test_rotated_ellipsoid_volume():
    semi = np.array([8.0, 5.0, 3.0])
    # rotation by 90 deg about e_y maps local x to -e_z and local z to +e_x: the same body as the
    # axis-aligned ellipsoid with semi-axes (3, 5, 8) (exact: integer matrix, no rounding)
    rot = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    a = ellipsoid_volume((20, 13, 9), 1.0, semi, rotation=rot)
    b = ellipsoid_volume((20, 13, 9), 1.0, semi[::-1])
    np.testing.assert_array_equal(a, b)
    # general rotation: every z slice is an ellipse whose area is (3V / 4c_z)(1 - (z - z0)^2 / c_z^2),
    # c_z = sqrt(sum_j R_zj^2 s_j^2) the z half-extent.  A sharp slice counts lattice points of that
    # ellipse; the cells meeting its boundary (each off by <= one cell area) number at most
    # 2(W/hx + 1) + 2(H/hy + 1) (a convex curve crosses each grid line at most twice), W, H the
    # x, y extents.
    rot = _random_rotation(np.random.default_rng(11))
    center = np.array([0.2, -0.3, 0.4])
    shape, h = (24, 24, 24), 1.0
    vol = ellipsoid_volume(shape, h, semi, center, rot)
    ext = np.sqrt((rot ** 2) @ semi ** 2)  # half-extents along x, y, z
    z = (np.arange(shape[0]) - (shape[0] - 1) / 2) * h
    v = 4 / 3 * math.pi * semi.prod()
    area = 3 * v / (4 * ext[2]) * np.maximum(1 - ((z - center[2]) / ext[2]) ** 2, 0.0)
    n_b = 2 * (2 * ext[0] / h + 1) + 2 * (2 * ext[1] / h + 1)
    assert np.all(np.abs(vol.sum(axis=(1, 2)) * h * h - area) <= n_b * h * h)
    # and the sharp volume equals the midpoint sum of those areas to the same bound per slice
    assert abs(vol.sum() * h ** 3 - area.sum() * h) <= np.count_nonzero(area) * n_b * h ** 3


@pytest.mark.parametrize("ndim", [2, 3])
def test_supersample_is_binned_fine_sharp_grid(rng, ndim):
    k = 3
    if ndim == 2:
        shape, h = (14, 17), np.array([0.9, 1.2])
        c = rng.uniform(-1, 1, 2)
        coarse = ellipse_image(shape, h, 6.3, 4.1, c, 33.0, 1.7, supersample=k, origin=(-7.0, -8.0))
        fine = ellipse_image((shape[0] * k, shape[1] * k), h / k, 6.3, 4.1, c, 33.0, 1.7,
                             origin=np.array([-7.0, -8.0]) - h / 2 + h / (2 * k))
        binned = fine.reshape(shape[0], k, shape[1], k).mean(axis=(1, 3))
    else:
        shape, h = (8, 9, 10), np.array([1.0, 0.9, 1.1])
        c = rng.uniform(-1, 1, 3)
        rot = _random_rotation(rng)
        coarse = ellipsoid_volume(shape, h, (4.2, 3.1, 2.6), c, rot, 0.8, supersample=k)
        default = -(np.array(shape[::-1]) - 1) / 2 * h
        fine = ellipsoid_volume(tuple(s * k for s in shape), h / k, (4.2, 3.1, 2.6), c, rot, 0.8,
                                origin=default - h / 2 + h / (2 * k))
        binned = fine.reshape(shape[0], k, shape[1], k, shape[2], k).mean(axis=(1, 3, 5))
    # Same sub-centres up to rounding of their coordinates (a flip would need a sub-centre within
    # ~1e-15 of the boundary); the averages differ by rounding only.
    np.testing.assert_allclose(coarse, binned, rtol=0, atol=1e-13)
    assert 0 < np.count_nonzero((coarse > 0) & (coarse < coarse.max()))


def test_sphere_volume_and_disc():
    # disc of radius 10 on a unit grid, sharp and smooth: per-column bound as for the ellipse
    for k in (1, 5):
        img = sphere_volume((25, 25), 1.0, 10.0, center=(0.3, -0.2), supersample=k)
        x = np.arange(25) - 12.0
        sub = (np.arange(k) + 0.5) / k - 0.5
        chords = 2 * np.sqrt(np.maximum(100.0 - (x[:, None] + sub - 0.3) ** 2, 0.0)).mean(axis=1)
        assert np.all(np.abs(img.sum(axis=0) - chords) < 1.0 / k * (1 + 1e-9))
    vol = sphere_volume((23, 23, 23), 1.0, 10.0, mu=0.5, supersample=2)
    v = 0.5 * 4 / 3 * math.pi * 1000
    # column bound (n_cols * mu * h/k) plus the projection-sum error (see the ellipsoid test)
    assert abs(vol.sum() - v) <= 23 * 23 * 0.5 / 2 + 5e-3 * 0.5 ** 1.5 * v


# -- helpers and errors ------------------------------------------------------------------------------
def test_relative_error_eq_322():
    pe = np.array([[3.0, 0.0], [0.0, 4.0]])
    assert relative_error(pe, pe) == 0.0
    # sum diff^2 = 0.09 + 0.16 = 0.25, sum pe^2 = 25: sqrt(0.01) = 0.1
    assert relative_error(pe, pe * 1.1) == pytest.approx(0.1, rel=1e-14)
    assert relative_error(pe, np.zeros_like(pe)) == pytest.approx(1.0, rel=1e-15)
    with pytest.raises(ValueError):
        relative_error(pe, pe[:1])
    with pytest.raises(ValueError):
        relative_error(np.zeros(3), np.ones(3))


def test_thesis_linear_attenuation():
    a = 14.0
    grad, mu0 = thesis_linear_attenuation(a)
    # eq. (3.23) at a few points
    for x, z in [(0.0, 0.0), (a, 0.0), (0.0, a / 2), (-3.0, 2.0)]:
        assert mu0 + grad @ [x, z] == pytest.approx(-5 / (7 * a) * x + 2 / (7 * a) * z + 3 / 5, rel=1e-14)
    # the thesis's ellipse (b = a / 2) at theta = 0: the ray x = 0 sees int_{-b}^{b} mu dz = 3/5 * 2b
    g = Parallel2D(1.0, 1, [0.0])
    assert linear_ellipse_projection(g, a, a / 2, grad, mu0)[0, 0] == pytest.approx(0.6 * a, rel=1e-13)


def test_invalid_arguments():
    g2 = Parallel2D(1.0, 8, [0.0])
    g3 = Parallel3D(1.0, (4, 4), [0.0])
    with pytest.raises(ValueError):
        ellipse_projection(g3, 2.0, 1.0)
    with pytest.raises(ValueError):
        ellipsoid_projection(g2, (1, 2, 3))
    with pytest.raises(ValueError):
        ellipse_projection(g2, -2.0, 1.0)
    with pytest.raises(ValueError):
        ellipsoid_projection(g3, (1, 2, 3), rotation=np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(ValueError):
        box_projection(g2, (1, 0), (0, 1))
    with pytest.raises(ValueError):
        sphere_projection(g3, 1.0, center=(0, 0))
    with pytest.raises(ValueError):
        ellipse_projection(g2, 2.0, 1.0, subrays=0)
    with pytest.raises(TypeError):
        ellipse_projection("not a geometry", 2.0, 1.0)
    with pytest.raises(ValueError):
        ellipse_image((4, 4, 4), 1.0, 2.0, 1.0)
    with pytest.raises(ValueError):
        ellipse_image((4, 4), 1.0, 2.0, 1.0, supersample=0)
    with pytest.raises(ValueError):
        ellipsoid_volume((4, 4, 4), (1.0, -1.0, 1.0), (1, 1, 1))


def test_star_grain_without_lobes_is_the_sphere_and_checks_its_shape(rng):
    """Zero lobe amplitudes and no gradient: the sphere of the same radius, voxel for voxel;
    a gradient g integrates to zero over the sphere (mean attenuation mu); lobes summing to
    >= 1 would not be star-shaped and are refused."""
    from grainlab.tomo.phantoms import StarGrain, random_star_grain, sphere_volume, star_grain_volume

    plain = StarGrain((0.3, -0.2, 0.1), 6.0, rng.normal(size=(3, 3)), [2, 3, 4], [0.0, 0.0, 0.0])
    vol = star_grain_volume((16, 16, 16), 1.0, plain, supersample=2)
    ref = sphere_volume((16, 16, 16), 1.0, 6.0, center=(0.3, -0.2, 0.1), supersample=2)
    np.testing.assert_array_equal(vol, ref)
    tilted = StarGrain((0.0, 0.0, 0.0), 6.0, [[0, 0, 1]], [2], [0.0], gradient=(0.3, 0.0, 0.0))
    v = star_grain_volume((16, 16, 16), 1.0, tilted, supersample=1, origin=(-7.5,) * 3)
    assert v[v > 0].mean() == pytest.approx(1.0, abs=1e-12)   # symmetric voxel set, odd gradient
    with pytest.raises(ValueError, match="star-shaped"):
        StarGrain((0, 0, 0), 5.0, [[1, 0, 0], [0, 1, 0]], [2, 3], [0.6, -0.5])
    g = random_star_grain(rng, (0, 0, 0), 5.0, lobes=4, amplitude=0.2)
    assert g.max_radius <= 5.0 * 1.8
    # moving the grain analytically = evaluating the moved field
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    moved = star_grain_volume((16, 16, 16), 1.0, g, center=(0.0, 0.0, 0.0), rotation=rot, origin=(-7.5,) * 3)
    base = star_grain_volume((16, 16, 16), 1.0, g, origin=(-7.5,) * 3)
    # a 90 deg turn about z maps the [z, y, x] grid onto itself: (x, y) -> (-y, x)
    np.testing.assert_allclose(moved, np.rot90(base, k=1, axes=(2, 1)), rtol=0, atol=1e-12)
