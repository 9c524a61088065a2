"""Tests of grainlab.tomo.segmentation against independent truth.

Perona-Malik with a huge kappa is the explicit heat equation, compared with SciPy's
convolution by the same 3-point stencil (reflecting boundary = 'nearest' padding); segmentation
of a clean voxelised phantom must find its grains (the scanner's exact labels) with Dice >= 0.95;
the quality report must flag constructed splits and merges.
"""
import warnings

import numpy as np
import pytest
from scipy import ndimage

from grainlab.tomo import Volume
from grainlab.tomo.scanner import ellipsoid_pack
from grainlab.tomo.segmentation import (SegmentationWarning, choose_h, distance_map, perona_malik, quality,
                                        segment, seeds)


def test_perona_malik_large_kappa_is_the_heat_equation(rng):
    img = rng.normal(size=(12, 14, 10))
    dt = 0.15
    ours = perona_malik(img, kappa=1e12, iterations=7, dt=dt)
    ref = img.copy()
    stencil = np.zeros((3, 3, 3))
    stencil[1, 1, 1] = 1 - 6 * dt
    for ax in range(3):
        for end in (0, 2):
            idx = [1, 1, 1]
            idx[ax] = end
            stencil[tuple(idx)] = dt
    for _ in range(7):
        ref = ndimage.convolve(ref, stencil, mode="nearest")
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_perona_malik_keeps_edges_and_removes_noise(rng):
    img = np.zeros((20, 20, 20))
    img[:, :, 10:] = 1.0
    noisy = img + rng.normal(0, 0.05, img.shape)
    out = perona_malik(noisy, kappa=0.15, iterations=20)
    assert np.std(out[:, :, :8] ) < 0.5 * 0.05                  # noise diffused away
    jump = out[:, :, 10].mean() - out[:, :, 9].mean()
    assert jump > 0.9                                           # the edge stays sharp
    np.testing.assert_allclose(perona_malik(np.ones((5, 5)), 0.1, 10), 1.0, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="stable"):
        perona_malik(img, 0.1, dt=0.2)


@pytest.fixture(scope="module")
def pack():
    sample = ellipsoid_pack(3, seed=2, grain_size=12.0, elongation=0.15, spacing=14.5)
    shape = (48, 48, 48)
    vol, labels = sample.voxelise(shape, 1.0, supersample=2, dtype=np.float64)
    return sample, vol, labels


def test_segment_clean_phantom(pack):
    sample, vol, truth = pack
    s = segment(vol, diffusion_iterations=0)
    q = quality(s.labels, truth)
    assert q.n_found == sample.n_grains == 27
    assert q.ok
    assert q.dice.min() >= 0.95
    g = s.grains(vol)
    assert g.n_grains == 27
    # centres of mass of the labels against the exact ellipsoid centres (partial volume, <= 0.2 vox)
    order = q.matched - 1
    np.testing.assert_allclose(g.centres[order], sample.centres, rtol=0, atol=0.2)


def test_segment_noisy_phantom_with_diffusion(pack, rng):
    sample, vol, truth = pack
    noisy = Volume(vol.data + rng.normal(0, 0.1, vol.shape), 1.0)
    s = segment(noisy, diffusion_iterations=10)
    q = quality(s.labels, truth)
    assert q.ok and q.dice.min() >= 0.9


def test_choose_h_on_two_touching_balls():
    z, y, x = np.mgrid[:30, :20, :20]
    b = ((x - 10) ** 2 + (y - 10) ** 2 + (z - 9) ** 2 < 36) | ((x - 10) ** 2 + (y - 10) ** 2 + (z - 20) ** 2 < 36)
    d = distance_map(b)
    h, hs, counts = choose_h(d, n_grains=2)
    assert seeds(d, h).max() == 2
    h_free, _, _ = choose_h(d)
    assert seeds(d, h_free).max() == 2
    with pytest.raises(ValueError, match="gives 5 seeds"):
        choose_h(d, n_grains=5)


def test_seeds_of_a_plateau_maximum_are_one_seed():
    """The h-dome's regional maxima, not h_maxima's summits: a maximum made of two equal peaks
    across a shallow saddle is one maximum of dynamic 5.83 (1-D: the saddle is 0.17 below)."""
    d = np.array([0, 1, 2, 3, 4, 5, 5.83, 5.66, 5.83, 5, 4, 3, 2, 1, 0.0])
    from skimage.morphology import h_maxima
    assert ndimage.label(h_maxima(d, 2.5))[1] == 2          # what the former seeding kept
    assert seeds(d, 0.1).max() == 2                          # h below the saddle's 0.17: two domes
    for h in (0.2, 0.5, 2.5, 5.0, 5.8):
        assert seeds(d, h).max() == 1
    assert seeds(d, 5.9).max() == 0                          # no dome of that height
    two = np.r_[d, d]                                        # two separate grains: two seeds
    assert seeds(two, 2.5).max() == 2


def test_convex_grain_with_two_equal_distance_peaks_gets_one_seed():
    """A voxelised ellipsoid (convex: one grain) whose distance map has two equal maxima, 5.099
    voxels, in separate components of h_maxima for every h: one seed and one label at any h
    below its height."""
    from scipy.spatial.transform import Rotation
    from skimage.morphology import h_maxima

    axes = np.array([8.11007597, 7.87924544, 5.2186082])
    rot = Rotation.from_rotvec([0.5726592, -1.22417569, 2.61725379]).as_matrix()
    centre = np.array([0.22001112, -0.36709399, -0.01683068])
    n = 22
    xyz = np.stack(np.mgrid[:n, :n, :n][::-1], -1) - (n - 1) / 2 - centre
    grain = (((xyz @ rot) / axes) ** 2).sum(-1) <= 1
    d = distance_map(grain)
    full = np.ones((3, 3, 3))
    assert all(ndimage.label(h_maxima(d, h), structure=full)[1] == 2 for h in (0.5, 1, 2, 3, 4, 5))
    for h in (0.25, 0.5, 1, 2, 3, 4, 5):
        assert seeds(d, h).max() == 1
    vol = Volume(np.pad(grain, 3).astype(np.float64), 1.0)
    for count in (None, 1):            # the plateau choice of h, and the thesis's count
        with pytest.warns(SegmentationWarning, match="one label"):      # a one-grain volume says so
            assert segment(vol, diffusion_iterations=0, n_grains_in_region=count).n_grains == 1


def test_quality_flags_splits_and_merges():
    truth = np.zeros((10, 10, 10), dtype=np.int32)
    truth[:, :, :3] = 1
    truth[:, :, 3:6] = 2
    truth[:, :, 6:] = 3
    labels = np.zeros_like(truth)
    labels[:5, :, :3] = 1
    labels[5:, :, :3] = 2          # grain 1 split in two
    labels[:, :, 3:] = 3           # grains 2 and 3 merged
    q = quality(labels, truth)
    assert q.over == [1] and q.under == [3] and not q.ok
    assert q.dice[0] == pytest.approx(2 * 150 / (150 + 300))


def test_bad_segmentations():
    empty = Volume(np.zeros((10, 10, 10)), 1.0)
    with pytest.raises(ValueError, match="no grain"):
        segment(empty, diffusion_iterations=0, thresh=0.5)
    vol = np.zeros((12, 12, 12))
    vol[:, 3:9, 3:9] = 1.0         # one grain through the whole height: touches the border
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        segment(Volume(vol, 1.0), diffusion_iterations=0, h=1.0)
    assert any(issubclass(x.category, SegmentationWarning) and "border" in str(x.message) for x in w)
