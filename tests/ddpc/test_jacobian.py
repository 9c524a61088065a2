"""Analytic projection Jacobian (2.34) against central finite differences of the projector."""
import numpy as np
import pytest

import grainlab
from grainlab.ddpc import GrainSet
from grainlab.ddpc.jacobian import footprint_pixels
from grainlab.tomo import ConeBeam3D, Fan2D, Parallel2D, Parallel3D, project
from tests.ddpc.test_grains import blob_sample


def fd_directional(gs, geo, q, dq, eps, subrays=1, method="jacobs"):
    return ((gs.project(geo, q + eps * dq, subrays=subrays, method=method)
             - gs.project(geo, q - eps * dq, subrays=subrays, method=method)) / (2 * eps)).ravel()


@pytest.mark.parametrize("ndim,geometry", [
    (3, ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 45.0, 90.0, 135.0])),
    (3, Parallel3D(1.0, (30, 34), [10.0, 100.0])),
    (2, Fan2D(100.0, 160.0, 1.0, 70, [0.0, 50.0, 120.0])),
    (2, Parallel2D(0.9, 60, [22.5, 112.5])),
])
@pytest.mark.parametrize("method", ["jacobs", "joseph"])
def test_jacobian_matches_finite_differences(rng, ndim, geometry, method):
    shape = (24, 22, 26) if ndim == 3 else (30, 34)
    att, lab = blob_sample(rng, shape=shape, n=3, radius=4.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    nd = gs.n_dofs
    q = rng.uniform(-1, 1, size=(gs.n_grains, nd))
    q[:, ndim:] *= 0.3                              # rotations up to ~17 degrees
    jac = gs.jacobian(geometry, q, method=method)
    assert jac.shape == (int(np.prod(geometry.projection_shape)), gs.n_grains * nd)
    # P is piecewise linear in the crossing parameters, smooth in q except on rays through voxel
    # edges (a set of measure zero); with eps = 1e-6 the central difference has O(eps^2)
    # truncation and O(eps_mach * P / eps) ~ 1e-9 round-off, so directional derivatives over
    # the whole projection agree to ~1e-7 relative.  Joseph's P is piecewise smooth in the same
    # way, its gradient jumping where a sample crosses a line of voxel centres -- every sample of
    # every ray, a denser set of kinks (one pixel in ~1e4 within reach of eps = 1e-6 here), so
    # its step is eps = 1e-7 (round-off ~1e-16 * P / eps ~ 3e-8 per pixel).
    fd_eps = 1e-6 if method == "jacobs" else 1e-7
    for _ in range(4):
        dq = rng.normal(size=q.shape)
        fd = fd_directional(gs, geometry, q, dq, fd_eps, method=method)
        an = jac @ dq.ravel()
        assert np.linalg.norm(an - fd) <= 1e-6 * np.linalg.norm(fd)
    # each column, too (translation and rotation of one grain)
    for col in range(0, gs.n_grains * nd, 2):
        dq = np.zeros(q.size)
        dq[col] = 1.0
        fd = fd_directional(gs, geometry, q, dq.reshape(q.shape), fd_eps, method=method)
        an = jac[:, col].toarray().ravel()
        assert np.linalg.norm(an - fd) <= 1e-6 * max(np.linalg.norm(fd), 1e-12)


@pytest.mark.parametrize("method", ["jacobs", "joseph"])
def test_jacobian_sparsity_is_the_footprint(rng, method):
    att, lab = blob_sample(rng, n=4)
    # the grains fill their boxes to the faces, where Joseph's interpolant reaches half a voxel out
    att = np.where(lab > 0, att + 0.5, 0.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 60.0])
    q = rng.uniform(-0.7, 0.7, size=(gs.n_grains, 6))
    q[:, 3:] *= 0.2
    jac = gs.jacobian(geo, q, method=method).tocsc()
    fp = gs.footprints(geo, q, method=method)
    # the footprint holds every pixel a grain's projection reaches: each grain alone at q = 0,
    # projected by the volume projector, which traces every ray (no footprint)
    fp0 = gs.footprints(geo, method=method)
    for g in range(gs.n_grains):
        p = project(gs.select([g]).reference_volume(), geo, method)
        a, i, j = np.nonzero(p)
        assert a.size > 0
        assert np.all((i >= fp0[g, a, 0]) & (i < fp0[g, a, 1]) & (j >= fp0[g, a, 2]) & (j < fp0[g, a, 3]))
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
@pytest.mark.parametrize("method", ["jacobs", "joseph"])
def test_integrated_beam_jacobian_matches_finite_differences(rng, ndim, method):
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
    jac = gs.jacobian(geo, q, subrays=3, method=method)
    lumped = gs.jacobian(geo, q, method=method)
    # 9 sub-rays per pixel put 9x more rays near a voxel edge within reach of the difference
    # step than the lumped test; eps = 1e-7 keeps kinks out (round-off ~ 1e-16 * P / eps ~ 1e-8).
    for _ in range(3):
        dq = rng.normal(size=q.shape)
        fd = fd_directional(gs, geo, q, dq, 1e-7, subrays=3, method=method)
        assert np.linalg.norm(jac @ dq.ravel() - fd) <= 1e-6 * np.linalg.norm(fd)
        # and it is not the lumped-beam derivative
        assert np.linalg.norm(lumped @ dq.ravel() - fd) > 1e-3 * np.linalg.norm(fd)


# -- the stored block Jacobian and its products ----------------------------------------------------
def test_block_products_match_scipy_sparse(rng):
    """J v, J^T r and the Fisher blocks J_i^T J_i from the C++ block layout against the same
    Jacobian as a scipy.sparse matrix (one summation order apart: round-off ~ 1e-15)."""
    att, lab = blob_sample(rng, n=5, radius=3.5)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 45.0, 90.0, 135.0])
    q = rng.uniform(-0.5, 0.5, size=(gs.n_grains, 6))
    blocks = gs.block_jacobian(geo, q)
    csc = blocks.tocsc()
    assert csc.shape == blocks.shape == (int(np.prod(geo.projection_shape)), gs.n_grains * 6)
    v = rng.normal(size=csc.shape[1])
    r = rng.normal(size=csc.shape[0])
    np.testing.assert_allclose(blocks.matvec(v), csc @ v, rtol=1e-12, atol=1e-12 * np.abs(csc @ v).max())
    np.testing.assert_allclose(blocks.rmatvec(r), csc.T @ r, rtol=1e-12, atol=1e-12 * np.abs(csc.T @ r).max())
    gram = blocks.gram_blocks()
    for g in range(gs.n_grains):
        b = csc[:, 6 * g:6 * g + 6]
        np.testing.assert_allclose(gram[g], (b.T @ b).toarray(), rtol=1e-12, atol=1e-12 * np.abs(gram[g]).max())


@pytest.mark.skipif(not grainlab.has_openmp(), reason="built without OpenMP")
def test_block_products_thread_count_independent(rng, threads):
    att, lab = blob_sample(rng, n=5, radius=3.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [0.0, 45.0, 90.0])
    blocks = gs.block_jacobian(geo, rng.uniform(-0.5, 0.5, size=(gs.n_grains, 6)))
    v = rng.normal(size=blocks.shape[1])
    r = rng.normal(size=blocks.shape[0])
    out = []
    for n in (1, 2, 3):
        grainlab.set_num_threads(n)
        out.append((blocks.matvec(v), blocks.rmatvec(r), blocks.gram_blocks()))
    for other in out[1:]:
        for x, y in zip(out[0], other):
            assert np.array_equal(x, y)


# -- the pixel-level secant (the thesis's finite differences), in C++ ----------------------------
def reference_secant(grains, geometry, q, step, subrays=1):
    """Independent NumPy reference: central differences of GrainSet.project, one grain and
    one dof at a time (rotations stepped by step / d), on the footprints at q."""
    fp = grains.footprints(geometry, q)
    shape = geometry.projection_shape
    rows_n, cols_n = (shape[1], shape[2]) if len(shape) == 3 else (1, shape[1])
    nd = grains.n_dofs
    cols = []
    for i in range(grains.n_grains):
        pix = footprint_pixels(fp[i], rows_n, cols_n)
        for k in range(nd):
            h = step if k < grains.ndim else step / grains.size[i]
            qp, qm = q.copy(), q.copy()
            qp[i, k] += h
            qm[i, k] -= h
            dp = ((grains.project(geometry, qp, subrays=subrays) - grains.project(geometry, qm, subrays=subrays))
                  .ravel() / (2 * h))
            col = np.zeros(dp.size)
            col[pix] = dp[pix]
            cols.append(col)
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("subrays", [1, 2])
@pytest.mark.parametrize("step", [1.0, 1e-3])
def test_secant_jacobian_matches_numpy_differences(rng, subrays, step):
    """The kernel's differences use the same rays as the projector: equal up to the round-off
    of P in the differences, ~1e-16 P / step (x10 margin for the sub-rays' exp/log); with
    sub-rays the other grains' share is subtracted per sub-ray."""
    att, lab = blob_sample(rng, n=3, radius=4.0)
    gs = GrainSet.from_labels(0.3 * att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.3, (34, 36), [0.0, 60.0, 120.0])
    q = rng.uniform(-1, 1, size=(gs.n_grains, 6))
    q[:, 3:] *= 0.2
    ours = gs.block_jacobian(geo, q, subrays=subrays, secant_step=step).tocsc().toarray()
    ref = reference_secant(gs, geo, q, step, subrays)
    p_max = float(gs.project(geo, q, subrays=subrays).max())
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-14 * p_max / step)


def test_secant_tends_to_the_analytic_derivative_and_zero_step_is_analytic(rng):
    """Away from kinks the central difference has O(h^2) truncation: with h = 1e-6 it is the
    analytic derivative to ~1e-7 (directional, whole projection, as above); a step of 0 for a
    grain gives exactly its analytic columns."""
    att, lab = blob_sample(rng, n=3, radius=4.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(120.0, 200.0, 1.2, (40, 44), [10.0, 55.0, 100.0])
    q = rng.uniform(-1, 1, size=(gs.n_grains, 6))
    q[:, 3:] *= 0.3
    analytic = gs.jacobian(geo, q)
    secant = gs.jacobian(geo, q, secant_step=1e-6)
    for _ in range(3):
        dq = rng.normal(size=q.size)
        assert np.linalg.norm((secant - analytic) @ dq) <= 1e-6 * np.linalg.norm(analytic @ dq)
    mixed = gs.jacobian(geo, q, secant_step=np.array([0.0, 1.0, 0.0])).toarray()
    a = analytic.toarray()
    assert np.array_equal(mixed[:, :6], a[:, :6]) and np.array_equal(mixed[:, 12:], a[:, 12:])
    assert not np.allclose(mixed[:, 6:12], a[:, 6:12])
    with pytest.raises(ValueError, match="secant_step"):
        gs.jacobian(geo, q, secant_step=-1.0)


def test_secant_is_the_smoothed_derivative_where_the_analytic_one_spikes():
    """A ray parallel to voxel faces (theta = 0, parallel beam) sees a column sum that is a
    step function of the lateral position: the analytic derivative vanishes (or spikes on a
    face), the one-voxel secant is the difference of neighbouring columns (the derivative of
    the linearly interpolated profile)."""
    mu = np.zeros((1, 12))
    mu[0, 3:9] = np.arange(1.0, 7.0)
    lab = (mu > 0).astype(np.int32)
    gs = GrainSet.from_labels(mu, lab, voxel_size=1.0)
    geo = Parallel2D(1.0, 16, [0.0])
    q = np.array([[0.0, 0.0, 0.0]])
    analytic = gs.jacobian(geo, q).toarray()[:, 0]
    secant = gs.jacobian(geo, q, secant_step=1.0).toarray()[:, 0]
    assert np.all(analytic == 0.0)
    p = gs.project(geo, q)[0]
    # central difference over one pixel each side: (P(j - 1) - P(j + 1)) / 2  (moving the grain
    # by +1 shifts its profile to the right)
    expected = np.zeros_like(p)
    expected[1:-1] = (p[:-2] - p[2:]) / 2
    np.testing.assert_allclose(secant, expected, rtol=0, atol=1e-12)


def test_joseph_projection_is_continuous_where_the_sampling_axis_changes(rng):
    """A cone beam at 45 degrees and two sharp-edged grains rotating about the stage axis e_y by
    w in [-3, 3] degrees: in the grain frame the rays' azimuths sweep through the diagonal, where
    the classic Joseph method switches its sampling axis; for rays with a vertical component its
    projection then jumps (by ~0.16 here, whatever the step in w).  The blended sweep
    (ray_walk.hpp, walk_joseph) is Lipschitz: the largest change of any pixel between successive
    w drops with the step (8x finer steps: ~8x smaller changes; a jump would keep it constant).
    The analytic Jacobian at rays inside the blending band matches central differences to the
    tolerance of test_jacobian_matches_finite_differences."""
    att, lab = blob_sample(rng, n=2, radius=4.5)
    att = (lab > 0) * (1.0 + 0.5 * (lab == 2))
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    geo = ConeBeam3D(60.0, 120.0, 1.5, (40, 44), [45.0])

    def largest_change(n):
        q = np.zeros((n + 1, gs.n_grains, 6))
        q[:, :, 4] = np.deg2rad(np.linspace(-3.0, 3.0, n + 1))[:, None]
        p = np.stack([gs.project(geo, qi, method="joseph") for qi in q])
        return np.abs(np.diff(p, axis=0)).max()

    coarse, fine = largest_change(100), largest_change(800)
    assert coarse > 0
    assert fine < 0.25 * coarse          # Lipschitz: ~1/8; a jump: ~1
    q = np.zeros((gs.n_grains, 6))
    q[:, :3] = rng.uniform(-0.3, 0.3, size=(gs.n_grains, 3))
    q[:, 3:] = np.deg2rad(rng.uniform(-2.5, 2.5, size=(gs.n_grains, 3)))
    jac = gs.jacobian(geo, q, method="joseph")
    for _ in range(3):
        dq = rng.normal(size=q.shape)
        fd = fd_directional(gs, geo, q, dq, 1e-7, method="joseph")
        assert np.linalg.norm(jac @ dq.ravel() - fd) <= 1e-6 * np.linalg.norm(fd)
