"""Reconstruction of the reference state: SART / OS-SART (thesis sec. 2.8, (2.38)-(2.41)).

The system matrix A of (2.38) is exactly the D-DPC forward model at q = 0: :func:`project`
and its exact adjoint :func:`backproject` (same ray walk), applied matrix-free.  One SART
sweep over an ordered subset S of the angles is (Andersen & Kak 1984)

    x <- x + lambda * V_S^-1 A_S^T W_S^-1 (b_S - A_S x),   W = A 1 (ray lengths),
                                                           V_S = A_S^T 1 (voxel hit lengths),

and with ``subsets = 1`` it is the plain SART of the thesis.  Pixels whose ray misses the grid
(W = 0) and voxels no ray of the subset crosses (V_S = 0) are left out of the update.  The
iterate is clipped at 0 (attenuation is non-negative) unless ``nonnegative=False``.

Stopping: the relative residual epsilon = ||A x - b|| / ||b|| (2.39) after every full pass;
the run stops when epsilon <= ``target`` (the discrepancy principle: target = tau x the
relative noise level, :func:`discrepancy_target`), when the target is out of reach within the
cap (epsilon levels off above it: data that no voxel image explains, see :func:`sart`), when epsilon improves
by less than ``stall`` relative in one pass, or after ``iterations`` passes; ``stopped`` and
``message`` say which.  :func:`snr` and
:func:`noise_sigma` estimate the noise from two scans of the same state, (2.40)-(2.41).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import h5py
import numpy as np

from .._validation import float_array
from .geometry import Geometry
from .projector import backproject, check_projection_data, check_subrays, project, vector_geometry
from .volume import Volume

__all__ = ["sart", "SartResult", "SART_STOPS", "snr", "noise_from_differences", "noise_sigma", "relative_noise", "discrepancy_target", "air_offset"]


@dataclass
class SartResult:
    """Outcome of :func:`sart`: the reconstructed ``volume``, ``epsilon`` (2.39) after each pass
    (``epsilon[0]`` for the initial iterate), the number of passes ``iterations``, why it
    ``stopped`` (one of :data:`SART_STOPS`), a ``message`` saying so in words, and the wall
    ``seconds``."""

    volume: Volume
    epsilon: list = field(default_factory=list)
    iterations: int = 0
    stopped: str = ""
    seconds: float = 0.0
    message: str = ""


#: Why :func:`sart` stopped: the discrepancy target reached, the target out of reach (epsilon
#: levels off above it), a pass that improved epsilon by less than ``stall``, the pass cap.
SART_STOPS = ("target", "unreachable", "stalled", "iterations")


def _predicted_at_cap(eps: list, cap: int, fit: int = 4) -> float | None:
    """epsilon predicted at pass ``cap`` from the decay of the last ``fit`` decrements
    d_k = eps_(k-1) - eps_k, or None when they do not all decrease epsilon.

    SART's residual does not fall geometrically: as the coarse components of the image are
    fitted, the fine ones take over and the per-pass ratio creeps towards 1.  A power law
    d_k = C k^-p, fitted to ln d_k against ln k by least squares, follows that tail (measured
    on an analytic sphere SART cannot fit exactly: from pass 5 on it predicts epsilon at pass 80
    to 3 % of the gap, where a geometric tail is short by a factor of 2)."""
    k = len(eps) - 1                              # passes done
    if k < fit + 1 or cap <= k:
        return None
    d = -np.diff(np.asarray(eps[-fit - 1:], dtype=np.float64))
    if not np.all(d > 0):
        return None
    passes = np.arange(k - fit + 1, k + 1, dtype=np.float64)
    slope, intercept = np.polyfit(np.log(passes), np.log(d), 1)
    future = np.arange(k + 1, cap + 1, dtype=np.float64)
    return float(eps[-1] - np.sum(np.exp(intercept + slope * np.log(future))))


def _out_of_reach(eps: list, target: float, cap: int, passes: int = 3) -> float | None:
    """epsilon predicted at pass ``cap`` when, in each of the last ``passes`` passes, the decay
    so far (:func:`_predicted_at_cap`) would gain less than 80 % of the gap to the target by the
    cap, else None: the target is not reached within the cap."""
    if len(eps) < passes + 6:
        return None
    predicted = None
    for k in range(len(eps) - passes + 1, len(eps) + 1):
        predicted = _predicted_at_cap(eps[:k], cap)
        if predicted is None or not eps[k - 1] - predicted < 0.8 * (eps[k - 1] - target):
            return None
    return predicted


def _pair(b1, b2, affine: bool = False):
    a = float_array("b1", b1).astype(np.float64)
    b = float_array("b2", b2).astype(np.float64)
    if a.shape != b.shape:
        raise ValueError(f"the two scans have different shapes: {a.shape} and {b.shape}")
    if not np.any(a != b):
        raise ValueError("the two scans are identical: no noise can be estimated from them")
    if affine:
        # a drift of the source between the scans is an affine change of the gray levels (2.42),
        # not noise: fit b2 ~ alpha b1 + beta by least squares and compare b2 with the fit
        m = np.stack([a.ravel(), np.ones(a.size)], axis=1)
        coef, *_ = np.linalg.lstsq(m, b.ravel(), rcond=None)
        a = (m @ coef).reshape(a.shape)
    return a, b


def snr(b1, b2, affine: bool = False) -> float:
    """Signal-to-noise ratio from two scans of the same state, eq. (2.40):
    ``1/2 ||b1 + b2|| / ||b2 - b1||``.  With ``affine`` the first scan is first mapped onto the
    second by the least-squares gray-level change alpha b1 + beta, so that a source drift
    between the scans does not count as noise."""
    a, b = _pair(b1, b2, affine)
    return float(0.5 * np.linalg.norm(a + b) / np.linalg.norm(b - a))


def noise_sigma(b1, b2, affine: bool = False) -> float:
    """Per-pixel standard deviation of the noise from two scans of the same state.

    Eq. (2.41) writes sigma = 1/2 ||b1 + b2|| / SNR = ||b2 - b1||, a norm over all pixels; the
    per-pixel standard deviation of one scan's noise is that norm over sqrt(2 n_pixels) (the
    difference of two independent scans has twice the variance).  ``affine`` as in :func:`snr`."""
    a, b = _pair(b1, b2, affine)
    return float(np.linalg.norm(b - a) / np.sqrt(2.0 * a.size))


def noise_from_differences(projections) -> float:
    """Per-pixel noise standard deviation of one scan, from its second differences along the
    detector rows: for white noise of deviation s, x_(j-1) - 2 x_j + x_(j+1) has deviation
    sqrt(6) s, while a signal that is locally linear contributes nothing, so the robust spread
    1.4826 median |second difference| / sqrt(6) estimates s (grain edges, a minority of the
    pixels, move the median little).  For a single scan, where (2.40)-(2.41) would need two;
    photon noise varies with the signal and this is its typical (median) value."""
    p = float_array("projections", projections).astype(np.float64)
    if p.ndim not in (2, 3) or p.shape[-1] < 3:
        raise ValueError(f"projections must be (angles, [rows,] cols) with at least 3 columns, got shape {p.shape}")
    d2 = p[..., :-2] - 2.0 * p[..., 1:-1] + p[..., 2:]
    return float(1.4826 * np.median(np.abs(d2)) / np.sqrt(6.0))


def relative_noise(b1, b2, affine: bool = False) -> float:
    """Relative noise level ||n|| / ||b|| of one scan, = 1 / (sqrt 2 SNR)."""
    return 1.0 / (np.sqrt(2.0) * snr(b1, b2, affine))


def discrepancy_target(b1, b2, tau: float = 1.05, affine: bool = False) -> float:
    """Morozov's discrepancy principle: stop SART when epsilon (2.39) reaches tau times the
    relative noise level of the data (tau slightly above 1)."""
    if not tau >= 1.0:
        raise ValueError("tau must be >= 1 (stopping below the noise level fits the noise)")
    return tau * relative_noise(b1, b2, affine)


def air_offset(projections, columns: int = 8) -> np.ndarray:
    """Each projection's offset b_k, from the air beside the sample: the median of its
    ``columns`` outermost detector columns on each side.

    A scan whose source ran at c times the intensity of its flat field has b = -log c in every
    pixel (the b of (2.42)).  D-DPC fits b itself; SART cannot (the volume is non-negative and
    the offset lies outside the range of A), so subtract it first:
    ``p - air_offset(p)[:, None, None]``.  The columns must see only air in every view.
    """
    p = float_array("projections", projections)
    if p.ndim not in (2, 3):
        raise ValueError(f"projections must be (angles, cols) or (angles, rows, cols), got shape {p.shape}")
    cols = p.shape[-1]
    if int(columns) != columns or columns < 1 or 2 * int(columns) >= cols:
        raise ValueError(f"columns must be a positive integer with 2 x columns < {cols} detector columns, "
                         f"got {columns!r}")
    c = int(columns)
    edge = np.concatenate([p[..., :c], p[..., -c:]], axis=-1)
    return np.median(edge.reshape(p.shape[0], -1), axis=1)


def _subsets(n_angles: int, subsets: int) -> list[np.ndarray]:
    """Interleaved ordered subsets (angles k, k + S, k + 2S, ...), spreading each subset over
    the whole arc, visited in bit-reversed-like order 0, S/2, S/4, 3S/4, ... for fast decay."""
    order = []
    def visit(lo, hi):
        if hi - lo < 1:
            return
        mid = (lo + hi) // 2
        order.append(mid)
        visit(lo, mid)
        visit(mid + 1, hi)
    visit(0, subsets)
    order = [0] + [k for k in order if k != 0]
    return [np.arange(k, n_angles, subsets) for k in order]


def _save_checkpoint(path, x, epsilon, iteration, fingerprint):
    tmp = f"{path}.tmp"
    with h5py.File(tmp, "w") as f:
        f.create_dataset("iterate", data=x)
        f.create_dataset("epsilon", data=np.asarray(epsilon, dtype=np.float64))
        f.attrs["iteration"] = int(iteration)
        f.attrs["fingerprint"] = fingerprint
    os.replace(tmp, path)


def _load_checkpoint(path, shape, fingerprint):
    with h5py.File(path, "r") as f:
        if f.attrs.get("fingerprint", "") != fingerprint or f["iterate"].shape != tuple(shape):
            raise ValueError(f"checkpoint {path} belongs to another reconstruction (other data, geometry or "
                             "settings); delete it or give another checkpoint path")
        return f["iterate"][...], list(f["epsilon"][...]), int(f.attrs["iteration"])


def sart(projections, geometry: Geometry, volume_like: Volume, iterations: int = 50, subsets: int = 1,
         relaxation: float = 1.0, nonnegative: bool = True, target: float | None = None, stall: float = 1e-3,
         x0: Volume | None = None, method: str = "joseph", checkpoint=None, checkpoint_every: int = 5,
         progress: bool = False, subrays: int = 2) -> SartResult:
    """Reconstruct a volume from projections with SART (``subsets = 1``) or OS-SART.

    Parameters
    ----------
    projections : b of (2.38), shape ``geometry.projection_shape``.
    geometry : the scan's geometry (a full scan, e.g. 352 angles over 360 degrees).
    volume_like : the grid (shape, voxel size, origin, dtype) of the reconstruction.
    iterations : most passes over all the data.
    subsets : number of ordered subsets of angles (1 = SART; more converges faster per pass).
    relaxation : lambda in (0, 2).
    nonnegative : clip the iterate at 0 after each update.
    target : stop when epsilon (2.39) <= target (see :func:`discrepancy_target`).  A target
        that the data put out of reach -- projections that no voxel image of this model
        explains (a user's scan: scatter, beam hardening, a sample that moved, a detector
        response) level off above the noise -- is detected from the decay of epsilon: the run
        stops ``"unreachable"`` as soon as the decay (a power-law tail fitted to the last passes)
        shows that the target will not be reached within ``iterations`` passes, and says so,
        instead of running on to ``stall`` or the cap.
    stall : stop when a pass improves epsilon by less than this fraction.
    x0 : initial iterate (default 0).
    method : the projection model, ``"joseph"`` by default (the model D-DPC's
        :func:`~grainlab.ddpc.correlate` uses by default: one system matrix, (2.38)); the chord
        models ``"jacobs"`` / ``"siddon"`` by name.
    checkpoint : HDF5 path; the iterate is saved there every ``checkpoint_every`` passes and at
        the end, and a run with the same inputs resumes from it.
    progress : show a tqdm bar.
    subrays : n > 1 (default 2, as D-DPC's default) makes each pixel the mean of n x n sub-ray line integrals
        (``project(..., beam="mean")``, adjoint ``backproject(..., subrays=n)``): the linear
        form of the integrated beam (3.27) that D-DPC uses with ``subrays=n``, so that the
        system matrix stays the D-DPC model at q = 0 (2.38) up to second order in the spread
        of the sub-ray paths.  Costs n x n times the lumped beam.
    """
    t0 = time.perf_counter()
    if not isinstance(volume_like, Volume):
        raise TypeError(f"volume_like must be a grainlab.tomo.Volume, got {type(volume_like).__name__}")
    vg = vector_geometry(geometry, volume_like.ndim)
    b = check_projection_data("projections", projections, vg).astype(volume_like.dtype)
    if int(iterations) < 1 or int(subsets) < 1 or int(subsets) > vg.n_angles:
        raise ValueError(f"need iterations >= 1 and 1 <= subsets <= n_angles ({vg.n_angles})")
    if not 0.0 < relaxation < 2.0:
        raise ValueError(f"relaxation must lie in (0, 2), got {relaxation!r}")
    if target is not None and not (np.isfinite(target) and target > 0):
        raise ValueError(f"target must be a positive relative residual, got {target!r}")
    norm_b = float(np.linalg.norm(b.astype(np.float64)))
    if not norm_b > 0:
        raise ValueError("the projections are all zero: nothing to reconstruct")
    subrays = check_subrays(subrays)
    dtype = volume_like.dtype
    grid = Volume(np.zeros(volume_like.shape, dtype=dtype), volume_like.voxel_size, volume_like.origin)
    if x0 is not None:
        if not isinstance(x0, Volume) or x0.shape != grid.shape:
            raise ValueError("x0 must be a Volume on the grid of volume_like")
        x = np.array(x0.data, dtype=dtype)
    else:
        x = np.zeros(grid.shape, dtype=dtype)

    parts = _subsets(vg.n_angles, int(subsets))
    geoms = [vg.select(idx) for idx in parts]
    def forward(xx, g):
        """A x on the angles of g: the linear (beam="mean") form of the pixel model."""
        return project(Volume(xx, grid.voxel_size, grid.origin), g, method, subrays, beam="mean")

    def adjoint(y, g):
        return backproject(y, g, grid, method, subrays).data

    w_inv, v_inv = [], []
    for g in geoms:
        w = forward(np.ones(grid.shape, dtype=dtype), g)
        w_inv.append(np.where(w > 0, 1.0 / np.where(w > 0, w, 1), 0).astype(dtype))
        v = adjoint(np.ones(g.projection_shape, dtype=dtype), g)
        v_inv.append(np.where(v > 0, 1.0 / np.where(v > 0, v, 1), 0).astype(dtype))

    def reprojection(xx):
        """A x over all angles and epsilon (2.39).  The next pass's first subset takes its rows
        of A x from here: each pixel is computed alone, so they equal that subset's projection."""
        ax = forward(xx, vg)
        return ax, float(np.linalg.norm(ax.astype(np.float64) - b) / norm_b)

    fingerprint = f"{vg.projection_shape}|{grid.shape}|{subsets}|{relaxation}|{nonnegative}|{method}|{subrays}|" \
                  f"{float(np.sum(b, dtype=np.float64)):.12e}|{float(np.sum(vg.det_center)):.12e}"
    start = 0
    if checkpoint is not None and os.path.exists(checkpoint):
        x, eps, start = _load_checkpoint(checkpoint, grid.shape, fingerprint)
        x = x.astype(dtype)
        ax, _ = reprojection(x)
    else:
        ax, e0 = reprojection(x)
        eps = [e0]
    stopped = "iterations"
    at_cap = None                   # epsilon predicted at the cap when the target is out of reach
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=int(iterations), initial=start, desc="SART", unit="pass")
    it = start
    if target is not None and eps[-1] <= target:
        stopped = "target"
    else:
        while it < int(iterations):
            for k, (g, idx, wi, vi) in enumerate(zip(geoms, parts, w_inv, v_inv)):
                ax_sub = ax[idx] if k == 0 else forward(x, g)
                r = b[idx] - ax_sub
                x += (relaxation * vi) * adjoint(r * wi, g)
                if nonnegative:
                    np.maximum(x, 0, out=x)
            it += 1
            ax, e = reprojection(x)
            eps.append(e)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(epsilon=f"{eps[-1]:.4f}")
            if checkpoint is not None and (it % max(1, int(checkpoint_every)) == 0):
                _save_checkpoint(checkpoint, x, eps, it, fingerprint)
            if target is not None and eps[-1] <= target:
                stopped = "target"
                break
            at_cap = None if target is None else _out_of_reach(eps, target, int(iterations))
            if at_cap is not None:
                stopped = "unreachable"
                break
            if eps[-2] - eps[-1] < stall * eps[-2]:
                stopped = "stalled"
                break
    if bar is not None:
        bar.close()
    if checkpoint is not None:
        _save_checkpoint(checkpoint, x, eps, it, fingerprint)
    return SartResult(Volume(x, grid.voxel_size, grid.origin), eps, it, stopped, time.perf_counter() - t0,
                      _stop_message(stopped, eps, target, stall, it, int(iterations), at_cap))


def _stop_message(stopped: str, eps: list, target, stall: float, passes: int, cap: int, at_cap) -> str:
    e = f"epsilon {100 * eps[-1]:.3g} %"
    goal = "" if target is None else f" (target {100 * target:.3g} %)"
    if stopped == "target":
        return f"reached the discrepancy target: {e}{goal} after {passes} passes"
    if stopped == "unreachable":
        return (f"the target is out of reach: {e} after {passes} passes, and its decay predicts "
                f"{100 * at_cap:.3g} % at the cap of {cap} passes{goal}; the data hold what no voxel image of this "
                "model explains (scatter, beam hardening, detector response, motion, a gray-level offset: subtract "
                "air_offset first) -- stopped instead of running on")
    if stopped == "stalled":
        return (f"stalled: a pass improved epsilon by less than {stall:g} relative; {e}{goal} after "
                f"{passes} passes")
    return f"reached the cap of {passes} passes: {e}{goal}"
