"""Noise models and the Fisher prediction of the D-DPC error (thesis sec. 3.2)."""
import numpy as np
import pytest

from grainlab.ddpc import GrainSet
from grainlab.ddpc.noise import detector_sigma, fisher, gaussian_noise, monte_carlo, realistic_noise, sigma_for_snr
from grainlab.tomo import Parallel2D
from grainlab.tomo.phantoms import ellipse_image


def test_gaussian_noise_statistics(rng):
    p = np.zeros((50, 400))
    n = gaussian_noise(p, 0.3, rng)
    # sample mean and std of 20 000 draws: standard errors 0.3/141 and 0.3/200
    assert abs(n.mean()) < 4 * 0.3 / np.sqrt(n.size)
    assert abs(n.std() - 0.3) < 4 * 0.3 / np.sqrt(2 * n.size)
    with pytest.raises(ValueError, match="sigma"):
        gaussian_noise(p, -1.0, rng)


def test_sigma_for_snr_gives_that_snr_as_the_thesis_measures_it(rng):
    """Two copies noised with sigma_for_snr(P, s) measure SNR s by (2.40) (tomo.snr, an
    independent implementation of the measurement).  ||b2 - b1|| over K = 40 000 pixels has a
    relative standard error 1 / sqrt(2 K) = 0.35 %; we accept 4 of them."""
    from grainlab.tomo import snr

    p = np.tile(ellipse_image((200, 200), 1.0, 40.0, 70.0).sum(axis=0), (200, 1))   # 200 rows of an ellipse's chords
    for target in (2.0, 50.0):
        sigma = sigma_for_snr(p, target)
        b1, b2 = gaussian_noise(p, sigma, rng), gaussian_noise(p, sigma, rng)
        assert snr(b1, b2) == pytest.approx(target, rel=4 / np.sqrt(2 * p.size))
    # relative to the RMS of the projections, not to their maximum
    assert sigma_for_snr(p, 50.0) == pytest.approx(np.sqrt(np.mean(p ** 2)) / np.sqrt(2 * 50.0 ** 2 - 0.5))
    with pytest.raises(ValueError, match="snr"):
        sigma_for_snr(p, 0.4)
    with pytest.raises(ValueError, match="all zero"):
        sigma_for_snr(np.zeros((3, 4)), 50.0)


def test_detector_model_equations():
    # (3.16) at two gray levels, by hand
    assert detector_sigma(10000.0) == pytest.approx(np.sqrt(6000 - 2230) + 3.66)
    assert detector_sigma(2230 / 0.6) == pytest.approx(3.66)
    with pytest.raises(ValueError, match="3716"):
        detector_sigma(1000.0)


def test_realistic_noise_maps_range_and_scales_with_gray_level():
    p = np.tile(np.linspace(0.0, 30.0, 7), (20000, 1))
    rng = np.random.default_rng(3)
    pn = realistic_noise(p, 5000.0, 50000.0, rng)
    # mean preserved to first order; the spread follows sigma(G) / (rho G) from (3.18)-(3.20)
    rho = -np.log(5000 / 50000) / 30.0
    g = 50000 * np.exp(-rho * p[0])
    expected = detector_sigma(g) / (rho * g)
    np.testing.assert_allclose(pn.std(axis=0), expected, rtol=0.05)   # 20 000 draws: 1 % std error
    np.testing.assert_allclose(pn.mean(axis=0), p[0], atol=4 * expected.max() / np.sqrt(20000) + 1e-3)


def ellipse_grain():
    """The thesis's check grain: an ellipse of 14 x 30 vox (smooth edges), tilted by 20 degrees."""
    img = ellipse_image((40, 40), 1.0, 7.0, 15.0, angle_deg=20.0, supersample=4)
    return GrainSet.from_labels(img, (img > 0).astype(np.int32), 1.0)


def test_fisher_blocks_are_jtj(rng):
    gs = ellipse_grain()
    geo = Parallel2D(1.0, 60, [22.5, 112.5])
    q = np.array([[0.3, -0.2, 0.03]])
    m = fisher(gs, geo, q)
    j = gs.jacobian(geo, q).toarray()
    np.testing.assert_allclose(m[0], j.T @ j, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(m[0]) > 0)          # two projections: observable
    m1 = fisher(gs, Parallel2D(1.0, 60, [22.5]), q)
    ev = np.linalg.eigvalsh(m1[0])
    assert ev.min() < 1e-8 * ev.max()                      # one projection: singular (3.14)


def test_monte_carlo_matches_fisher_at_grid_aligned_views_with_joseph():
    """The thesis's check case, theta = 0 and 90 degrees: the rays run along the voxel grid, where
    the chord model of a voxel grain is a staircase in sub-voxel motions (its scatter collapses
    onto the steps: measured variance ratios ~0.02).  Joseph's interpolating model is smooth
    there, so var(delta q) = sigma^2 M^-1 (3.10b) must hold: 300 draws, relative standard error
    of a sample variance sqrt(2 / 299) = 8 %, 3 of them accepted (measured 1.05, 0.95, 0.97)."""
    gs = ellipse_grain()
    geo = Parallel2D(1.0, 60, [0.0, 90.0])
    q_true = np.array([[0.3, -0.2, np.deg2rad(2.0)]])
    n = 300
    out = monte_carlo(gs, geo, q_true, sigma=0.5, n_realisations=n, seed=7, workers=2, method="joseph")
    assert all(s[0] == "converged" for s in out["status"])
    ratio = np.diag(out["covariance"][0]) / np.diag(out["predicted"][0])
    assert np.all(np.abs(ratio - 1) < 3 * np.sqrt(2 / (n - 1))), ratio


@pytest.mark.slow
def test_monte_carlo_matches_fisher_prediction():
    """var(delta q) = sigma^2 M^-1 (3.10b) against 300 noisy correlations.  The sample variance of
    N draws has a relative standard error sqrt(2 / (N - 1)) = 8 %; we accept 3 of them."""
    gs = ellipse_grain()
    geo = Parallel2D(1.0, 60, [22.5, 112.5])
    q_true = np.array([[0.3, -0.2, np.deg2rad(2.0)]])
    n = 300
    out = monte_carlo(gs, geo, q_true, sigma=0.5, n_realisations=n, seed=7, workers=2)
    ratio = np.diag(out["covariance"][0]) / np.diag(out["predicted"][0])
    assert np.all(np.abs(ratio - 1) < 3 * np.sqrt(2 / (n - 1))), ratio
    # deterministic: the same seed gives the same draws whatever the number of workers
    again = monte_carlo(gs, geo, q_true, sigma=0.5, n_realisations=8, seed=7, workers=1)
    a = monte_carlo(gs, geo, q_true, sigma=0.5, n_realisations=8, seed=7, workers=2)
    np.testing.assert_array_equal(again["dq"], a["dq"])


def test_one_projection_is_singular_and_a_disc_hides_its_rotation():
    """(3.14): with one projection M has rank 2 (nothing moves the grain's projection when it
    slides along the beam); (3.15): for a disc the rotation term of M vanishes up to the
    voxelisation of its edge, while for the ellipse it does not.  The disc's residual term is a
    property of the voxel chord model, so it is measured with the one-voxel secant, which
    smooths the voxel steps (the analytic derivative sees every voxel corner crossing a ray:
    measured 0.046 for the disc against 0.11 for the ellipse; the secant: 0.005 against 0.11)."""
    from grainlab.tomo.phantoms import ellipse_image

    ell = ellipse_grain()
    m1 = fisher(ell, Parallel2D(1.0, 60, [22.5]))[0]
    ev = np.linalg.eigvalsh(m1)
    assert ev[0] <= 1e-10 * ev[-1] and ev[1] > 1e-3 * ev[-1]
    disc_img = ellipse_image((40, 40), 1.0, 11.0, 11.0, supersample=8)
    disc = GrainSet.from_labels(disc_img, (disc_img > 0).astype(np.int32), 1.0)
    geo = Parallel2D(1.0, 60, [22.5, 112.5])
    ratios = {}
    for name, gs in (("disc", disc), ("ellipse", ell)):
        m = fisher(gs, geo, secant_step=1.0)[0]
        d = gs.size[0]
        ratios[name] = m[2, 2] * d ** -2 / np.mean(np.diag(m)[:2])   # scaled rotation vs translation
    assert ratios["disc"] < 0.01 and ratios["ellipse"] > 0.05, ratios


def test_error_against_number_of_projections():
    """Fig. 3.2: with n evenly spread projections the Fisher blocks add up, so the predicted
    translation error falls like n^-1/2 once the angles sample the grain's outline (n >= 4 for
    this ellipse; measured within 1 % with the one-voxel secant, whereas the analytic chord
    derivative swings by +-20 % with the views that happen to align with the voxel grid); the
    Monte-Carlo errors follow at n = 2 and 6 (within 3 relative standard errors of a variance
    from 200 draws, 3 sqrt(2/199) = 30 %)."""
    gs = ellipse_grain()
    stds = {}
    for n_proj in (2, 4, 8, 16, 32):
        geo = Parallel2D(1.0, 60, 22.5 + np.arange(n_proj) * 180.0 / n_proj)
        m = fisher(gs, geo, secant_step=1.0)[0]
        stds[n_proj] = np.sqrt(np.diag(0.5 ** 2 * np.linalg.inv(m)))
    ref = stds[32][:2] * np.sqrt(32)
    for n_proj in (4, 8, 16):
        np.testing.assert_allclose(stds[n_proj][:2] * np.sqrt(n_proj), ref, rtol=0.03)
    for n_proj in (2, 6):
        geo = Parallel2D(1.0, 60, 22.5 + np.arange(n_proj) * 180.0 / n_proj)
        out = monte_carlo(gs, geo, np.zeros((1, 3)), sigma=0.5, n_realisations=200, seed=3, workers=2)
        ratio = np.diag(out["covariance"][0]) / np.diag(out["predicted"][0])
        assert np.all(np.abs(ratio - 1) < 3 * np.sqrt(2 / 199)), (n_proj, ratio)
