"""Per-grain Lagrangian projection (2.9)-(2.14) against independent truths: projecting
resampled-free equivalents (shifted and exactly rotated arrays) and the assembled volume."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import grainlab
from grainlab.ddpc import GrainSet
from grainlab.ddpc.grains import rotation_tensors
from grainlab.tomo import ConeBeam3D, Fan2D, Parallel2D, Parallel3D, VectorGeometry, Volume, project

F64 = np.finfo(np.float64).eps


def roundoff(geo, mu_max, n_segments=60):
    """Round-off bound for two traversals of the same rays with different clipping: each
    crossing parameter carries an error ~ eps * |t|, with |t| up to the source distance plus
    the sample size, and a path sums n_segments of them weighted by mu."""
    t_scale = getattr(geo, "source_detector", 100.0) + 50.0
    return 4 * n_segments * t_scale * mu_max * F64


def blob_sample(rng, shape=(24, 22, 26), n=4, radius=3.5):
    """Random textured balls on a [z, y, x] grid with labels 1..n (non-overlapping)."""
    ndim = len(shape)
    att = np.zeros(shape)
    lab = np.zeros(shape, dtype=np.int32)
    grids = np.meshgrid(*[np.arange(s) for s in shape], indexing="ij")
    centres = []
    while len(centres) < n:
        c = rng.uniform(radius + 1, np.array(shape) - radius - 2)
        if all(np.linalg.norm(c - d) > 2 * radius + 1.5 for d in centres):
            centres.append(c)
    for k, c in enumerate(centres, start=1):
        r2 = sum((g - ci) ** 2 for g, ci in zip(grids, c))
        inside = r2 <= radius ** 2
        lab[inside] = k
        att[inside] = rng.uniform(0.5, 1.5, size=inside.sum())
    assert ndim in (2, 3)
    return att, lab


def cone(n_angles=6, det=(40, 44), rng=None):
    angles = np.linspace(0, 170, n_angles) + (rng.uniform(0, 5) if rng is not None else 0)
    return ConeBeam3D(120.0, 200.0, 1.2, det, angles)


def test_rodrigues_matches_scipy(rng):
    w = rng.normal(size=(50, 3)) * np.r_[np.full(25, 1.0), np.full(25, 1e-6)][:, None]
    np.testing.assert_allclose(rotation_tensors(w), Rotation.from_rotvec(w).as_matrix(), rtol=0, atol=4 * F64)


def test_sum_over_grains_equals_assembled_volume(rng):
    att, lab = blob_sample(rng)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    vol = Volume(np.where(lab > 0, att, 0.0), 1.0)
    np.testing.assert_array_equal(gs.reference_volume().data, vol.data)
    geo = cone(rng=rng)
    for subrays in (1, 3):
        pg = gs.project(geo, subrays=subrays)
        pv = project(vol, geo, subrays=subrays)
        # Same chords up to the clipping of each ray at its grain box (a few ulps per segment).
        np.testing.assert_allclose(pg, pv, rtol=0, atol=roundoff(geo, att.max()))
    assert pg.max() > 1.0


def test_integer_translation_equals_shifted_volume(rng):
    att, lab = blob_sample(rng)
    gs = GrainSet.from_labels(att, lab, voxel_size=0.5)
    shift = rng.integers(-2, 3, size=(gs.n_grains, 3))
    q = np.zeros((gs.n_grains, 6))
    q[:, :3] = shift * 0.5
    moved = np.zeros((att.shape[0] + 8,) + att.shape[1:])  # room along z for the shifts
    moved = np.zeros(tuple(s + 8 for s in att.shape))
    for k, s in enumerate(shift, start=1):
        idx = np.nonzero(lab == k)
        moved[idx[0] + 4 + s[2], idx[1] + 4 + s[1], idx[2] + 4 + s[0]] = att[idx]
    ref = Volume(att, 0.5)
    vol = Volume(moved, 0.5, origin=ref.origin - 4 * 0.5)
    geo = cone(rng=rng)
    pv = project(vol, geo)
    np.testing.assert_allclose(gs.project(geo, q), pv, rtol=0, atol=roundoff(geo, att.max()))


def rotate_grain_exactly(sub: Volume, x0, omega):
    """The grain's voxels carried by the signed permutation omega about x0 -- no resampling:
    returns the array and origin whose voxel centres are omega (X - x0) + x0."""
    h = sub.voxel_size[0]
    n_xyz = np.array(sub.shape[::-1])
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in n_xyz], indexing="ij"), -1).reshape(-1, 3)
    old = sub.origin + idx * h
    new = (old - x0) @ omega.T + x0
    origin = new.min(axis=0)
    nidx = np.rint((new - origin) / h).astype(int)
    out = np.zeros(tuple((nidx.max(axis=0) + 1)[::-1]))
    out[nidx[:, 2], nidx[:, 1], nidx[:, 0]] = sub.data[idx[:, 2], idx[:, 1], idx[:, 0]]
    return Volume(out, h, origin)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rotation_by_90_degrees_equals_rotated_array(rng, axis):
    att, lab = blob_sample(rng, n=1, radius=5.0)
    att[lab == 1] *= np.linspace(0.5, 1.5, att.shape[2])[None, None, :].repeat(att.shape[0], 0).repeat(att.shape[1], 1)[lab == 1]
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    w = np.zeros(3)
    w[axis] = np.pi / 2
    q = np.r_[0.3, -0.2, 0.1, w][None, :]
    omega = Rotation.from_rotvec(w).as_matrix()
    rotated = rotate_grain_exactly(gs.sub_volume(0), gs.centres[0], omega)
    rotated = Volume(rotated.data, 1.0, rotated.origin + q[0, :3])
    geo = cone(rng=rng)
    pr = project(rotated, geo)
    np.testing.assert_allclose(gs.project(geo, q), pr, rtol=0, atol=roundoff(geo, att.max()))
    # and the rotation does change the projection (the grain is not symmetric)
    assert np.abs(gs.project(geo) - pr).max() > 0.1


def test_2d_grains_translation_rotation(rng):
    att, lab = blob_sample(rng, shape=(30, 34), n=3, radius=4.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    assert gs.n_dofs == 3
    geo = Fan2D(100.0, 160.0, 1.0, 70, np.linspace(0, 180, 7))
    q = np.zeros((3, 3))
    q[:, 0], q[:, 1] = 1.0, -2.0       # u_x, u_z
    moved = np.zeros((40, 44))
    for k in (1, 2, 3):
        iz, ix = np.nonzero(lab == k)
        moved[iz + 5 - 2, ix + 5 + 1] = att[iz, ix]
    ref = Volume(att, 1.0)
    pv = project(Volume(moved, 1.0, origin=ref.origin - 5), geo)
    np.testing.assert_allclose(gs.project(geo, q), pv, rtol=0, atol=roundoff(geo, att.max()))
    # rotation by pi about e_y maps (x, z) -> (-x, -z) about x0: compare with the flipped grain
    g0 = gs.sub_volume(0)
    q = np.zeros((3, 3))
    q[0, 2] = np.pi
    x0 = gs.centres[0]
    flipped_origin = 2 * x0 - (g0.origin + (np.array(g0.shape[::-1]) - 1) * g0.voxel_size)
    rest = GrainSet.from_labels(att, np.where(lab == 1, 0, lab), 1.0)
    expect = project(Volume(g0.data[::-1, ::-1].copy(), 1.0, flipped_origin), geo) + rest.project(geo)
    np.testing.assert_allclose(gs.project(geo, q), expect, rtol=0, atol=roundoff(geo, att.max()))


def test_footprints_cover_every_touched_pixel(rng):
    att, lab = blob_sample(rng)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    q = np.c_[rng.uniform(-1.5, 1.5, (gs.n_grains, 3)), rng.uniform(-0.4, 0.4, (gs.n_grains, 3))]
    for geo in (cone(rng=rng), Parallel3D(1.0, (30, 36), [0.0, 33.0, 97.0])):
        fp = gs.footprints(geo, q)
        assert fp.shape == (gs.n_grains, geo.n_angles, 4)
        for i in range(gs.n_grains):
            single = GrainSet.from_labels(att, np.where(lab == gs.labels[i], 1, 0), 1.0)
            p = single.project(geo, q[i:i + 1], subrays=2)
            for a in range(geo.n_angles):
                r0, r1, c0, c1 = fp[i, a]
                inside = np.zeros(p[a].shape, bool)
                inside[r0:r1, c0:c1] = True
                assert np.all(p[a][~inside] == 0)
                assert (r1 - r0) * (c1 - c0) < p[a].size / 3  # the footprint culls (Fig. 2.8)


@pytest.mark.skipif(not grainlab.has_openmp(), reason="built without OpenMP")
def test_grain_projection_thread_count_independent(rng, threads):
    att, lab = blob_sample(rng, n=6, radius=3.0)
    gs = GrainSet.from_labels(att.astype(np.float32), lab, voxel_size=1.0)
    q = np.c_[rng.uniform(-1, 1, (6, 3)), rng.uniform(-0.2, 0.2, (6, 3))]
    geo = cone(rng=rng)
    out = []
    for n in (1, 2, 3):
        grainlab.set_num_threads(n)
        out.append(gs.project(geo, q, subrays=2))
    assert all(np.array_equal(o, out[0]) for o in out[1:])


def test_centre_of_mass_and_boxes(rng):
    att, lab = blob_sample(rng)
    gs = GrainSet.from_labels(att, lab, voxel_size=(0.5, 0.6, 0.7), origin=(1.0, 2.0, 3.0))
    zz, yy, xx = np.meshgrid(*[np.arange(s) for s in att.shape], indexing="ij")
    for i, k in enumerate(gs.labels):
        m = (lab == k) * att
        com = np.array([(m * xx).sum(), (m * yy).sum(), (m * zz).sum()]) / m.sum()
        np.testing.assert_allclose(gs.centres[i], np.array([1.0, 2.0, 3.0]) + com * [0.5, 0.6, 0.7], rtol=1e-13)
        assert np.all(gs.lower[i] < gs.centres[i]) and np.all(gs.centres[i] < gs.upper[i])


def test_bad_grain_input(rng):
    att, lab = blob_sample(rng)
    with pytest.raises(ValueError, match="no grain"):
        GrainSet.from_labels(att, np.zeros_like(lab))
    with pytest.raises(ValueError, match="shape"):
        GrainSet.from_labels(att, lab[:-1])
    with pytest.raises(TypeError, match="integer"):
        GrainSet.from_labels(att, lab.astype(float))
    with pytest.raises(ValueError, match="non-negative"):
        GrainSet.from_labels(att, -lab)
    with pytest.raises(ValueError, match="empty grain"):
        GrainSet.from_labels(np.where(lab == 2, 0.0, att), lab)
    with pytest.raises(ValueError, match="NaN"):
        GrainSet.from_labels(np.where(lab == 2, np.nan, att), lab)
    gs = GrainSet.from_labels(att, lab)
    geo = cone()
    with pytest.raises(ValueError, match="q must have shape"):
        gs.project(geo, np.zeros((gs.n_grains, 3)))
    with pytest.raises(ValueError, match="NaN"):
        gs.project(geo, np.full((gs.n_grains, 6), np.nan))
    with pytest.raises(ValueError, match="2D geometry cannot"):
        gs.project(Parallel2D(1.0, 10, [0.0]))
    c = gs.centres[0]
    inside = VectorGeometry(det_center=[c + [0, 0, 80.0]], det_u=[[1, 0, 0]], det_v=[[0, 1, 0]],
                            detector_shape=(8, 8), source=[c])
    with pytest.raises(ValueError, match="source lies inside the bounding box of grain 0"):
        gs.project(inside)


def test_from_volumes_equals_from_labels(rng):
    """Grains given one by one on their own boxes (shifted by whole voxels) are the same grains
    as those cut from the assembled volume: same boxes, centres and projections."""
    from grainlab.tomo import Volume

    att, lab = blob_sample(rng, n=3, radius=3.5)
    h, origin = (0.5, 0.6, 0.7), (1.0, 2.0, 3.0)
    ref = GrainSet.from_labels(att, lab, voxel_size=h, origin=origin)
    vols = []
    for k in ref.labels:
        # each grain on a box 2 voxels wider than its label's, placed by whole-voxel shifts
        zs, ys, xs = np.nonzero(lab == k)
        lo = np.array([zs.min(), ys.min(), xs.min()]) - 2
        hi = np.array([zs.max(), ys.max(), xs.max()]) + 3
        box = np.zeros(hi - lo)
        inside = lab == k
        box[zs - lo[0], ys - lo[1], xs - lo[2]] = att[inside]
        vols.append(Volume(box, h, np.array(origin) + lo[::-1] * np.array(h)))
    gs = GrainSet.from_volumes(vols)
    np.testing.assert_allclose(gs.lower, ref.lower, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gs.upper, ref.upper, rtol=0, atol=1e-12)
    np.testing.assert_allclose(gs.centres, ref.centres, rtol=1e-13)
    geo = cone()
    q = rng.uniform(-0.5, 0.5, size=(gs.n_grains, 6))
    np.testing.assert_allclose(gs.project(geo, q), ref.project(geo, q), rtol=1e-13, atol=1e-13)
    with pytest.raises(ValueError, match="empty grain"):
        GrainSet.from_volumes([Volume(np.zeros((3, 3, 3)), h)])
    with pytest.raises(ValueError, match="whole-voxel shift"):
        GrainSet.from_volumes([vols[0], Volume(vols[1].data, h, vols[1].origin + 0.1)])
    with pytest.raises(TypeError, match="Volume"):
        GrainSet.from_volumes([att])
