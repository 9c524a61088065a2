"""The methods D-DPC was compared with in Table 2.5, on full reconstructions of both states.

* :func:`id_track` -- ID-Track-like (Andò et al. 2012): grains segmented in both states,
  paired by proximity and volume (an optimal assignment, ``scipy.optimize.linear_sum_assignment``),
  displacement = difference of the centres of mass.  Translations only.
* :func:`volume_registration` -- DV-DIC-like (Hall et al. 2010): every reference grain
  (its labelled gray levels) is registered rigidly into the deformed reconstruction.  A coarse
  integer-voxel search by FFT cross-correlation (``scipy.signal.fftconvolve``) gives the start,
  then a 6-dof Levenberg-Marquardt fit of the gray levels (``scipy.optimize.least_squares``)
  with cubic B-spline interpolation of the deformed volume (``scipy.ndimage.map_coordinates``).  The correlation residual (normalised sum of squared
  differences, 0 = perfect) is returned per grain, like the coefficient of Table 2.5.

``spam.DIC.ddic`` (the reference DV-DIC implementation) is GPL and has heavy dependencies;
when it is importable the benchmark runs it beside this registration
(``benchmarks/bench_experiment.py``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, optimize, signal

from ..tomo.volume import Volume
from .grains import rotation_tensors

__all__ = ["id_track", "IdTrackResult", "volume_registration", "RegistrationResult", "global_shift"]


def _centres_and_volumes(labels, volume: Volume, halo: int = 1):
    """Attenuation-weighted centres of mass of the labels grown by ``halo`` voxels into the
    background (the partial-volume rim the threshold cut off), and the labels' volumes."""
    from skimage.segmentation import expand_labels
    n = int(labels.max())
    grown = expand_labels(labels, distance=halo) if halo > 0 else labels
    idx = np.arange(1, n + 1)
    w = np.asarray(volume.data, dtype=np.float64)
    com = np.array(ndimage.center_of_mass(w, grown, idx)).reshape(n, -1)[:, ::-1]    # (x, y, z) voxel units
    centres = volume.origin + com * volume.voxel_size
    counts = ndimage.sum_labels(np.ones_like(w), labels, idx)
    return centres, counts * float(np.prod(volume.voxel_size))


@dataclass
class IdTrackResult:
    """``pairs[k] = (i, j)``: reference grain i (0-based) paired with deformed grain j;
    ``u`` (n_ref, 3) the displacement of each reference grain (NaN if unpaired); ``cost`` of each
    pair; the centres and volumes used."""

    pairs: np.ndarray
    u: np.ndarray
    cost: np.ndarray
    centres_ref: np.ndarray
    centres_def: np.ndarray
    volumes_ref: np.ndarray
    volumes_def: np.ndarray


def id_track(labels_ref, volume_ref: Volume, labels_def, volume_def: Volume, search_radius: float,
             volume_weight: float = 1.0, guess=None, halo: int = 1) -> IdTrackResult:
    """Pair the grains of two segmented states and return their displacements.

    The cost of pairing grain i with grain j is ``|x_j - x_i - guess| / search_radius +
    volume_weight |V_j - V_i| / V_i``; pairs farther than ``search_radius`` are forbidden.
    ``guess`` is an expected overall displacement (default 0; ID-Track's search window).
    Centres of mass are weighted by the gray levels over each label grown by ``halo`` voxels.
    """
    for name, lab, vol in (("reference", labels_ref, volume_ref), ("deformed", labels_def, volume_def)):
        if np.asarray(lab).shape != vol.shape:
            raise ValueError(f"{name} labels and volume differ in shape")
        if int(np.asarray(lab).max()) < 1:
            raise ValueError(f"the {name} segmentation has no grain")
    if not search_radius > 0:
        raise ValueError("search_radius must be positive")
    c0, v0 = _centres_and_volumes(np.asarray(labels_ref), volume_ref, halo)
    c1, v1 = _centres_and_volumes(np.asarray(labels_def), volume_def, halo)
    g = np.zeros(3) if guess is None else np.asarray(guess, dtype=np.float64)
    dist = np.linalg.norm(c1[None, :, :] - c0[:, None, :] - g, axis=2)
    cost = dist / search_radius + volume_weight * np.abs(v1[None, :] - v0[:, None]) / v0[:, None]
    big = 1e6
    cost = np.where(dist <= search_radius, cost, big)
    rows, cols = optimize.linear_sum_assignment(cost)
    keep = cost[rows, cols] < big
    rows, cols = rows[keep], cols[keep]
    u = np.full_like(c0, np.nan)
    u[rows] = c1[cols] - c0[rows]
    return IdTrackResult(np.stack([rows, cols], axis=1), u, cost[rows, cols], c0, c1, v0, v1)


@dataclass
class RegistrationResult:
    """Per reference grain (label i + 1): ``q`` (n, 6) = (u, w) about ``centres[i]`` (length
    unit, radians), ``residual`` = sum (f_def(x') - f_ref)^2 / sum f_ref^2 on the grain's domain
    (0 = perfect), ``success`` flags, and the coarse integer-voxel start."""

    q: np.ndarray
    residual: np.ndarray
    success: np.ndarray
    start: np.ndarray
    centres: np.ndarray


def _coarse_shift(template: np.ndarray, mask: np.ndarray, image: np.ndarray, corner: np.ndarray, reach: int):
    """Integer shift (z, y, x) of ``template`` placed at ``corner`` of ``image`` that maximises
    the zero-mean normalised cross-correlation over ``mask`` within +-reach voxels.  The mask
    includes a rim of background, so that a uniform grain cannot match anywhere inside a larger
    bright region."""
    lo = np.maximum(corner - reach, 0)
    hi = np.minimum(corner + np.array(template.shape) + reach, image.shape)
    window = image[tuple(slice(a, b) for a, b in zip(lo, hi))].astype(np.float64)
    m = mask.astype(np.float64)
    n = m.sum()
    t = np.where(mask, template - template[mask].mean(), 0.0)
    flip = (slice(None, None, -1),) * 3
    num = signal.fftconvolve(window, t[flip], mode="valid")
    s1 = signal.fftconvolve(window, m[flip], mode="valid")
    s2 = signal.fftconvolve(window ** 2, m[flip], mode="valid")
    var = np.maximum(s2 - s1 ** 2 / n, 1e-300)
    score = num / np.sqrt(var)
    best = np.array(np.unravel_index(np.argmax(score), score.shape))
    return lo + best - corner


def global_shift(reference: Volume, deformed: Volume) -> np.ndarray:
    """Whole-volume translation (x, y, z, length unit) of ``deformed`` with respect to
    ``reference`` by phase correlation (``skimage.registration.phase_cross_correlation``,
    1/10 voxel upsampling)."""
    from skimage.registration import phase_cross_correlation
    if reference.shape != deformed.shape:
        raise ValueError("the two volumes must share one grid for a global shift")
    shift, _, _ = phase_cross_correlation(np.asarray(deformed.data, dtype=np.float64),
                                          np.asarray(reference.data, dtype=np.float64), upsample_factor=10)
    return np.asarray(shift)[::-1] * np.asarray(reference.voxel_size)


def volume_registration(reference: Volume, labels, deformed: Volume, search_voxels: int = 20, guess=None,
                        margin: int = 2, max_evaluations: int = 200) -> RegistrationResult:
    """Rigid registration of every labelled grain of the ``reference`` reconstruction into the
    ``deformed`` one (same voxel size).

    Each grain's domain is its label dilated by ``margin`` voxels, other grains masked out (as
    DV-DIC implementations do); its centre of rotation the gray-weighted centre of mass of the
    label grown by one voxel (as :func:`id_track`).  ``guess`` (length unit) centres the coarse
    search, which spans +-``search_voxels``; ``guess="global"`` takes the whole-volume shift of
    :func:`global_shift` (the usual first step of DV-DIC: a large common motion, then local
    searches that cannot confuse neighbouring look-alike grains).
    """
    h = np.asarray(deformed.voxel_size, dtype=np.float64)
    if not np.allclose(reference.voxel_size, h, rtol=1e-9):
        raise ValueError("the deformed reconstruction must have the reference voxel size")
    lab = np.asarray(labels)
    if lab.shape != reference.shape:
        raise ValueError("labels and reference volume differ in shape")
    n = int(lab.max())
    if n < 1:
        raise ValueError("the reference segmentation has no grain")
    ref = np.asarray(reference.data, dtype=np.float64)
    # cubic B-spline interpolation (coefficients computed once): a smooth cost, so that the
    # Levenberg-Marquardt steps are not stalled by the kinks of trilinear interpolation
    coef = ndimage.spline_filter(np.asarray(deformed.data, dtype=np.float64), order=3, mode="constant")
    img = np.asarray(deformed.data, dtype=np.float64)
    centres, _ = _centres_and_volumes(lab, reference)
    q = np.zeros((n, 6))
    res = np.full(n, np.nan)
    ok = np.zeros(n, dtype=bool)
    start = np.zeros((n, 3))
    if isinstance(guess, str):
        if guess != "global":
            raise ValueError(f"guess must be None, 'global' or a displacement, got {guess!r}")
        g = global_shift(reference, deformed)
    else:
        g = np.zeros(3) if guess is None else np.asarray(guess, dtype=np.float64)
    boxes = ndimage.find_objects(lab)
    ball = ndimage.generate_binary_structure(3, 1)
    for i in range(n):
        sl = tuple(slice(max(b.start - margin, 0), min(b.stop + margin, size)) for b, size in zip(boxes[i], lab.shape))
        sub_lab = lab[sl]
        mask = ndimage.binary_dilation(sub_lab == i + 1, ball, iterations=int(margin)) & np.isin(sub_lab, (0, i + 1))
        f = ref[sl]
        box_origin = reference.origin + np.array([s.start for s in sl])[::-1] * h
        corner = np.rint((box_origin + g - deformed.origin) / h).astype(int)[::-1]
        shift = _coarse_shift(f, mask, img, corner, int(search_voxels))
        u0 = deformed.origin + (corner + shift)[::-1] * h - box_origin
        start[i] = u0
        zz, yy, xx = np.nonzero(mask)
        pts = box_origin + np.stack([xx, yy, zz], axis=1) * h
        vals = f[mask]
        x0 = centres[i]
        rel = pts - x0
        norm = float(vals @ vals)
        size = float(np.max((np.array([b.stop - b.start for b in boxes[i]]) * h[::-1])))

        def residual(p):
            rot = rotation_tensors(p[3:][None, :])[0]
            x = rel @ rot.T + x0 + p[:3]
            idx = ((x - deformed.origin) / h)[:, ::-1].T                       # (z, y, x) fractional indices
            return (ndimage.map_coordinates(coef, idx, order=3, mode="constant", cval=0.0, prefilter=False)
                    - vals) / np.sqrt(norm)

        sol = optimize.least_squares(residual, np.r_[u0, 0.0, 0.0, 0.0], method="lm",
                                     x_scale=np.r_[h, np.full(3, h.max() / size)], max_nfev=int(max_evaluations))
        q[i] = sol.x
        res[i] = float(2.0 * sol.cost)
        ok[i] = bool(sol.success)
    return RegistrationResult(q, res, ok, start, centres)
