"""Analytic projection Jacobian (2.34) against central finite differences of the projector."""
import numpy as np
import pytest

import grainlab
from grainlab.ddpc import GrainSet
from grainlab.tomo import ConeBeam3D, Fan2D, Parallel2D, Parallel3D
from tests.ddpc.test_grains import blob_sample


def fd_directional(gs, geo, q, dq, eps, subrays=1):
    return ((gs.project(geo, q + eps * dq, subrays=subrays) - gs.project(geo, q - eps * dq, subrays=subrays))
            / (2 * eps)).ravel()


@pytest.mark.parametrize("ndim,geometry", [
    (3, ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 45.0, 90.0, 135.0])),
    (3, Parallel3D(1.0, (30, 34), [10.0, 100.0])),
    (2, Fan2D(100.0, 160.0, 1.0, 70, [0.0, 50.0, 120.0])),
    (2, Parallel2D(0.9, 60, [22.5, 112.5])),
])
def test_jacobian_matches_finite_differences(rng, ndim, geometry):
    shape = (24, 22, 26) if ndim == 3 else (30, 34)
    att, lab = blob_sample(rng, shape=shape, n=3, radius=4.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    nd = gs.n_dofs
    q = rng.uniform(-1, 1, size=(gs.n_grains, nd))
    q[:, ndim:] *= 0.3                              # rotations up to ~17 degrees
    jac = gs.jacobian(geometry, q)
    assert jac.shape == (int(np.prod(geometry.projection_shape)), gs.n_grains * nd)
    # P is piecewise linear in the crossing parameters, smooth in q except on rays through voxel
    # edges (a set of measure zero); with eps = 1e-6 the central difference has O(eps^2)
    # truncation and O(eps_mach * P / eps) ~ 1e-9 round-off, so directional derivatives over
    # the whole projection agree to ~1e-7 relative.
    for _ in range(4):
        dq = rng.normal(size=q.shape)
        fd = fd_directional(gs, geometry, q, dq, 1e-6)
        an = jac @ dq.ravel()
        assert np.linalg.norm(an - fd) <= 1e-6 * np.linalg.norm(fd)
    # each column, too (translation and rotation of one grain)
    for col in range(0, gs.n_grains * nd, 2):
        dq = np.zeros(q.size)
        dq[col] = 1.0
        fd = fd_directional(gs, geometry, q, dq.reshape(q.shape), 1e-6)
        an = jac[:, col].toarray().ravel()
        assert np.linalg.norm(an - fd) <= 1e-6 * max(np.linalg.norm(fd), 1e-12)


def test_jacobian_sparsity_is_the_footprint(rng):
    att, lab = blob_sample(rng, n=4)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 60.0])
    jac = gs.jacobian(geo).tocsc()
    fp = gs.footprints(geo)
    rows, cols = geo.detector_shape
    for g in range(gs.n_grains):
        for k in range(6):
            r = jac[:, g * 6 + k].nonzero()[0]
            a, rest = np.divmod(r, rows * cols)
            i, j = np.divmod(rest, cols)
            assert np.all((i >= fp[g, a, 0]) & (i < fp[g, a, 1]) & (j >= fp[g, a, 2]) & (j < fp[g, a, 3]))


@pytest.mark.skipif(not grainlab.has_openmp(), reason="built without OpenMP")
def test_jacobian_thread_count_independent(rng, threads):
    att, lab = blob_sample(rng, n=5, radius=3.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    q = rng.uniform(-0.5, 0.5, size=(gs.n_grains, 6))
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 45.0, 90.0])
    out = []
    for n in (1, 2):
        grainlab.set_num_threads(n)
        out.append(gs.jacobian(geo, q).toarray())
    assert np.array_equal(out[0], out[1])


@pytest.mark.parametrize("ndim", [2, 3])
def test_integrated_beam_jacobian_matches_finite_differences(rng, ndim):
    """P = -log(mean_s exp(-P_s)) (3.27): the derivative weighs each sub-ray by its share of the
    intensity, with P_s summed over all grains first (grains overlap in these projections)."""
    if ndim == 3:
        att, lab = blob_sample(rng, n=3, radius=4.0)
        geo = ConeBeam3D(120.0, 200.0, 1.5, (34, 36), [0.0, 60.0, 120.0])
    else:
        att, lab = blob_sample(rng, shape=(30, 34), n=3, radius=4.0)
        geo = Fan2D(100.0, 160.0, 1.3, 60, [0.0, 50.0, 120.0])
    gs = GrainSet.from_labels(0.3 * att, lab, voxel_size=1.0)   # attenuation where exp(-P) matters
    q = rng.uniform(-1, 1, size=(gs.n_grains, gs.n_dofs))
    q[:, ndim:] *= 0.3
    jac = gs.jacobian(geo, q, subrays=3)
    lumped = gs.jacobian(geo, q)
    # 9 sub-rays per pixel put 9x more rays near a voxel edge within reach of the difference
    # step than the lumped test; eps = 1e-7 keeps kinks out (round-off ~ 1e-16 * P / eps ~ 1e-8).
    for _ in range(3):
        dq = rng.normal(size=q.shape)
        fd = fd_directional(gs, geo, q, dq, 1e-7, subrays=3)
        assert np.linalg.norm(jac @ dq.ravel() - fd) <= 1e-6 * np.linalg.norm(fd)
        # and it is not the lumped-beam derivative
        assert np.linalg.norm(lumped @ dq.ravel() - fd) > 1e-3 * np.linalg.norm(fd)
