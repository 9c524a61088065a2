"""Discretisation error of the projection model against closed forms (thesis sec. 3.3,
Figs. 3.5, 3.6, 3.8), in 2D parallel beam and 3D cone beam."""
import numpy as np
import pytest

from grainlab.tomo import ConeBeam3D, Parallel3D, Volume, project
from grainlab.tomo.accuracy import ellipse_discretisation_error
from grainlab.tomo.phantoms import ellipsoid_projection, ellipsoid_volume, relative_error, sphere_projection, sphere_volume

RES = np.array([10.0, 20.0, 40.0, 80.0])


def slope(x, y):
    return np.polyfit(np.log(x), np.log(y), 1)[0]


def test_fig_3_5_ellipse_error_matches_thesis():
    # Thesis Fig. 3.5: a = 16, b = 12 vox, sharp discretisation, epsilon = 2.5 %.  The thesis
    # gives two digits and does not state its detector sampling; we allow 20 %.
    eps = ellipse_discretisation_error(16, b_over_a=12 / 16)
    assert eps == pytest.approx(0.025, rel=0.2)


@pytest.fixture(scope="module")
def sweep():
    return {kind: np.array([ellipse_discretisation_error(r, smooth=s, heterogeneous=h) for r in RES])
            for kind, s, h in [("sharp", False, False), ("smooth", True, False), ("sharp_het", False, True)]}


def test_fig_3_6_error_decreases_first_order(sweep):
    eps = sweep["sharp"]
    assert np.all(np.diff(eps) < 0)
    # Each boundary voxel misplaces O(l) of a chord of length O(a): epsilon ~ (a/l)^-1.  The
    # staircase pattern changes with a/l, so the fitted order is only good to about +-0.25.
    assert -1.25 < slope(RES, eps) < -0.75


def test_fig_3_8_partial_volume_lowers_error_not_order(sweep):
    sharp, smooth = sweep["sharp"], sweep["smooth"]
    assert np.all(smooth < sharp)
    assert -1.25 < slope(RES, smooth) < -0.75     # same order: the curves stay parallel
    # heterogeneity (3.23) adds little to the discretisation error (thesis: curves "almost coincide")
    np.testing.assert_allclose(sweep["sharp_het"], sharp, rtol=0.3)


@pytest.mark.parametrize("beam", ["cone", "parallel"])
@pytest.mark.parametrize("shape_kind", ["sphere", "ellipsoid"])
def test_3d_discretisation_converges(shape_kind, beam, rng):
    """Exact cone/parallel projections of a sphere / rotated ellipsoid vs their smooth voxel
    discretisations: epsilon decreases at first order with resolution, as in 2D."""
    errs = []
    res = np.array([4.0, 8.0, 16.0])
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    centre = (0.1, -0.05, 0.07)
    for r in res:
        h = 1.0 / r                      # object of radius ~1, voxel h
        n = int(np.ceil(2.6 / h))
        det = (int(2.8 / h), int(2.8 / h))
        angles = [0.0, 37.0, 90.0, 211.0]
        # Parallel rays at 0 and 90 degrees can run exactly along voxel faces, where the lumped
        # beam sees a half-voxel shift (the blind spot of sec. 3.3); offset the detector by a
        # quarter pixel so that the study measures discretisation, not that degeneracy.
        geo = (ConeBeam3D(6.0, 12.0, 2 * h, det, angles) if beam == "cone"
               else Parallel3D(h, det, angles, offset=(0.25 * h, 0.25 * h)))
        if shape_kind == "sphere":
            vol = sphere_volume((n, n, n), h, 1.0, center=centre, supersample=3)
            exact = sphere_projection(geo, 1.0, center=centre)
        else:
            semi = (1.0, 0.7, 0.5)
            vol = ellipsoid_volume((n, n, n), h, semi, center=centre, rotation=rot, supersample=3)
            exact = ellipsoid_projection(geo, semi, center=centre, rotation=rot)
        errs.append(relative_error(exact, project(Volume(vol, h), geo)))
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)
    # first order, as for the ellipse; three resolutions only, hence +-0.4 on the fitted order
    assert -1.4 < slope(res, errs) < -0.6


def test_fan_beam_ellipse_discretisation_converges():
    """Fan beam (2D cone): exact (3.21)-type chords of a rotated, off-centre ellipse vs its
    smooth discretisation converge at first order, like the parallel case of Fig. 3.6."""
    from grainlab.tomo import Fan2D
    from grainlab.tomo.phantoms import ellipse_image, ellipse_projection

    res = np.array([8.0, 16.0, 32.0, 64.0])
    errs = []
    for r in res:
        h = 1.0 / r
        n = int(np.ceil(2.4 / h))
        geo = Fan2D(5.0, 9.0, 1.5 * h, int(4.2 / (1.5 * h)), np.arange(90) * 4.0)
        img = ellipse_image((n, n), h, 1.0, 0.6, center=(0.1, -0.05), angle_deg=25.0, supersample=4)
        exact = ellipse_projection(geo, 1.0, 0.6, center=(0.1, -0.05), angle_deg=25.0)
        errs.append(relative_error(exact, project(Volume(img, h), geo)))
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)
    assert -1.3 < slope(res, errs) < -0.7
