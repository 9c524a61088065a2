"""D-DPC correlation: grain motions from a few projections (thesis sec. 2.2, 2.5, 3.2).

Minimises F(q, a, b) = sum (P_hat(theta, p; q) - (a P(theta, p) + b))^2, eqs. (2.1) and (2.42),
over the motions q of all grains and, optionally, the affine gray-level pair (a, b) of
(2.45)-(2.46), with a Levenberg-Marquardt method:

* Unknowns are scaled so that every one is in length units: rotations enter as w * d with d
  the grain size (longest bounding-box side), Fig. 2.12.
* The Jacobian is the analytic one of :meth:`GrainSet.jacobian` (block-sparse, (2.34)) or the
  thesis's pixel-level finite differences.
* Each step solves (N + lambda diag N) delta = -A^T r with N = A^T A assembled sparse
  (grains couple only through overlapping footprints; a and b add two dense columns) and
  factorised by SuperLU.  Memory grows linearly with the number of grains.
* Damping follows Nielsen's update (gain ratio rho); stopping on the step (length units and
  degrees) or the relative decrease of F.

After convergence each grain gets a status and the predicted covariance sigma^2 M_i^-1
(3.10b) with M_i = J_i^T J_i its 6 x 6 (2D: 3 x 3) Fisher block (3.9a), (3.13).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from ..tomo.geometry import Geometry
from ..tomo.projector import check_projection_data, vector_geometry
from .grains import GrainSet

__all__ = ["correlate", "CorrelationResult", "STATUS"]

#: Per-grain outcomes.
STATUS = ("converged", "not converged", "not observable", "left its footprint")
# Stopping reasons that mean a stationary point was reached; F = 0 to round-off (exact data)
# ends with "no decrease possible" and is also converged.
_CONVERGED = ("step below tolerance", "relative decrease of F below tolerance", "cost at round-off level",
              "at the noise floor")


@dataclass
class CorrelationResult:
    """Outcome of :func:`correlate`.

    q : (n_grains, 6) or (n_grains, 3) motions (length unit of the voxel size; radians).
    a, b : gray-level affine parameters of (2.42) (1 and 0 when not fitted).
    status : per-grain strings from :data:`STATUS`.
    iterations : LM iterations; cost : F per accepted iterate (cost[0] at q0).
    covariance : (n_grains, d, d) predicted covariance sigma^2 M_i^-1 (3.10b); NaN blocks for
        grains that are not observable.
    sigma : the noise level used for the covariance (given, or estimated as
        sqrt(F / (n_pixels - n_unknowns))).
    """

    q: np.ndarray
    a: float
    b: float
    status: list
    iterations: int
    cost: list
    covariance: np.ndarray
    sigma: float
    fisher: np.ndarray = field(repr=False)
    message: str = ""
    seconds: float = 0.0

    @property
    def converged(self) -> bool:
        return all(s == "converged" for s in self.status)

    def save(self, path, overwrite: bool = False) -> None:
        """Write the result to HDF5 (refuses to replace an existing file unless overwrite)."""
        import os

        import h5py

        if os.path.exists(path) and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        with h5py.File(path, "w") as f:
            for name in ("q", "covariance", "fisher"):
                f.create_dataset(name, data=getattr(self, name))
            f.create_dataset("cost", data=np.asarray(self.cost))
            f.create_dataset("status", data=np.array(self.status, dtype=h5py.string_dtype()))
            for name in ("a", "b", "iterations", "sigma", "message", "seconds"):
                f.attrs[name] = getattr(self, name)

    @classmethod
    def load(cls, path) -> "CorrelationResult":
        import h5py

        with h5py.File(path, "r") as f:
            return cls(q=f["q"][()], a=float(f.attrs["a"]), b=float(f.attrs["b"]),
                       status=[s.decode() if isinstance(s, bytes) else str(s) for s in f["status"][()]],
                       iterations=int(f.attrs["iterations"]), cost=list(f["cost"][()]),
                       covariance=f["covariance"][()], sigma=float(f.attrs["sigma"]), fisher=f["fisher"][()],
                       message=str(f.attrs["message"]), seconds=float(f.attrs["seconds"]))


def _scales(grains: GrainSet) -> np.ndarray:
    """Column scale per unknown: 1 for translations, d (grain size) for rotations (Fig. 2.12),
    so that the LM variables are (u, w * d), all in length units."""
    nd = grains.n_dofs
    nt = grains.ndim
    s = np.ones((grains.n_grains, nd))
    s[:, nt:] = grains.size[:, None]
    return s.ravel()


def _fd_jacobian(grains: GrainSet, geometry, q, step: float, subrays: int = 1) -> sparse.csc_matrix:
    """Pixel-level central finite differences, one grain at a time (the thesis's choice)."""
    cols = []
    nd = grains.n_dofs
    for i in range(grains.n_grains):
        one = grains.select([i])
        for k in range(nd):
            h = step if k < grains.ndim else step / grains.size[i]
            qp = q[i:i + 1].copy()
            qm = q[i:i + 1].copy()
            qp[0, k] += h
            qm[0, k] -= h
            # with the integrated beam a grain's pixels also depend on the others: perturb it
            # inside the whole set
            if subrays == 1:
                dp = one.project(geometry, qp) - one.project(geometry, qm)
            else:
                qa, qb = q.copy(), q.copy()
                qa[i], qb[i] = qp[0], qm[0]
                dp = grains.project(geometry, qa, subrays=subrays) - grains.project(geometry, qb, subrays=subrays)
            cols.append(sparse.csc_matrix((dp / (2 * h)).reshape(-1, 1)))
    return sparse.hstack(cols, format="csc")


def _stall_or_floor(n_act, g, active, r, n_q: int, nd: int, sigma: float | None) -> str:
    """Heavily damped, tiny steps: stationary up to kinks, or stuck?

    With noisy data F is piecewise smooth down to the noise floor, and near its minimum the
    kinks of Fig. 2.13 keep the damping high.  When the noise level sigma is known, the
    undamped Gauss-Newton step is compared with the statistical uncertainty of each unknown,
    sigma sqrt(diag M_i^-1) from the per-grain blocks (3.13): if what is left to move is below
    10 % of it -- adding at most 1 % to the error variance -- the remaining error is noise, not
    the solver ("at the noise floor").  Without a known sigma a stall stays "not converged":
    sigma estimated from F would also excuse a secondary minimum.
    """
    if sigma is None:
        return "stalled: steps small only because of heavy damping"
    g_act = g[active]
    try:
        step = -splinalg.spsolve((n_act + sparse.diags(1e-12 * n_act.diagonal())).tocsc(), g_act)
    except RuntimeError:  # pragma: no cover - singular despite the active set
        return "stalled: steps small only because of heavy damping"
    full = np.zeros_like(g)
    full[active] = step
    sigma2 = float(sigma) ** 2
    n_dense = n_act.toarray() if n_act.shape[0] <= 6000 else None
    idx = np.flatnonzero(active)
    pos = {k: i for i, k in enumerate(idx)}
    for grain_start in range(0, n_q, nd):
        ks = [k for k in range(grain_start, grain_start + nd) if k in pos]
        if not ks:
            continue
        sel = [pos[k] for k in ks]
        block = n_dense[np.ix_(sel, sel)] if n_dense is not None else n_act[sel][:, sel].toarray()
        std = np.sqrt(sigma2 * np.clip(np.diag(np.linalg.inv(block)), 0, None))
        if np.any(np.abs(full[ks]) > 0.1 * std):
            return "stalled: steps small only because of heavy damping"
    return "at the noise floor"


def correlate(grains: GrainSet, geometry: Geometry, projections, q0=None, gray_affine: bool = True,
              jacobian: str = "analytic", max_iterations: int = 100, step_tolerance: float = 1e-9,
              rotation_tolerance_deg: float = 1e-7, cost_tolerance: float = 1e-15, sigma: float | None = None,
              fd_step: float = 1e-4, subrays: int = 1, progress: bool = False) -> CorrelationResult:
    """Measure the rigid motion of every grain from projections of the deformed state.

    Parameters
    ----------
    grains : the reference state (:meth:`GrainSet.from_labels`).
    geometry : geometry of the deformed-state projections.
    projections : measured projections P, shape ``geometry.projection_shape``.
    q0 : initial motions (default 0), shape (n_grains, 6) or (n_grains, 3).
    gray_affine : also fit a, b of (2.42) (a0 = 1, b0 = 0).
    jacobian : ``"analytic"`` or ``"finite-difference"`` (central, per grain, step ``fd_step``).
    step_tolerance : stop when every translation step is below this (length unit) and every
        rotation step below ``rotation_tolerance_deg`` degrees, or when F decreased by less
        than ``cost_tolerance`` relative.
    sigma : noise standard deviation for the covariance; estimated from the residual if None.
    subrays : the projection model's beam: 1 = lumped, n = n x n integrated sub-rays (3.42).
    progress : show a tqdm bar of the iterations.
    """
    t_start = time.perf_counter()
    if not isinstance(grains, GrainSet):
        raise TypeError(f"grains must be a GrainSet, got {type(grains).__name__}")
    vg = vector_geometry(geometry, grains.ndim)
    p_meas = check_projection_data("projections", projections, vg)
    if jacobian not in ("analytic", "finite-difference"):
        raise ValueError(f"jacobian must be 'analytic' or 'finite-difference', got {jacobian!r}")
    q = grains._motion(q0).copy()
    nd = grains.n_dofs
    nt = grains.ndim
    n_q = q.size
    y = p_meas.ravel().astype(np.float64)
    scale = _scales(grains)
    a, b = 1.0, 0.0

    def residual(qq, aa, bb):
        return grains.project(geometry, qq, subrays=subrays).ravel().astype(np.float64) - (aa * y + bb)

    def jac(qq):
        if jacobian == "analytic":
            return grains.jacobian(geometry, qq, subrays=subrays)
        return _fd_jacobian(grains, geometry, qq, fd_step, subrays)

    r = residual(q, a, b)
    cost = [float(r @ r)]
    lam, nu = None, 2.0
    message = "maximum number of iterations reached"
    last_step = np.full((grains.n_grains, nd), np.inf)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iterations, desc="D-DPC", unit="it")
    it = 0
    jq = None
    f_floor = 1e-24 * max(float(y @ y), 1e-300)   # F at round-off level of the data
    for it in range(1, max_iterations + 1):
        if cost[-1] <= f_floor:
            message = "cost at round-off level"
            break
        if jq is None:
            jq = jac(q)
        a_mat = jq @ sparse.diags(scale)
        if gray_affine:
            a_mat = sparse.hstack([a_mat, sparse.csc_matrix(np.stack([-y, -np.ones_like(y)], axis=1))], format="csc")
        n_mat = (a_mat.T @ a_mat).tocsc()
        g = a_mat.T @ r
        diag = n_mat.diagonal()
        # Unknowns whose Jacobian column vanishes (e.g. the translation along a single
        # parallel beam) are held fixed; their grains end "not observable".
        active = diag > 1e-14 * max(diag.max(), 1e-300)
        n_act = n_mat[active][:, active].tocsc()
        if not diag.max() > 0:
            message = "the projections do not depend on any unknown (nothing observable)"
            break
        if lam is None:
            lam = 1e-3  # relative to the curvature: the damping matrix is lambda diag(N) (Marquardt)
        while True:
            delta = np.zeros_like(g)
            lhs = (n_act + sparse.diags(lam * diag[active])).tocsc()
            delta[active] = splinalg.spsolve(lhs, -g[active])
            dq = (delta[:n_q] * scale).reshape(q.shape)
            q_new = q + dq
            a_new, b_new = (a + delta[n_q], b + delta[n_q + 1]) if gray_affine else (a, b)
            r_new = residual(q_new, a_new, b_new)
            f_new = float(r_new @ r_new)
            predicted = float(-g @ delta + lam * delta @ (diag * delta))
            rho = (cost[-1] - f_new) / predicted if predicted > 0 else -1.0
            if rho > 0:
                break
            lam *= nu
            nu = min(2.0 * nu, 1e6)
            if lam > 1e16:
                message = "no decrease of F possible (non-smooth point or singular)"
                break
        if rho <= 0:
            break
        decrease = cost[-1] - f_new
        q, a, b, r = q_new, a_new, b_new, r_new
        cost.append(f_new)
        last_step = np.abs(dq)
        lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        nu = 2.0
        jq = None
        if bar is not None:
            bar.update(1)
            bar.set_postfix(F=f"{f_new:.3e}")
        small_u = np.all(last_step[:, :nt] < step_tolerance)
        small_w = np.all(np.rad2deg(last_step[:, nt:]) < rotation_tolerance_deg)
        # Small steps only mean convergence when they are not forced by heavy damping: at a
        # kink of F (a ray through a voxel edge, Fig. 2.13) or a non-smooth local minimum the
        # Gauss-Newton model fails, lambda grows and the steps shrink without F being stationary.
        damped = lam > 1.0
        if small_u and small_w:
            message = _stall_or_floor(n_act, g, active, r, n_q, nd, sigma) if damped else "step below tolerance"
            break
        if decrease <= cost_tolerance * max(cost[-2], 1e-300):
            message = (_stall_or_floor(n_act, g, active, r, n_q, nd, sigma) if damped
                       else "relative decrease of F below tolerance")
            break
    if bar is not None:
        bar.close()

    # Fisher blocks M_i = J_i^T J_i (3.9a), block-diagonal approximation (3.13); the Jacobian
    # of the last iterate is reused when the loop ended before accepting a new one
    if jq is None:
        jq = jac(q)
    n_unknowns = n_q + (2 if gray_affine else 0)
    sig = float(sigma) if sigma is not None else float(np.sqrt(cost[-1] / max(y.size - n_unknowns, 1)))
    fisher = np.zeros((grains.n_grains, nd, nd))
    cov = np.full((grains.n_grains, nd, nd), np.nan)
    status = []
    fp = grains.footprints(geometry, q)
    in_view = np.any((fp[..., 1] > fp[..., 0]) & (fp[..., 3] > fp[..., 2]), axis=1)
    for i in range(grains.n_grains):
        block = jq[:, i * nd:(i + 1) * nd]
        m = (block.T @ block).toarray()
        fisher[i] = m
        s = scale[i * nd:(i + 1) * nd]
        ms = m * np.outer(s, s)
        ev = np.linalg.eigvalsh(ms) if np.all(np.isfinite(ms)) else np.array([0.0])
        if not in_view[i]:
            status.append("left its footprint")
        elif ev.max() <= 0 or ev.min() <= 1e-10 * ev.max():
            status.append("not observable")
        else:
            cov[i] = sig ** 2 * np.linalg.inv(m)
            status.append("converged" if message in _CONVERGED else "not converged")
    return CorrelationResult(q=q, a=a, b=b, status=status, iterations=it, cost=cost, covariance=cov, sigma=sig,
                             fisher=fisher, message=message, seconds=time.perf_counter() - t_start)
