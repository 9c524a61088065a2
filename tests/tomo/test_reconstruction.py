"""Tests of grainlab.tomo.reconstruction (SART / OS-SART, noise estimates (2.40)-(2.41)).

Truth: a phantom volume whose projections are made by the same operator A (consistent data:
SART must converge to it), Gaussian noise of known sigma (the estimators must find it within
their sampling error), and an uninterrupted run (a resumed run must reproduce it bit for bit).
"""
import numpy as np
import pytest

from grainlab.tomo import Parallel3D, Volume, project
from grainlab.tomo.phantoms import ellipsoid_volume
from grainlab.tomo.reconstruction import discrepancy_target, noise_sigma, relative_noise, sart, snr

# The algorithm's tests run on the lumped chord model, the operator their data are made with
# (``project``'s default); sart's own default is the D-DPC default model (Joseph, 2 x 2 sub-rays).
CHORDS = {"method": "jacobs", "subrays": 1}


@pytest.fixture(scope="module")
def phantom():
    shape = (20, 20, 20)
    data = ellipsoid_volume(shape, 1.0, [6.0, 4.5, 3.5], center=[0.7, -0.4, 0.3], mu=1.0, supersample=2)
    data += ellipsoid_volume(shape, 1.0, [2.5, 2.5, 2.5], center=[-4.0, 3.0, 4.5], mu=0.5, supersample=2)
    vol = Volume(data.astype(np.float64), 1.0)
    g = Parallel3D(1.0, (24, 30), np.linspace(0, 180, 40, endpoint=False))
    return vol, g, project(vol, g)


@pytest.mark.parametrize("subsets", [1, 8])
def test_consistent_data_converge(phantom, subsets):
    vol, g, b = phantom
    like = Volume(np.zeros(vol.shape), 1.0)
    r = sart(b, g, like, iterations=30, subsets=subsets, stall=0.0, **CHORDS)
    eps = np.array(r.epsilon)
    assert eps[0] == pytest.approx(1.0)
    # SART decreases the weighted residual every pass; the plain residual (2.39) follows it
    assert np.all(np.diff(eps) < 0)
    # after 30 passes (measured: SART eps 0.027, error 0.093; OS-SART(8) eps 0.0017, error 0.017);
    # the bounds are about twice those: convergence, not a particular rate, is what is tested
    assert eps[-1] < (0.004 if subsets == 8 else 0.05)
    err = np.linalg.norm(r.volume.data - vol.data) / np.linalg.norm(vol.data)
    assert err < (0.04 if subsets == 8 else 0.2)
    assert r.volume.data.min() >= 0.0


def test_subray_sart_converges_on_its_own_operator(phantom):
    """SART with subrays=2 fits data made by its linear operator (beam="mean"), whose adjoint
    it uses; the same passes on the lumped model stall at that model's misfit."""
    vol, g, _ = phantom
    b = project(vol, g, subrays=2, beam="mean")
    like = Volume(np.zeros(vol.shape), 1.0)
    r = sart(b, g, like, iterations=30, subsets=8, stall=0.0, method="jacobs", subrays=2)
    assert np.all(np.diff(r.epsilon) < 0)
    # measured eps 0.0024 after 30 passes (error 0.028): the bound is about twice it, as above
    assert r.epsilon[-1] < 0.005
    # the lumped model cannot fit these data: measured eps 0.019 (error 0.067)
    lumped = sart(b, g, like, iterations=30, subsets=8, stall=0.0, **CHORDS)
    assert lumped.epsilon[-1] > 4 * r.epsilon[-1]


def test_os_sart_is_faster_per_pass(phantom):
    vol, g, b = phantom
    like = Volume(np.zeros(vol.shape), 1.0)
    e1 = sart(b, g, like, iterations=5, subsets=1, stall=0.0, **CHORDS).epsilon[-1]
    e8 = sart(b, g, like, iterations=5, subsets=8, stall=0.0, **CHORDS).epsilon[-1]
    assert e8 < 0.5 * e1


def test_discrepancy_stop(phantom):
    vol, g, b = phantom
    rng = np.random.default_rng(5)
    sigma = 0.02 * float(b.max())
    b1 = b + rng.normal(0, sigma, b.shape)
    b2 = b + rng.normal(0, sigma, b.shape)
    target = discrepancy_target(b1, b2, tau=1.05)
    r = sart(b1, g, Volume(np.zeros(vol.shape), 1.0), iterations=100, subsets=8, target=target, stall=0.0,
             **CHORDS)
    assert r.stopped == "target"
    assert r.epsilon[-1] <= target < r.epsilon[-2]


def test_default_model_converges_on_its_own_operator(phantom):
    """sart's defaults are D-DPC's: Joseph's model with 2 x 2 sub-rays (beam="mean")."""
    vol, g, _ = phantom
    b = project(vol, g, method="joseph", subrays=2, beam="mean")
    r = sart(b, g, Volume(np.zeros(vol.shape), 1.0), iterations=30, subsets=8, stall=0.0)
    assert np.all(np.diff(r.epsilon) < 0)
    assert r.epsilon[-1] < 0.008           # measured 0.0038 after 30 passes; about twice it, as above


def sphere_projections(g, centre, radius, subrays=4):
    """Parallel-beam projections of a homogeneous ball from its closed-form chord
    2 sqrt(R^2 - r^2), averaged over subrays x subrays sub-rays per pixel: data that no voxel
    image fits exactly (its edge is sharp at every scale)."""
    o, d, _ = g.rays(subrays)
    w = o - np.asarray(centre)
    along = np.einsum("...i,...i->...", w, d)
    r2 = np.einsum("...i,...i->...", w, w) - along ** 2
    return (2.0 * np.sqrt(np.clip(radius ** 2 - r2, 0.0, None))).mean(axis=-1)


def test_target_out_of_reach_stops_by_itself():
    """On an analytic ball the residual of 80 passes levels off at epsilon_80 (measured 1.90 %):
    a target below it stops "unreachable" long before the cap, naming the prediction; a target
    just above it is reached (no false alarm); one further above stops on "target" earlier."""
    g = Parallel3D(1.0, (24, 30), np.linspace(0, 180, 40, endpoint=False))
    b = sphere_projections(g, (0.7, -0.4, 0.3), 6.0)
    like = Volume(np.zeros((20, 20, 20)), 1.0)
    long = sart(b, g, like, iterations=80, subsets=8, stall=0.0)
    floor = long.epsilon[-1]
    assert long.stopped == "iterations" and floor > 0.01          # the model cannot fit these data
    for factor, most_passes in ((0.5, 12), (0.9, 25)):
        r = sart(b, g, like, iterations=80, subsets=8, stall=0.0, target=factor * floor)
        assert r.stopped == "unreachable" and r.iterations <= most_passes
        assert "out of reach" in r.message and "cap of 80 passes" in r.message
        assert min(long.epsilon) > factor * floor                 # it was indeed never reached
    near = sart(b, g, like, iterations=80, subsets=8, stall=0.0, target=1.02 * floor)
    assert near.stopped == "target" and near.epsilon[-1] <= 1.02 * floor
    assert "reached the discrepancy target" in near.message


def test_air_offset_recovers_the_source_intensity():
    """A scan at 1.05 x the flat field's intensity is offset by -log 1.05 (the scanner's own
    model of the drift, with Poisson noise and flat/dark fields); 4 air columns on each side
    give it back.  Sampling error of the median of 8 x 39 air pixels of noise ~1.2e-3:
    1.25 x 1.2e-3 / sqrt(312) = 8.5e-5; the bound is 5 of them (measured: 1.4e-4 at worst)."""
    from grainlab.tomo import scanner as sc
    from grainlab.tomo.reconstruction import air_offset
    sample = sc.syringe(3, seed=1, diameter=6.0, height=8.0, grain_size=2.5)
    geo = sc.thesis_geometry(np.linspace(0, 180, 6, endpoint=False), binning=8)
    scan = sc.Scanner(geo, i0=1e5, frames=10, subrays=1)
    p = scan.projections(sample, np.random.default_rng(3), intensity=1.05)
    assert np.std(p[..., :4]) < 2e-3 and float(p.max()) > 0.1     # air at the edges, the sample inside
    np.testing.assert_allclose(air_offset(p, columns=4), -np.log(1.05), atol=5 * 8.5e-5)
    with pytest.raises(ValueError, match="columns"):
        air_offset(p, columns=p.shape[-1])
    with pytest.raises(ValueError, match="projections"):
        air_offset(p[0, 0])


def test_noise_estimates(rng):
    b = rng.uniform(1.0, 2.0, size=(10, 40, 50))
    sigma = 0.03
    b1 = b + rng.normal(0, sigma, b.shape)
    b2 = b + rng.normal(0, sigma, b.shape)
    n = b.size
    # sample std of n normal values: relative error ~ 1/sqrt(2 n); 5 of those
    assert noise_sigma(b1, b2) == pytest.approx(sigma, rel=5 / np.sqrt(2 * n))
    rel = sigma * np.sqrt(n) / np.linalg.norm(b)
    assert relative_noise(b1, b2) == pytest.approx(rel, rel=5 / np.sqrt(2 * n) + 1e-3)
    assert snr(b1, b2) == pytest.approx(1 / (np.sqrt(2) * rel), rel=5 / np.sqrt(2 * n) + 1e-3)
    # a source drift between the scans (affine gray levels) is not noise when affine=True
    drifted = 1.1 * b2 - 0.05
    assert noise_sigma(b1, drifted, affine=True) == pytest.approx(1.1 * sigma, rel=5 / np.sqrt(2 * n) + 1e-3)
    assert noise_sigma(b1, drifted) > 2 * sigma
    with pytest.raises(ValueError, match="identical"):
        snr(b1, b1)
    with pytest.raises(ValueError, match="different shapes"):
        snr(b1, b2[:5])


def test_checkpoint_resume_is_exact(phantom, tmp_path):
    vol, g, b = phantom
    like = Volume(np.zeros(vol.shape, dtype=np.float32), 1.0)
    full = sart(b, g, like, iterations=6, subsets=4, stall=0.0, **CHORDS)
    ck = tmp_path / "sart.h5"
    sart(b, g, like, iterations=3, subsets=4, stall=0.0, checkpoint=ck, checkpoint_every=1, **CHORDS)
    resumed = sart(b, g, like, iterations=6, subsets=4, stall=0.0, checkpoint=ck, **CHORDS)
    np.testing.assert_array_equal(resumed.volume.data, full.volume.data)
    assert resumed.epsilon == full.epsilon
    with pytest.raises(ValueError, match="another reconstruction"):
        sart(b * 2, g, like, iterations=6, subsets=4, checkpoint=ck, **CHORDS)


def test_bad_input(phantom):
    vol, g, b = phantom
    like = Volume(np.zeros(vol.shape), 1.0)
    with pytest.raises(ValueError, match="shape"):
        sart(b[:3], g, like, **CHORDS)
    with pytest.raises(ValueError, match="relaxation"):
        sart(b, g, like, relaxation=2.5, **CHORDS)
    with pytest.raises(ValueError, match="all zero"):
        sart(np.zeros_like(b), g, like, **CHORDS)
    with pytest.raises(ValueError, match="NaN"):
        sart(np.full_like(b, np.nan), g, like, **CHORDS)
    with pytest.raises(TypeError, match="Volume"):
        sart(b, g, vol.data, **CHORDS)
