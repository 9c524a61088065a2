"""D-DPC correlation: grain motions from a few projections (thesis sec. 2.2, 2.5, 3.2).

Minimises F(q, a, b) = sum (P_hat(theta, p; q) - (a P(theta, p) + b))^2, eqs. (2.1) and (2.42),
over the motions q of all grains and, optionally, the affine gray-level pair (a, b) of
(2.45)-(2.46), with a Levenberg-Marquardt method:

* Unknowns are scaled so that every one is in length units: rotations enter as w * d with d
  the grain size (longest bounding-box side), Fig. 2.12.
* The Jacobian (block-sparse, (2.34), kept per grain on its footprint: :class:`BlockJacobian`)
  is by default an adaptive pixel-level secant -- central differences whose step follows the
  solver, then the analytic derivative near the solution -- or the analytic one, or the
  thesis's fixed-step finite differences; all in C++ (``tomo/grain_jacobian.hpp``).
* Each step solves (N + Lambda diag N) delta = -A^T r, N = A^T A, by matrix-free
  block-preconditioned CG (or SuperLU on the assembled N), see :mod:`.normal_equations`.
  Memory grows linearly with the number of grains.
* Damping follows Nielsen's update (gain ratio rho), one lambda per grain: a failed step is
  rescued by holding back the grains whose footprint got worse than their linear model
  promised.  Stopping on the step (length units and degrees), the relative decrease of F, the
  round-off level of F, or -- with a known sigma -- the noise floor.

After convergence each grain gets a status and the predicted covariance sigma^2 M_i^-1
(3.10b) with M_i = J_i^T J_i its 6 x 6 (2D: 3 x 3) Fisher block (3.9a), (3.13).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from ..tomo.geometry import Geometry
from ..tomo.projector import check_method, check_projection_data, vector_geometry
from .grains import GrainSet
from .normal_equations import LINEAR_SOLVERS, NormalEquations

__all__ = ["COVARIANCES", "JACOBIANS", "STATUS", "CorrelationResult", "correlate"]

# Largest damping: a step then moves no unknown by more than ~1e-8 of its Gauss-Newton size.
_LAMBDA_MAX = 1e16
#: Jacobian options of :func:`correlate`.
JACOBIANS = ("secant", "analytic", "finite-difference")
#: Per-grain outcomes.  "translation only": the grain's reference is (near-)rotationally
#: symmetric (every visibility of :meth:`GrainSet.rotation_axes` below ``symmetry_tolerance``,
#: e.g. a bead of a homogeneous sphere), so only its translation was solved for, with its
#: covariance.
STATUS = ("converged", "translation only", "not converged", "not observable", "left its footprint")
# Stopping reasons that mean a stationary point was reached; F = 0 to round-off (exact data)
# ends with "no decrease possible" and is also converged.
_CONVERGED = ("step below tolerance", "relative decrease of F below tolerance", "cost at round-off level",
              "at the noise floor", "stationary at the model's kinks")


@dataclass
class CorrelationResult:
    """Outcome of :func:`correlate`.

    q : (n_grains, 6) or (n_grains, 3) motions (length unit of the voxel size; radians).
    a, b : gray-level affine parameters of (2.42) (1 and 0 when not fitted).
    status : per-grain strings from :data:`STATUS`.
    iterations : LM iterations; cost : F per accepted iterate (cost[0] at q0); damping: the
        Marquardt lambda with which each accepted step was taken.
    timing : seconds spent in the projections, Jacobians and linear solves.
    covariance : (n_grains, d, d) predicted covariance of each grain's motion, sigma^2 M_i^-1
        (3.10b) with the block-diagonal M_i of (3.13), or the exact diagonal blocks of
        sigma^2 (A^T A)^-1 (``covariance="exact"``); NaN blocks for grains that are not observable,
        NaN rotation rows for translation-only grains.
    unseen_axes : per grain, the unit rotation axes (k, 3) about which it is (nearly) symmetric
        and was not turned (k = 1 for a spheroid's symmetry axis; empty for a generic grain
        and for a translation-only one, whose every axis is unseen): its rotation and the
        rotation block of its covariance are those of the other axes only.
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
    timing: dict = field(default_factory=dict)
    damping: list = field(default_factory=list)
    unseen_axes: list = field(default_factory=list)

    @property
    def converged(self) -> bool:
        """Every grain converged (translation-only grains count: their solve converged)."""
        return all(s in ("converged", "translation only") for s in self.status)

    def save(self, path, overwrite: bool = False, grains=None, geometry=None, projections=None) -> None:
        """Write the result to HDF5 (refuses to replace an existing file unless overwrite).

        With ``grains``, ``geometry`` and ``projections`` the inputs are stored too (group
        ``/inputs``), so that the correlation can be re-run or checked from the file alone
        (:meth:`load_inputs`)."""
        import h5py

        from ..io.hdf5 import _check_target, geometry_to_group, grains_to_group

        given = [x is not None for x in (grains, geometry, projections)]
        if any(given) and not all(given):
            raise ValueError("store all three inputs (grains, geometry, projections) or none")
        _check_target(path, overwrite)
        with h5py.File(path, "w") as f:
            for name in ("q", "covariance", "fisher"):
                f.create_dataset(name, data=getattr(self, name))
            f.create_dataset("cost", data=np.asarray(self.cost))
            f.create_dataset("damping", data=np.asarray(self.damping, dtype=np.float64))
            f.create_dataset("status", data=np.array(self.status, dtype=h5py.string_dtype()))
            f.create_dataset("unseen_axes", data=_pad_axes(self.unseen_axes, self.q.shape))
            for name in ("a", "b", "iterations", "sigma", "message", "seconds"):
                f.attrs[name] = getattr(self, name)
            f.attrs["timing"] = json.dumps(self.timing)
            if all(given):
                g = f.create_group("inputs")
                grains_to_group(g.create_group("grains"), grains)
                geometry_to_group(g.create_group("geometry"), geometry)
                g.create_dataset("projections", data=np.asarray(projections))

    @classmethod
    def load(cls, path) -> CorrelationResult:
        import h5py

        with h5py.File(path, "r") as f:
            return cls(q=f["q"][()], a=float(f.attrs["a"]), b=float(f.attrs["b"]),
                       status=[s.decode() if isinstance(s, bytes) else str(s) for s in f["status"][()]],
                       iterations=int(f.attrs["iterations"]), cost=list(f["cost"][()]),
                       covariance=f["covariance"][()], sigma=float(f.attrs["sigma"]), fisher=f["fisher"][()],
                       message=str(f.attrs["message"]), seconds=float(f.attrs["seconds"]),
                       timing=json.loads(f.attrs.get("timing", "{}")),
                       damping=list(f["damping"][()]) if "damping" in f else [],
                       unseen_axes=_unpad_axes(f["unseen_axes"][()]) if "unseen_axes" in f else [])

    @staticmethod
    def load_inputs(path) -> dict:
        """The inputs stored by :meth:`save`: ``{"grains", "geometry", "projections"}``."""
        import h5py

        from ..io.hdf5 import geometry_from_group, grains_from_group

        with h5py.File(path, "r") as f:
            if "inputs" not in f:
                raise KeyError(f"{path} holds no inputs (saved without grains, geometry, projections)")
            g = f["inputs"]
            return {"grains": grains_from_group(g["grains"]), "geometry": geometry_from_group(g["geometry"]),
                    "projections": g["projections"][()]}


def _pad_axes(axes: list, q_shape) -> np.ndarray:
    """unseen_axes as one array (n_grains, r, r), rows beyond each grain's count NaN."""
    n, nd = q_shape
    nr = 3 if nd == 6 else 1
    out = np.full((n, nr, nr), np.nan)
    for i, a in enumerate(axes):
        out[i, :len(a)] = a
    return out


def _unpad_axes(padded: np.ndarray) -> list:
    return [a[np.all(np.isfinite(a), axis=1)] for a in padded]


def _scales(grains: GrainSet) -> np.ndarray:
    """Column scale per unknown: 1 for translations, d (grain size) for rotations (Fig. 2.12),
    so that the LM variables are (u, w * d), all in length units."""
    nd = grains.n_dofs
    nt = grains.ndim
    s = np.ones((grains.n_grains, nd))
    s[:, nt:] = grains.size[:, None]
    return s.ravel()


def _below_noise(ne: NormalEquations, active, last_step, scale, sigma: float) -> bool:
    """A nearly undamped step that moved every unknown by less than 1 % of its statistical
    uncertainty sigma sqrt(diag M_i^-1) (3.10b), (3.13): further iterations would only chase
    the noise (adding at most 1e-4 to the error variance)."""
    std = ne.standard_deviations(sigma, active) * scale        # back to q units
    return bool(np.all(last_step.ravel() < 0.01 * std))


def _stall_or_floor(ne: NormalEquations, active, sigma: float | None, cg_tolerance: float) -> str:
    """Heavily damped, tiny steps: stationary up to kinks, or stuck?

    With noisy data F is piecewise smooth down to the noise floor, and near its minimum the
    kinks of Fig. 2.13 keep the damping high.  When the noise level sigma is known, the
    undamped Gauss-Newton step is compared with the statistical uncertainty of each unknown,
    sigma sqrt(diag M_i^-1) from the per-grain blocks (3.13): if what is left to move is below
    10 % of it -- adding at most 1 % to the error variance -- the remaining error is noise, not
    the solver ("at the noise floor").  Otherwise the stall stays "not converged" (sigma
    estimated from F would also excuse a secondary minimum); Joseph's model gets a line search
    first (see :func:`correlate`).
    """
    stalled = "stalled: steps small only because of heavy damping"
    if sigma is None:
        return stalled
    step = ne.solve(1e-12, active, tolerance=cg_tolerance)
    if np.any(np.abs(step[:ne.n_q]) > 0.1 * ne.standard_deviations(sigma, active)):
        return stalled
    return "at the noise floor"


#: Line searches along the undamped Gauss-Newton step that a stalled solve of Joseph's model
#: may take before it ends (each costs one Jacobian and up to 7 projections).
_MAX_LINE_SEARCHES = 10


#: Covariance options of :func:`correlate`.
COVARIANCES = ("block-diagonal", "exact")
# The exact blocks invert the dense Fisher matrix: up to 12 000 unknowns (2 000 grains, 1.1 GiB).
_EXACT_COVARIANCE_MAX_UNKNOWNS = 12_000


def _exact_covariance_blocks(ne: NormalEquations, grains_seen, sigma: float, fixed=None) -> np.ndarray:
    """Per-grain diagonal blocks of sigma^2 (A^T A)^-1 (3.10b) over the observable grains and the
    gray levels, A = [J, E]: unlike the block-diagonal M_i^-1 of (3.13) they include the
    information a grain shares with the grains its rays also cross (and with a, b).  Dense
    Cholesky of the assembled N (:meth:`NormalEquations.assembled`, scaled variables (u, w d)
    for conditioning); NaN blocks (with a warning) if the coupled system is singular.  Unknowns
    held by ``fixed`` were not fitted: their rows and columns are 0."""
    import warnings

    from scipy import linalg as dense_linalg

    nd = ne.nd
    seen = np.asarray(grains_seen, dtype=np.int64)
    out = np.full((seen.size, nd, nd), np.nan)
    if seen.size == 0:
        return out
    cols = (seen[:, None] * nd + np.arange(nd)).ravel()
    free = np.ones(cols.size, dtype=bool) if fixed is None else ~np.asarray(fixed).ravel()[cols]
    s = ne.scale[cols[free]]
    sel = np.concatenate([cols[free], ne.n_q + np.arange(ne.m)])
    n_mat = ne.assembled()[sel][:, sel].toarray()
    try:
        factor = dense_linalg.cho_factor(n_mat)
    except np.linalg.LinAlgError:
        warnings.warn("the coupled Fisher matrix is singular: no exact covariance blocks", RuntimeWarning,
                      stacklevel=3)
        return out
    inv = dense_linalg.cho_solve(factor, np.eye(n_mat.shape[0]), overwrite_b=True)
    position = np.full(cols.size, -1)                  # column of each grain unknown in n_mat
    position[free] = np.arange(s.size)
    for k in range(seen.size):
        idx = position[k * nd:(k + 1) * nd]
        sub = idx >= 0
        block = np.zeros((nd, nd))
        block[np.ix_(sub, sub)] = sigma ** 2 * inv[np.ix_(idx[sub], idx[sub])] * np.outer(s[idx[sub]], s[idx[sub]])
        out[k] = block
    return out


#: Default ``symmetry_tolerance`` of :func:`correlate` (see :meth:`GrainSet.rotation_visibility`).
SYMMETRY_TOLERANCE = 0.03


def correlate(grains: GrainSet, geometry: Geometry, projections, q0=None, gray_affine: bool = True,
              jacobian: str | None = None, max_iterations: int = 100, step_tolerance: float = 1e-9,
              rotation_tolerance_deg: float = 1e-7, cost_tolerance: float = 1e-15, sigma: float | None = None,
              fd_step: float = 1e-4, subrays: int = 2, linear_solver: str = "cg", cg_tolerance: float = 1e-10,
              cg_forcing: float = 0.01,
              scale_rotations: bool = True, fixed=None, method: str = "joseph", covariance: str = "block-diagonal",
              symmetry_tolerance: float | None = SYMMETRY_TOLERANCE, progress: bool = False) -> CorrelationResult:
    """Measure the rigid motion of every grain from projections of the deformed state.

    Parameters
    ----------
    grains : the reference state (:meth:`GrainSet.from_labels`).
    geometry : geometry of the deformed-state projections.
    projections : measured projections P, shape ``geometry.projection_shape``.
    q0 : initial motions (default 0), shape (n_grains, 6) or (n_grains, 3).
    gray_affine : also fit a, b of (2.42) (a0 = 1, b0 = 0).
    jacobian : how dP/dq is computed (all in C++, :meth:`GrainSet.block_jacobian`); default
        ``"analytic"`` for Joseph's model (bounded derivative) and ``"secant"`` for the chord
        models:

        * ``"secant"``: pixel-level central differences whose step follows the
          solver -- one voxel at first, then twice each grain's last move, and the analytic
          derivative once that is below 1e-4 voxel.  The chord model's analytic derivative has
          spikes ~1 / d'_c on rays nearly parallel to voxel faces (views at 0 and 90 degrees,
          near the axis of a cone beam), where its linear model holds only over a tiny
          fraction of a voxel; the secant smooths it over the distance still to go.
        * ``"analytic"``: the exact derivative of the chord model (2.34).
        * ``"finite-difference"``: the thesis's pixel-level central differences with a fixed
          step ``fd_step`` (translations; rotations ``fd_step / d``).
    step_tolerance : stop when every translation step is below this (length unit) and every
        rotation step below ``rotation_tolerance_deg`` degrees, or when F decreased by less
        than ``cost_tolerance`` relative.
    sigma : noise standard deviation for the covariance; estimated from the residual if None.
    subrays : the projection model's beam: 1 = lumped, n = n x n integrated sub-rays (3.42);
        default 2.  A lumped beam samples each pixel at one point, so moving a voxelised grain
        by a fraction of a voxel changes how its edges are sampled, which D-DPC explains with
        rotations; reconstruct the reference with the same beam (``sart``'s default).
    linear_solver : ``"cg"`` (matrix-free block-preconditioned CG, the default) or ``"direct"``
        (assembled sparse N, SuperLU), see :mod:`grainlab.ddpc.normal_equations`.
    cg_tolerance : relative residual at which CG stops near the solution; further out it stops
        at min(cg_forcing, |g| / |g_0|) (inexact Gauss-Newton, g the gradient of F).
        ``cg_forcing=0`` solves every step to ``cg_tolerance``.  Measured on 1 000 grains from
        rest (Joseph, exact data): 10 LM iterations either way, CG iterations per step 8-23
        instead of 33-45.  A cap of 0.1 halves them again but, on the noisy experiment from a
        poor start, led the LM into a secondary minimum: the cap stays at 0.01.
    scale_rotations : solve for (u, w d) (Fig. 2.12, default) or for (u, w) unscaled.
    fixed : boolean mask (n_grains, n_dofs) of unknowns held at their q0 value -- e.g. the
        rotations in a first translation-only pass from a poor start, or the rotation of an
        axisymmetric container about its axis, which the projections cannot see.
    method : the projection model of the grains (:meth:`GrainSet.project`): ``"joseph"``
        (default), the interpolated voxel image, or ``"jacobs"``, the thesis's chord model.  The
        chord model's projection of a grain moving along a direction the rays barely cross voxel
        faces in (the rotation axis of a near-parallel beam, as in every laboratory cone beam)
        is a staircase of sub-voxel steps: it stalls or misreads sub-voxel motions there
        (sec. 3.3) and its Fisher block can be singular at the truth; Joseph's projection is
        continuous in the motion with a bounded derivative, so its analytic Jacobian serves
        from the start.  Use the same model in ``sart`` (its default too).
    covariance : ``"block-diagonal"`` (default): sigma^2 M_i^-1 with M_i = J_i^T J_i, the
        thesis's approximation (3.13), cheap at any size; ``"exact"``: the diagonal blocks of
        sigma^2 (A^T A)^-1 (3.10b) over all observable grains and the gray levels, which also
        count the information grains share along common rays (in a dense pack the
        block-diagonal one understates the spread; up to 2 000 grains, a dense inverse).
    symmetry_tolerance : rotations about axes the radiographs barely show are held at q0
        instead of solved for.  Each grain's rotation axes and their visibilities come from its
        reference image (:meth:`GrainSet.rotation_axes`); axes of visibility below the tolerance
        are held -- the symmetry axis of a spheroid (``result.unseen_axes``), every axis of a
        homogeneous sphere, whose grain then gets a translation-only solve (status
        ``"translation only"``, NaN rotation rows in its covariance).  A rotation about an axis
        of visibility v is measured to about delta / (v d) radians when the model errs by the
        equivalent of a translation delta (d the grain size): on independent data (analytic
        ellipsoids, 11-18 voxels, SART reference) rotations about axes of visibility 0.016-0.02
        came out 7-15 degrees wrong, those above 0.05 within about 1 degree.  The default 0.03
        holds spheres (0.007-0.014), spheroids with axes 2-4 % apart (0.016-0.018 on every axis)
        and the symmetry axis of near-spheroids.  None solves every rotation.
    progress : show a tqdm bar of the iterations.
    """
    t_start = time.perf_counter()
    if not isinstance(grains, GrainSet):
        raise TypeError(f"grains must be a GrainSet, got {type(grains).__name__}")
    vg = vector_geometry(geometry, grains.ndim)
    p_meas = check_projection_data("projections", projections, vg)
    method = check_method(method, grains.ndim, grains.voxel_size)
    if jacobian is None:
        jacobian = "analytic" if method == "joseph" else "secant"
    if jacobian not in JACOBIANS:
        raise ValueError(f"jacobian must be one of {JACOBIANS}, got {jacobian!r}")
    if not (np.isfinite(cg_forcing) and 0.0 <= cg_forcing < 1.0):
        raise ValueError(f"cg_forcing must be in [0, 1), got {cg_forcing!r}")
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
    if covariance == "exact" and grains.n_grains * grains.n_dofs > _EXACT_COVARIANCE_MAX_UNKNOWNS:
        raise ValueError(f"covariance='exact' inverts the dense Fisher matrix of {grains.n_grains * grains.n_dofs} "
                         f"unknowns (limit {_EXACT_COVARIANCE_MAX_UNKNOWNS}); use 'block-diagonal'")
    q = grains._motion(q0).copy()
    nd = grains.n_dofs
    nt = grains.ndim
    if fixed is not None:
        fixed = np.asarray(fixed)
        if fixed.shape != q.shape or fixed.dtype != bool:
            raise ValueError(f"fixed must be a boolean array of shape {q.shape}, got {fixed.dtype} {fixed.shape}")
    # Rotations are solved for about each grain's own rotation axes (GrainSet.rotation_axes),
    # so that a rotation its radiographs do not show -- about a sphere's every axis, a
    # spheroid's symmetry axis -- can be held: with w = V w', the unknowns are w' and the held
    # ones stay at q0 (tolerance None: coordinate axes, nothing held).  A grain with a rotation
    # dof held by the caller keeps the coordinate axes.
    nr = nd - nt
    bases = np.broadcast_to(np.eye(nr), (grains.n_grains, nr, nr)).copy()
    unseen = np.zeros((grains.n_grains, nr), dtype=bool)
    if symmetry_tolerance is not None:
        if not (np.isfinite(symmetry_tolerance) and symmetry_tolerance >= 0):
            raise ValueError(f"symmetry_tolerance must be a non-negative number or None, got {symmetry_tolerance!r}")
        vis, axes = grains.rotation_axes()
        free_rot = np.ones(grains.n_grains, dtype=bool) if fixed is None else ~fixed[:, nt:].any(axis=1)
        unseen = (vis < symmetry_tolerance) & free_rot[:, None]
        partial = unseen.any(axis=1) & ~unseen.all(axis=1)
        bases[partial] = axes[partial]
    translation_only = unseen.all(axis=1)
    rotated = bool(np.any(bases != np.eye(nr)))
    if unseen.any():
        fixed = np.zeros(q.shape, dtype=bool) if fixed is None else fixed.copy()
        fixed[:, nt:] |= unseen

    def to_q_axes(step_primed):
        """A step in the unknowns (u, w') back to (u, w): w = V w' per grain."""
        if not rotated:
            return step_primed
        out = step_primed.copy()
        out[:, nt:] = np.einsum("gij,gj->gi", bases, step_primed[:, nt:])
        return out
    n_q = q.size
    y = p_meas.ravel().astype(np.float64)
    scale = _scales(grains) if scale_rotations else np.ones(n_q)
    gray = np.stack([-y, -np.ones_like(y)], axis=1) if gray_affine else None
    a, b = 1.0, 0.0

    def residual(qq, aa, bb):
        return grains.project(geometry, qq, method=method, subrays=subrays).ravel().astype(np.float64) - (aa * y + bb)

    h_vox = float(np.max(grains.voxel_size))
    adaptive = jacobian == "secant"
    if not (np.isfinite(fd_step) and fd_step > 0):
        raise ValueError(f"fd_step must be a positive length, got {fd_step!r}")
    # secant: one voxel at first, then following each grain's steps (see below)
    steps = np.full(grains.n_grains, h_vox if adaptive else float(fd_step))

    def in_axes(jq_):
        return jq_.in_rotation_axes(bases, nt) if rotated else jq_

    def jac(qq):
        if jacobian == "analytic":
            return in_axes(grains.block_jacobian(geometry, qq, subrays=subrays, method=method))
        return in_axes(grains.block_jacobian(geometry, qq, subrays=subrays, secant_step=steps, method=method))

    n_unknowns = n_q + (2 if gray_affine else 0)

    r = residual(q, a, b)
    cost = [float(r @ r)]
    damping = []
    # damping relative to the curvature, lambda diag(N) (Marquardt): one lambda per grain (and
    # one for the gray levels), so that a grain at a kink of F does not hold the others back
    n_g = grains.n_grains
    lam = np.full(n_g + (1 if gray_affine else 0), 1e-3)
    nu = np.full_like(lam, 2.0)

    def _trial(delta, predicted_):
        """(dq, q, r, F, gain ratio, a, b) after the step delta whose predicted decrease of F
        is predicted_; dq in the unknowns (u, w')."""
        dq_ = (delta[:n_q] * scale).reshape(q.shape)
        a_, b_ = (a + delta[n_q], b + delta[n_q + 1]) if gray_affine else (a, b)
        t0_ = time.perf_counter()
        q_ = q + to_q_axes(dq_)
        r_ = residual(q_, a_, b_)
        timing["projection"] += time.perf_counter() - t0_
        f_ = float(r_ @ r_)
        rho_ = (cost[-1] - f_) / predicted_ if predicted_ > 0 else -1.0
        return dq_, q_, r_, f_, rho_, a_, b_
    message = "maximum number of iterations reached"
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iterations, desc="D-DPC", unit="it")
    it = 0
    jq = None
    ne = None
    g_first = None
    line_searches = 0
    timing = {"projection": 0.0, "jacobian": 0.0, "linear_solve": 0.0}
    # F at the round-off level of the projections: each pixel of the model (and of data stored
    # in the same precision) is rounded to ~eps |P|, so F cannot drop below ~eps^2 |P|^2
    eps = max(float(np.finfo(grains.dtype).eps), 1e-12)
    f_floor = eps ** 2 * max(float(y @ y), 1e-300)
    for it in range(1, max_iterations + 1):
        if cost[-1] <= f_floor:
            message = "cost at round-off level"
            break
        if jq is None:
            ne = None       # drop the last iterate's Jacobian first: on 10^4 grains it is GiB
            t0 = time.perf_counter()
            jq = jac(q)
            timing["jacobian"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        ne = NormalEquations(jq, scale, gray, r, linear_solver)
        # Unknowns whose Jacobian column vanishes (e.g. the translation along a single
        # parallel beam) are held fixed; their grains end "not observable".
        active = ne.active()
        if fixed is not None:
            active[:n_q] &= ~fixed.ravel()
        timing["linear_solve"] += time.perf_counter() - t0
        if not ne.diag.max() > 0:
            message = "the projections do not depend on any unknown (nothing observable)"
            break

        # Inexact Gauss-Newton (Eisenstat & Walker): far from the solution the step need not be
        # solved to 1e-10 -- the linear model itself is only good to O(step) there -- so CG stops
        # at a relative residual eta_k = min(cg_forcing, |g_k| / |g_0|), tightening to cg_tolerance
        # as the gradient vanishes; eta_k -> 0 keeps the local convergence superlinear.
        g_norm = float(np.linalg.norm(ne.g[active]))
        if g_first is None:
            g_first = max(g_norm, 1e-300)
        cg_tol = max(cg_tolerance, min(cg_forcing, g_norm / g_first))
        r2 = r * r
        held = np.zeros(n_g, dtype=bool)
        while True:
            t0 = time.perf_counter()
            delta = ne.solve(lam, active, tolerance=cg_tol)
            r_pred, predicted = ne.linear_model(delta)
            timing["linear_solve"] += time.perf_counter() - t0
            trial = _trial(delta, predicted)
            rho = trial[4]
            if rho <= 0:
                # Rescue before damping everyone: the grains whose own footprint got worse than
                # their linear model promised (a kink of F, Fig. 2.13, or a secondary minimum)
                # keep their place and get more damping; the others take their step.
                predicted_i = jq.footprint_sums(r2 - r_pred * r_pred)
                actual_i = jq.footprint_sums(r2 - trial[2] * trial[2])
                bad = ~(actual_i > 0) | ~(predicted_i > 0)
                if bad.any() and not bad.all():
                    kept = delta.copy()
                    kept[:n_q].reshape(-1, nd)[bad] = 0.0
                    retry = _trial(kept, ne.model_decrease(kept))
                    if retry[4] > 0:
                        trial, rho, held = retry, retry[4], bad
                        lam[:n_g][bad] = np.minimum(lam[:n_g][bad] * nu[:n_g][bad], _LAMBDA_MAX)
                        nu[:n_g][bad] = np.minimum(2.0 * nu[:n_g][bad], 1e6)
            if rho > 0:
                break
            lam = np.minimum(lam * nu, _LAMBDA_MAX)
            nu = np.minimum(2.0 * nu, 1e6)
            if lam.min() >= _LAMBDA_MAX:
                message = "no decrease of F possible (non-smooth point or singular)"
                break
        if rho <= 0:
            break
        dq, q_new, r_new, f_new = trial[0], trial[1], trial[2], trial[3]
        a_new, b_new = trial[5], trial[6]
        decrease = cost[-1] - f_new
        q, a, b, r = q_new, a_new, b_new, r_new
        cost.append(f_new)
        damping.append(float(np.median(lam)))
        last_step = np.abs(dq)
        if adaptive:
            # the secant's smoothing length follows the steps: twice each grain's last move, at
            # most a voxel; below 1e-4 voxel the secant is the local derivative up to the kinks
            # and the analytic derivative, 13 times cheaper, is used (step 0 in the kernel).
            # Grains held back keep theirs.
            moved = np.max(np.c_[last_step[:, :nt], last_step[:, nt:] * grains.size[:, None]], axis=1)
            follow = np.where(2.0 * moved < 1e-4 * h_vox, 0.0, np.minimum(2.0 * moved, h_vox))
            steps = np.where(held, steps, follow)
        # Nielsen's update from the gain ratio of the accepted step, except for the grains that
        # were held back (their lambda has grown)
        factor = max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3)
        lam[:n_g][~held] *= factor
        nu[:n_g][~held] = 2.0
        if gray_affine:
            lam[n_g] *= factor
            nu[n_g] = 2.0
        jq = None
        if bar is not None:
            bar.update(1)
            bar.set_postfix(F=f"{f_new:.3e}")
        small_u = np.all(last_step[:, :nt] < step_tolerance)
        small_w = np.all(np.rad2deg(last_step[:, nt:]) < rotation_tolerance_deg)
        # Small steps only mean convergence when they are not forced by heavy damping: at a
        # kink of F (a ray through a voxel edge, Fig. 2.13) or a non-smooth local minimum the
        # Gauss-Newton model fails, lambda grows and the steps shrink without F being stationary.
        damped = lam.max() > 1.0
        if sigma is not None and (
                (not damped and _below_noise(ne, active, last_step, scale, sigma))
                or (len(cost) > 5 and cost[-6] - cost[-1] < 1e-3 * float(sigma) ** 2 * n_unknowns)):
            # What is left to move is noise: a nearly undamped step below 1 % of every
            # uncertainty, or -- where kinks keep lambda high near a noisy minimum -- five
            # iterations that together gained less than 1e-3 sigma^2 per unknown, whereas
            # reaching the minimum from a point one standard deviation away gains ~ sigma^2
            # per unknown (F - F_min is a chi-square in the unknowns).
            message = "at the noise floor"
            break
        if (small_u and small_w) or decrease <= cost_tolerance * max(cost[-2], 1e-300):
            if not damped:
                message = "step below tolerance" if small_u and small_w else "relative decrease of F below tolerance"
                break
            message = _stall_or_floor(ne, active, sigma, cg_tolerance)
            if message == "at the noise floor" or method != "joseph":
                break
            # Joseph's projection is continuous in q and its kinks -- where a ray's sample
            # points cross a plane of voxel centres -- are dense but tiny: on data it cannot fit
            # exactly (a real scan, F_min > 0) they keep the damping high short of the minimum,
            # where the damped steps (towards the gradient) fail.  A line search along the
            # undamped Gauss-Newton step at the iterate, at fractions 1, 1/2, ..., 1/64, takes
            # what decrease is there and the solve goes on; where there is none either the
            # iterate is a minimum up to the kinks.
            t0 = time.perf_counter()
            jq = jac(q)
            timing["jacobian"] += time.perf_counter() - t0
            ne = NormalEquations(jq, scale, gray, r, linear_solver)
            active = ne.active()
            if fixed is not None:
                active[:n_q] &= ~fixed.ravel()
            gn = ne.solve(1e-12, active, tolerance=cg_tolerance)
            best = None
            for t in 0.5 ** np.arange(7):
                trial = _trial(t * gn, 1.0)
                if trial[3] < cost[-1] * (1.0 - 1e-12) and (best is None or trial[3] < best[3]):
                    best = trial
            if best is None:
                message = "stationary at the model's kinks"
                break
            if line_searches >= _MAX_LINE_SEARCHES:
                break
            line_searches += 1
            q, r, a, b = best[1], best[2], best[5], best[6]
            cost.append(best[3])
            damping.append(0.0)
            lam[:] = 1e-3
            nu[:] = 2.0
            jq = None
            message = "maximum number of iterations reached"
    if bar is not None:
        bar.close()
    if ne is not None:
        timing["cg_iterations_last_step"] = ne.cg_iterations
    ne = None               # frees the last Jacobian unless jq still holds it (it is then the one at q)

    # Fisher blocks M_i = J_i^T J_i (3.9a), block-diagonal approximation (3.13), from the exact
    # derivative of the model at the estimate (the secant's smoothing would understate the
    # information: measured on a 64-grain pack, sigma = max P / 50, mean (dq / predicted std)^2 = 0.88
    # with the analytic blocks, 0.28 with one-voxel secant blocks); the thesis's fixed-step
    # differences when those were asked for.  A Jacobian still held is the one at q.
    if adaptive and (jq is None or np.any(steps > 0)):
        jq = in_axes(grains.block_jacobian(geometry, q, subrays=subrays, method=method))
    elif jq is None:
        jq = jac(q)
    sig = float(sigma) if sigma is not None else float(np.sqrt(cost[-1] / max(y.size - n_unknowns, 1)))
    fisher = jq.gram_blocks()                   # in the unknowns (u, w'), back to (u, w) below
    cov = np.full((grains.n_grains, nd, nd), np.nan)
    status = []
    fp = jq.footprints                  # the Jacobian at q carries the footprints at q
    in_view = np.any((fp[..., 1] > fp[..., 0]) & (fp[..., 3] > fp[..., 2]), axis=1)
    s_all = _scales(grains).reshape(-1, nd)
    for i in range(grains.n_grains):
        # the information of a grain is that of the dofs solved for: a rotation about an unseen
        # axis (a bead's every axis, a spheroid's symmetry axis) has no variance
        dofs = np.flatnonzero(~np.r_[np.zeros(nt, dtype=bool), unseen[i]])
        m = fisher[i][np.ix_(dofs, dofs)]
        ms = m * np.outer(s_all[i][dofs], s_all[i][dofs])
        ev = np.linalg.eigvalsh(ms) if np.all(np.isfinite(ms)) else np.array([0.0])
        if not in_view[i]:
            status.append("left its footprint")
        elif ev.max() <= 0 or ev.min() <= 1e-10 * ev.max():
            status.append("not observable")
        else:
            cov[i][np.ix_(dofs, dofs)] = sig ** 2 * np.linalg.inv(m)
            if message not in _CONVERGED:
                status.append("not converged")
            else:
                status.append("translation only" if translation_only[i] else "converged")
    if covariance == "exact":
        seen = [i for i, st in enumerate(status) if st in ("converged", "translation only", "not converged")]
        cov[seen] = _exact_covariance_blocks(NormalEquations(jq, _scales(grains), gray, r), seen, sig, fixed)
    # back to the coordinate axes: the rotation block of a grain with held axes is the covariance
    # of the rotation it was solved for (zero variance about the held axes, result.unseen_axes);
    # a translation-only grain's rotation rows are NaN
    if rotated:
        t = np.broadcast_to(np.eye(nd), (grains.n_grains, nd, nd)).copy()
        t[:, nt:, nt:] = bases
        held = np.zeros((grains.n_grains, nd), dtype=bool)
        held[:, nt:] = unseen
        cov = np.where(held[:, :, None] | held[:, None, :], np.where(np.isnan(cov), 0.0, cov), cov)
        cov = np.einsum("gij,gjk,glk->gil", t, cov, t)
        fisher = np.einsum("gij,gjk,glk->gil", t, fisher, t)
    cov[np.ix_(np.flatnonzero(translation_only), np.arange(nt, nd), np.arange(nd))] = np.nan
    cov[np.ix_(np.flatnonzero(translation_only), np.arange(nd), np.arange(nt, nd))] = np.nan
    unseen_axes = [bases[i][:, unseen[i]].T.copy() if unseen[i].any() and not translation_only[i]
                   else np.zeros((0, nr)) for i in range(grains.n_grains)]
    return CorrelationResult(q=q, a=a, b=b, status=status, iterations=it, cost=cost, covariance=cov, sigma=sig,
                             fisher=fisher, message=message, seconds=time.perf_counter() - t_start,
                             timing=timing, damping=damping, unseen_axes=unseen_axes)
