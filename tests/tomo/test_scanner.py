"""Tests of grainlab.tomo.scanner: bodies, samples, radiographs and noise against closed forms.

References: chords of a ray through a tube from Pythagoras, sphere projections of
``phantoms.sphere_projection`` (the scanner's window-cropped quadric path must agree with the
full-detector one to round-off), overlap of two spheres (|c1 - c2| < r1 + r2), and the
variance of log-Poisson counts (delta method).
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grainlab.tomo import ConeBeam3D, Parallel3D
from grainlab.tomo.phantoms import StarGrain, ellipsoid_projection, relative_error, sphere_projection
from grainlab.tomo.scanner import (Ellipsoid, Radiographs, Sample, Scanner, StarBody, Tube, ellipsoid_pack,
                                   flat_field_correct, sub_geometry, syringe, thesis_geometry)

EPS = np.finfo(np.float64).eps


def test_tube_chords_are_pythagoras():
    # horizontal rays (parallel beam along e_z at angle 0) at lateral offset s cross the wall twice
    g = Parallel3D(0.1, (1, 64), [0.0])
    tube = Tube(np.zeros(3), inner=2.0, outer=2.5, height=4.0, mu=0.7)
    scanner = Scanner(g, noise=None, subrays=1)
    p = scanner.line_integrals(Sample((Ellipsoid([0, 0, 0], [0.1, 0.1, 0.1], mu=0.0),), tube))[0, 0]
    s = (np.arange(64) - 31.5) * 0.1
    ro = np.sqrt(np.maximum(2.5 ** 2 - s ** 2, 0))
    ri = np.sqrt(np.maximum(2.0 ** 2 - s ** 2, 0))
    # float64 quadratic roots: a few ulps of the radius per chord end
    np.testing.assert_allclose(p, 0.7 * 2 * (ro - ri), rtol=0, atol=64 * EPS * 2.5)


def test_tube_bottom_and_ends():
    # vertical rays (geometry tilted: beam along e_y) see the bottom plate only inside the cavity
    from grainlab.tomo.geometry import VectorGeometry
    vg = VectorGeometry(det_center=[[0.0, 10.0, 0.0]], det_u=[[0.1, 0, 0]], det_v=[[0, 0, 0.1]],
                        detector_shape=(1, 60), ray_direction=[[0.0, 1.0, 0.0]])
    tube = Tube(np.zeros(3), inner=2.0, outer=2.5, height=4.0, mu=1.0, bottom=0.3)
    o, d, t = vg.rays(1)
    p = tube.line_integrals(o[..., 0, :], d[..., 0, :], -np.inf, t[..., 0])[0, 0]
    x = np.abs((np.arange(60) - 29.5) * 0.1)
    expected = np.where(x < 2.0, 0.3, np.where(x <= 2.5, 4.0, 0.0))
    np.testing.assert_allclose(p, expected, rtol=0, atol=16 * EPS * 4)


@pytest.mark.parametrize("cone", [False, True])
def test_windowed_sphere_matches_full_detector(cone):
    angles = np.linspace(0, 180, 7)
    g = ConeBeam3D(50.0, 80.0, 0.2, (40, 48), angles) if cone else Parallel3D(0.15, (40, 48), angles)
    c = np.array([0.8, -0.5, 0.3])
    sample = Sample((Ellipsoid(c, [1.1, 1.1, 1.1], mu=0.9),))
    ours = Scanner(g, noise=None, subrays=2).line_integrals(sample)
    ref = sphere_projection(g, 1.1, c, mu=0.9, subrays=2)
    # same quadric chord, only cropped to the footprint window: round-off only
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_moving_grains_is_exact(rng):
    g = Parallel3D(0.1, (30, 40), np.linspace(0, 180, 5))
    rot = Rotation.random(random_state=1).as_matrix()
    e = Ellipsoid([0.1, 0.0, -0.2], [1.0, 0.6, 0.4], rot, mu=1.3)
    s0 = Sample((e,))
    q = np.array([[0.3, -0.2, 0.1, 0.2, -0.1, 0.3]])
    s1 = s0.move_grains(q)
    np.testing.assert_allclose(s0.grain_motions(s1), q, rtol=0, atol=1e-14)
    r = Rotation.from_rotvec(q[0, 3:]).as_matrix()
    ref = ellipsoid_projection(g, [1.0, 0.6, 0.4], e.center + q[0, :3], r @ rot, mu=1.3)
    ours = Scanner(g, noise=None, subrays=1).line_integrals(s1)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)
    # a whole-sample rigid motion moves each grain about the common point
    s2 = s0.rigid_motion([1.0, 0, 0], [0, np.pi / 2, 0], about=[0, 0, 0])
    np.testing.assert_allclose(s2.grains[0].center, Rotation.from_rotvec([0, np.pi / 2, 0]).apply(e.center) + [1, 0, 0],
                               atol=1e-14)


def test_ellipsoid_overlap_test_on_spheres():
    a = Ellipsoid([0, 0, 0], [1, 1, 1])
    for dist, overlap in ((1.9, True), (2.1, False), (1.99, True), (2.01, False)):
        b = Ellipsoid([dist, 0, 0], [1, 1, 1])
        if overlap:
            with pytest.raises(ValueError, match="overlap"):
                Sample((a, b)).check_no_overlap()
        else:
            Sample((a, b)).check_no_overlap()


def test_syringe_is_deterministic_and_valid():
    s = syringe(n_grains=6, seed=3)
    s.check_no_overlap()
    t = syringe(n_grains=6, seed=3)
    np.testing.assert_array_equal(s.centres, t.centres)
    assert s.container is not None and s.n_grains == 6
    assert not np.array_equal(syringe(n_grains=6, seed=4).centres, s.centres)
    with pytest.raises(ValueError, match="could not place"):
        syringe(n_grains=60, seed=0, max_tries=2000)


def test_star_grain_fine_voxels_converge_to_the_sphere():
    # a star grain without lobes or gradient is a ball: its fine-voxel projection must converge
    # to the exact sphere projection as the voxels shrink (partial volume: first order in h)
    g = Parallel3D(0.25, (24, 24), [0.0, 37.0])
    ball = StarGrain([0, 0, 0], 2.0, [[0, 0, 1]], [2], [0.0])
    body = StarBody(ball, [0.1, -0.2, 0.05])
    ref = sphere_projection(g, 2.0, body.center, subrays=2)
    errs = []
    for fine in (2, 4, 8):
        p = Scanner(g, noise=None, subrays=2, fine=fine, voxel_size=0.25).line_integrals(Sample((body,)))
        errs.append(relative_error(ref, p))
    # first order in h would halve the error per refinement; 0.6 leaves room for the
    # non-asymptotic staircase of a ball only 16-64 fine voxels across (measured 0.39, 0.39)
    assert errs[1] < 0.6 * errs[0] and errs[2] < 0.6 * errs[1]
    assert errs[2] < 0.01


def test_poisson_noise_statistics(rng):
    # open-beam pixels: P = -log(I / F); var = 1/(i0 frames) + 1/(i0 flat_frames) (delta method)
    g = Parallel3D(1.0, (60, 60), np.zeros(20))
    far = Sample((Ellipsoid([1000.0, 0, 0], [0.1, 0.1, 0.1]),))
    sc = Scanner(g, i0=2e4, frames=4, flat_frames=16, dark=50.0, subrays=1)
    p = sc.projections(far, rng, dtype=np.float64)
    # the flat field is shared by all angles: remove its per-pixel offset before taking the variance
    centred = p - p.mean(axis=0)
    var = centred.var(axis=0, ddof=1).mean()
    # dark-field noise adds (dark / i0^2)(1/frames + 1/flat_frames) ~ 1e-6 relative: negligible
    expected = 1 / (2e4 * 4)
    n = centred[:, :, :].size
    assert abs(var / expected - 1) < 5 * np.sqrt(2 / n) + 0.01


def test_flat_field_correction_and_bad_counts():
    counts = np.full((2, 3, 4), 60.0)
    flat = np.full((3, 4), 110.0)
    dark = np.full((3, 4), 10.0)
    p = flat_field_correct(Radiographs(counts, flat, dark), dtype=np.float64)
    np.testing.assert_allclose(p, -np.log(0.5), rtol=4 * EPS)
    counts[1, 2, 3] = 5.0
    with pytest.raises(ValueError, match="1 pixels have intensity <= dark"):
        flat_field_correct(Radiographs(counts, flat, dark))
    with pytest.raises(ValueError, match="flat-field pixels"):
        flat_field_correct(Radiographs(np.full((2, 3, 4), 60.0), dark, dark))
    with pytest.raises(ValueError, match="must match the detector"):
        flat_field_correct(Radiographs(counts, flat[:2], dark))


def test_gain_and_intensity_are_the_affine_gray_levels(rng):
    g = Parallel3D(0.2, (20, 20), [0.0, 90.0])
    s = Sample((Ellipsoid([0, 0, 0], [1.0, 0.8, 0.6], mu=0.5),))
    sc = Scanner(g, noise=None, subrays=1, dark=0.0)
    p0 = sc.projections(s, rng, dtype=np.float64)
    p1 = sc.projections(s, rng, dtype=np.float64, gain=1.1, intensity=0.9)
    # -log(0.9 exp(-1.1 P)) = 1.1 P - log 0.9: P_measured = a P + b of (2.42)
    np.testing.assert_allclose(p1, 1.1 * p0 - np.log(0.9), rtol=0, atol=1e-12)


def test_sub_geometry_and_thesis_geometry():
    g = thesis_geometry([0.0, 90.0], binning=2)
    assert g.detector_shape == (156, 88)
    assert np.isclose(g.pixel_size[0] / g.magnification, 0.2245, rtol=1e-3)    # 0.112 mm x 2 at the axis
    sub = sub_geometry(g, 3)
    assert sub.detector_shape == (468, 264)


def test_dense_pack_has_no_overlaps():
    s = ellipsoid_pack(3, seed=1)
    assert s.n_grains == 27
    s.check_no_overlap()
    assert ellipsoid_pack(2, seed=1, irregular=True).n_grains == 8


def test_detector_noise_statistics(rng):
    # thesis detector model (3.16): sigma(G) = sqrt(0.6 G - 2230) + 3.66 on gray levels G; the
    # dark level is noiseless there; var P = sigma^2 (1/frames + 1/flat_frames) / (G - D)^2
    from grainlab.ddpc.noise import detector_sigma
    g = Parallel3D(1.0, (50, 50), np.zeros(20))
    far = Sample((Ellipsoid([1000.0, 0, 0], [0.1, 0.1, 0.1]),))
    sc = Scanner(g, i0=30000.0, noise="detector", frames=2, flat_frames=8, dark=500.0, subrays=1)
    p = sc.projections(far, rng, dtype=np.float64)
    var = (p - p.mean(axis=0)).var(axis=0, ddof=1).mean()      # the flat's share is common to all angles
    expected = detector_sigma(30500.0) ** 2 / 2 / 30000.0 ** 2
    assert abs(var / expected - 1) < 5 * np.sqrt(2 / p.size) + 0.01


def test_textured_ellipsoid_line_integrals_match_quadrature(rng):
    """mu (1 + g . xi + xi^T H xi) integrated along random rays: the closed form against
    Gauss-Legendre quadrature of the field itself on the chord, whose ends are found here
    independently (roots of |S^-1 R^T (o + t d - c)|^2 = 1).  The integrand is a quadratic in
    t, so 3-point Gauss is exact: agreement to round-off."""
    semi = np.array([1.5, 2.0, 2.4])
    rot = Rotation.random(random_state=3).as_matrix()
    g = 0.1 * rng.normal(size=3)
    m = rng.normal(size=(3, 3))
    e = Ellipsoid(np.array([0.3, -0.2, 0.5]), semi, rot, 0.05, g, 0.03 * (m + m.T))
    o = rng.normal(size=(200, 3)) + np.array([0.0, 0.0, -10.0])
    d = rng.normal(size=(200, 3)) * 0.2 + np.array([0.0, 0.0, 1.0])
    d /= np.linalg.norm(d, axis=1)[:, None]
    p = e.line_integrals(o, d, -np.inf, np.inf)
    x_gl, w_gl = np.polynomial.legendre.leggauss(3)
    hits = 0
    for k in range(len(o)):
        q0 = ((o[k] - e.center) @ rot) / semi
        q1 = (d[k] @ rot) / semi
        disc = (q0 @ q1) ** 2 - (q1 @ q1) * (q0 @ q0 - 1)
        if disc <= 0:
            assert p[k] == 0.0
            continue
        hits += 1
        t1 = (-(q0 @ q1) - np.sqrt(disc)) / (q1 @ q1)
        t2 = (-(q0 @ q1) + np.sqrt(disc)) / (q1 @ q1)
        t = 0.5 * (t1 + t2) + 0.5 * (t2 - t1) * x_gl
        pts = o[k][None] + t[:, None] * d[k][None]
        # points a hair inside the chord: the field's inside test is exact there
        vals = e.field([pts[:, j] for j in range(3)])
        assert np.all(vals > 0)
        ref = 0.5 * (t2 - t1) * (w_gl @ vals)
        assert p[k] == pytest.approx(ref, rel=1e-12, abs=1e-15)
    assert hits > 50
    with pytest.raises(ValueError, match="negative"):
        Ellipsoid(np.zeros(3), semi, rot, 1.0, np.array([1.0, 0.0, 0.0]))


def test_syringe_texture_keeps_the_grains_in_place():
    plain, textured = syringe(6, seed=2), syringe(6, seed=2, texture=0.2)
    for a, b in zip(plain.grains, textured.grains):
        assert np.array_equal(a.center, b.center) and np.array_equal(a.rotation, b.rotation)
        assert b.textured and not a.textured
        # the attenuation varies by up to ~ +-20 % inside
        pts = b.center[:, None] + (b.rotation * b.semi_axes) @ np.random.default_rng(0).uniform(-0.5, 0.5, (3, 400))
        vals = b.field([pts[j] for j in range(3)]) / b.mu
        assert 0.8 - 1e-12 <= vals.min() and vals.max() <= 1.2 + 1e-12 and vals.std() > 0.01
