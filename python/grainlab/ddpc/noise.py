"""Noise and the statistical error of D-DPC (thesis sec. 3.2).

* :func:`gaussian_noise`: P + N(0, sigma^2) on every pixel, eq. (3.1); :func:`sigma_for_snr`
  the sigma that gives a requested SNR as the thesis measures it (2.40).
* :func:`realistic_noise`: the detector model of the thesis: gray levels by Beer-Lambert
  (3.18)-(3.19), gray-level-dependent noise sigma(G) = sqrt(0.6 G - 2230) + 3.66 (3.16)-(3.17),
  back to projections (3.20).
* :func:`fisher`: the per-grain blocks M_i = sum_p dP/dq_i dP/dq_i^T (3.9a), (3.12)-(3.13); the
  predicted covariance of the measured motion is sigma^2 M_i^-1 (3.10b).
* :func:`monte_carlo`: repeated correlations of noisy copies of the same projections, started
  at the truth; returns the empirical covariance of delta q beside the Fisher prediction.
  Realisations are seeded one by one from a SeedSequence, so results do not depend on the
  number of workers; the workers are threads (the kernels release the GIL).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .._validation import float_array
from .correlate import correlate
from .grains import GrainSet

__all__ = ["gaussian_noise", "sigma_for_snr", "detector_sigma", "realistic_noise", "fisher", "monte_carlo"]


def gaussian_noise(projections, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Projections corrupted by independent Gaussian noise of standard deviation sigma (3.1)."""
    p = float_array("projections", projections)
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be finite and >= 0, got {sigma!r}")
    return p + rng.normal(0.0, sigma, size=p.shape).astype(p.dtype)


def sigma_for_snr(projections, snr: float) -> float:
    """Per-pixel sigma of Gaussian noise for which two noisy copies b1, b2 of ``projections``
    have, in expectation, the signal-to-noise ratio ``snr`` of eq. (2.40),
    1/2 ||b1 + b2|| / ||b2 - b1|| (:func:`grainlab.tomo.snr`, the thesis's measurement).

    With K pixels, E||b1 + b2||^2 = 4 ||P||^2 + 2 K sigma^2 and E||b2 - b1||^2 = 2 K sigma^2, so
    sigma = ||P|| / sqrt(K (2 SNR^2 - 1/2)), about P_rms / (sqrt 2 SNR).  This SNR is relative to
    the RMS of the projections, not their maximum: on a dense pack sigma = max P / 50 is an SNR of
    about 9 by (2.40).
    """
    p = float_array("projections", projections)
    if not (np.isfinite(snr) and snr > 0.5):
        raise ValueError(f"snr must be finite and > 1/2 (eq. (2.40) is >= 1/2 for any noise), got {snr!r}")
    norm = float(np.linalg.norm(p.astype(np.float64)))
    if not norm > 0:
        raise ValueError("projections are all zero: no signal to set a noise level against")
    return norm / float(np.sqrt(p.size * (2.0 * snr ** 2 - 0.5)))


def detector_sigma(gray) -> np.ndarray:
    """Noise standard deviation of the thesis's detector at gray level G, eq. (3.16).

    Defined for G >= 2230 / 0.6 (about 3717); smaller gray levels raise ValueError."""
    g = np.asarray(gray, dtype=np.float64)
    if np.any(0.6 * g < 2230.0):
        raise ValueError("eq. (3.16) is defined for gray levels G >= 3716.7 only")
    return np.sqrt(0.6 * g - 2230.0) + 3.66


def realistic_noise(projections, g_min: float, g_max: float, rng: np.random.Generator) -> np.ndarray:
    """Projections corrupted with the detector model of sec. 3.2 ((3.16)-(3.20)).

    The largest projection value is mapped to the detector's darkest gray level ``g_min`` and
    zero to ``g_max`` (3.19): rho = -log(g_min / g_max) / P_max, G = g_max exp(-rho P) (3.18);
    each G gets Gaussian noise of standard deviation sigma(G) (3.16)-(3.17); the result is
    P_N = -log(G_N / g_max) / rho (3.20).
    """
    p = float_array("projections", projections)
    if not (3716.7 <= g_min < g_max):
        raise ValueError("need 3716.7 <= g_min < g_max (the range where (3.16) holds)")
    p_max = float(p.max())
    if not p_max > 0:
        raise ValueError("projections must contain positive values")
    rho = -np.log(g_min / g_max) / p_max
    g = g_max * np.exp(-rho * p.astype(np.float64))
    g_noisy = g + rng.normal(size=g.shape) * detector_sigma(g)
    if np.any(g_noisy <= 0):
        raise ValueError("noise drove a gray level to <= 0; the detector range is too small")
    return (-np.log(g_noisy / g_max) / rho).astype(p.dtype)


def fisher(grains: GrainSet, geometry, q=None, subrays: int = 1, secant_step=None,
           method: str = "jacobs") -> np.ndarray:
    """Per-grain Fisher blocks M_i = J_i^T J_i, shape (n_grains, d, d) (3.9a), (3.13), from the
    analytic Jacobian or, with ``secant_step``, the thesis's finite differences (3.12), of the
    projection model ``method`` (the chord model or ``"joseph"``)."""
    return grains.block_jacobian(geometry, q, subrays=subrays, secant_step=secant_step,
                                 method=method).gram_blocks()


def monte_carlo(grains: GrainSet, geometry, q_true, sigma: float, n_realisations: int = 100, seed: int = 0,
                workers: int | None = None, subrays: int = 1, fisher_secant_step=None, method: str = "jacobs",
                **correlate_options) -> dict:
    """Empirical covariance of the D-DPC error under Gaussian noise, beside its prediction.

    Projections of the grains at ``q_true`` (the projection model itself, so that the only
    error is the noise) get ``n_realisations`` independent noise draws of standard deviation
    ``sigma``; each is correlated from ``q_true`` with gray levels fixed and the analytic
    Jacobian -- started at the truth the solve stays within a fraction of a voxel, where the
    exact local derivative is the right one (measured on notebook 02's grain: variance ratios
    1.13 / 0.93 / 1.27 and 200 of 200 converged, against 1.17 / 0.91 / 1.68 and 106 of 200 with
    the adaptive secant) -- other options go to :func:`correlate`.  The prediction uses the analytic Jacobian, or with
    ``fisher_secant_step`` the thesis's finite differences of that step (3.12) -- the choice for
    views along the voxel grid (0 and 90 degrees), where the chord model is a staircase in
    sub-voxel motions and only a secant over the staircase sees its slope.  With
    ``method="joseph"`` (data, solves and prediction all in Joseph's interpolating model) there
    is no staircase and the analytic prediction holds at those views too.  A singular M_i
    (e.g. one projection, (3.14)) gives a NaN prediction for that grain.

    Returns a dict: ``dq`` (n_realisations, n_grains, d), ``covariance`` (n_grains, d, d) the
    empirical covariance, ``predicted`` sigma^2 M_i^-1 (3.10b), ``fisher`` M_i, and
    ``status`` per realisation.
    """
    q_true = grains._motion(q_true)
    if int(n_realisations) != n_realisations or n_realisations < 2:
        raise ValueError("n_realisations must be an integer >= 2")
    clean = grains.project(geometry, q_true, subrays=subrays, method=method)
    seeds = np.random.SeedSequence(seed).spawn(int(n_realisations))
    options = {"gray_affine": False, "subrays": subrays, "sigma": sigma, "jacobian": "analytic", "method": method,
               "symmetry_tolerance": None}          # model data: every rotation is measurable
    options.update(correlate_options)

    def one(ss):
        noisy = gaussian_noise(clean, sigma, np.random.default_rng(ss))
        res = correlate(grains, geometry, noisy, q0=q_true, **options)
        return res.q - q_true, res.status

    with ThreadPoolExecutor(max_workers=workers or 1) as pool:
        results = list(pool.map(one, seeds))
    dq = np.stack([r[0] for r in results])
    m = fisher(grains, geometry, q_true, subrays=subrays, secant_step=fisher_secant_step, method=method)
    predicted = np.full(m.shape, np.nan)
    for i, mi in enumerate(m):
        ev = np.linalg.eigvalsh(mi)
        if ev.max() > 0 and ev.min() > 1e-12 * ev.max():
            predicted[i] = sigma ** 2 * np.linalg.inv(mi)
    cov = np.stack([np.cov(dq[:, i, :], rowvar=False) for i in range(grains.n_grains)])
    return {"dq": dq, "covariance": cov, "predicted": predicted, "fisher": m, "status": [r[1] for r in results]}
