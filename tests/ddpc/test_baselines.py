"""Tests of the Table 2.5 baselines (grainlab.ddpc.baselines) against known motions.

Truth: grains voxelised analytically (partial volume) at their reference pose and at a pose
moved by a known translation / rotation -- no resampling of one volume into the other.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grainlab.ddpc.baselines import id_track, volume_registration
from grainlab.tomo.scanner import Ellipsoid, Sample


def _states(q, scale=1.0):
    rot = Rotation.from_euler("xyz", [20, 40, 10], degrees=True).as_matrix()
    grains = (Ellipsoid(scale * np.array([-6.0, 0.5, 0.3]), scale * np.array([4.5, 3.0, 2.5]), rot, mu=1.0),
              Ellipsoid(scale * np.array([6.5, -0.4, -0.6]), scale * np.array([3.5, 4.0, 2.8]), rot.T, mu=0.8))
    s0 = Sample(grains)
    s1 = s0.move_grains(q)
    shape = tuple(int(scale * n) for n in (24, 24, 36))
    v0, l0 = s0.voxelise(shape, 1.0, supersample=4, dtype=np.float64)
    v1, l1 = s1.voxelise(shape, 1.0, supersample=4, dtype=np.float64)
    return s0, v0, l0, v1, l1


def test_id_track_pairs_and_displacements():
    q = np.array([[1.25, -0.5, 0.75, 0, 0, 0], [-0.5, 1.0, 0.25, 0, 0, 0]])
    s0, v0, l0, v1, l1 = _states(q)
    # swap the labels of the deformed state: the pairing must find them again
    l1 = np.where(l1 == 1, 2, np.where(l1 == 2, 1, 0))
    res = id_track(l0, v0, l1, v1, search_radius=3.0)
    assert res.pairs.tolist() == [[0, 1], [1, 0]]
    # centres of mass of 4^3-supersampled ellipsoids: the partial-volume error of the centre is a
    # small fraction of a voxel (measured < 0.02); 0.05 voxel bounds it
    np.testing.assert_allclose(res.u, q[:, :3], rtol=0, atol=0.05)
    with pytest.raises(ValueError, match="no grain"):
        id_track(l0, v0, np.zeros_like(l1), v1, 3.0)


def test_volume_registration_recovers_a_rigid_motion():
    q = np.array([[1.3, -0.6, 0.4, *np.radians([3.0, -2.0, 1.5])], [-0.7, 0.9, 0.2, *np.radians([-2.5, 1.0, 2.0])]])
    s0, v0, l0, v1, l1 = _states(q, scale=2.0)            # grains 10-18 voxels across
    res = volume_registration(v0, l0, v1, search_voxels=3)
    # the truth about each label's centre of mass c (the registration's centre of rotation)
    truth = q.copy()
    for i in range(2):
        r = Rotation.from_rotvec(q[i, 3:]).as_matrix()
        truth[i, :3] += (r - np.eye(3)) @ (res.centres[i] - s0.grains[i].center)
    # a rotated partial-volume image is not the partial-volume image of the rotated grain: the
    # interpolation mismatch at the edges biases the fit (measured 0.011 voxel, 0.92 degree here);
    # 0.05 voxel and 1.5 degree -- the accuracy class of DV-DIC in Table 2.5 (0.3-1.3 voxel)
    np.testing.assert_allclose(res.q[:, :3], truth[:, :3], rtol=0, atol=0.05)
    np.testing.assert_allclose(np.degrees(res.q[:, 3:]), np.degrees(truth[:, 3:]), rtol=0, atol=1.5)
    assert np.all(res.residual < 0.05) and res.success.all()
