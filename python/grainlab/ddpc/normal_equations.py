"""The damped Gauss-Newton system of one Levenberg-Marquardt step of :func:`correlate`.

With A = [J S, E] -- the grain Jacobian J with its column scaling S (Fig. 2.12) and the dense
gray-level columns E = [-P, -1] of (2.45)-(2.46) -- each step solves

    (N + lambda D) delta = -g,   N = A^T A,  D = diag N,  g = A^T r

restricted to the active unknowns (columns that are not identically zero).

Two solvers, chosen by measurement (``benchmarks/bench_ddpc.py``, figures in its README):

* ``"cg"`` (default): preconditioned conjugate gradients, matrix-free.  Each iteration is one
  J v and one J^T u over the stored blocks (C++, memory-bound) plus O(n) vector work; the
  preconditioner is block-Jacobi with the per-grain 6 x 6 blocks S M(i) S (3.12) and the 2 x 2
  gray-level block.  Memory is that of J, linear in the number of grains.
* ``"direct"``: N assembled as a SciPy sparse matrix and factorised by SuperLU.  Exact, and fine
  for a few dozen grains; in a pack each pixel sees k grains along its ray, so N has ~k^2 blocks
  per pixel row to assemble and fills in on factorisation -- it does not scale.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as splinalg

from .jacobian import BlockJacobian

__all__ = ["NormalEquations", "LINEAR_SOLVERS"]

LINEAR_SOLVERS = ("cg", "direct")


class NormalEquations:
    """N, g and the damped solves of one LM iterate.

    jac : the grain Jacobian at the iterate.  scale : (n_q,) column scale S.
    gray : (n_pixels, m) extra dense columns (E, m = 2) or None.  r : (n_pixels,) residual.
    """

    def __init__(self, jac: BlockJacobian, scale, gray, r, method: str = "cg"):
        if method not in LINEAR_SOLVERS:
            raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {method!r}")
        self.jac = jac
        self.method = method
        self.scale = np.asarray(scale, dtype=np.float64)
        self.gray = None if gray is None else np.ascontiguousarray(gray, dtype=np.float64)
        self.n_q = self.scale.size
        self.nd = jac.dofs
        self.m = 0 if self.gray is None else self.gray.shape[1]
        self.r = r
        g_q = self.scale * jac.rmatvec(r)
        self.g = g_q if self.gray is None else np.concatenate([g_q, self.gray.T @ r])
        # per-grain blocks of N in the scaled variables, and the gray block
        s = self.scale.reshape(-1, self.nd)
        self.blocks = jac.gram_blocks() * s[:, :, None] * s[:, None, :]
        self.gray_block = None if self.gray is None else self.gray.T @ self.gray
        diag_q = np.einsum("nii->ni", self.blocks).ravel()
        self.diag = diag_q if self.gray is None else np.concatenate([diag_q, np.diag(self.gray_block)])
        self._n_csc = None
        self.cg_iterations = 0

    @property
    def size(self) -> int:
        return self.n_q + self.m

    def active(self) -> np.ndarray:
        """Unknowns whose column is not identically zero (relative to the largest)."""
        return self.diag > 1e-14 * max(self.diag.max(), 1e-300)

    def apply_a(self, v) -> np.ndarray:
        """A v (pixels)."""
        out = self.jac.matvec(self.scale * v[:self.n_q])
        if self.gray is not None:
            out += self.gray @ v[self.n_q:]
        return out

    def apply_at(self, u) -> np.ndarray:
        """A^T u."""
        out = self.scale * self.jac.rmatvec(u)
        return out if self.gray is None else np.concatenate([out, self.gray.T @ u])

    def linear_model(self, delta) -> tuple[np.ndarray, float]:
        """What the linear model predicts for the step (one product A delta): the residual
        r + A delta and the decrease of F = |r|^2, -2 g.delta - |A delta|^2 (written without
        the cancellation of |r|^2 - |r + A delta|^2)."""
        ad = self.apply_a(delta)
        return self.r + ad, float(-2.0 * (self.g @ delta) - ad @ ad)

    def model_decrease(self, delta) -> float:
        """Decrease of F = |r|^2 predicted by the linear model: -2 g.delta - |A delta|^2."""
        return self.linear_model(delta)[1]

    def _damping(self, lam) -> np.ndarray:
        """lambda per unknown from a scalar, or from one value per grain (+ one for the gray
        levels when they are fitted)."""
        lam = np.asarray(lam, dtype=np.float64)
        if lam.ndim == 0:
            return np.full(self.size, float(lam))
        n_g = self.n_q // self.nd
        if lam.shape != (n_g + (1 if self.m else 0),):
            raise ValueError("lambda must be a scalar or one value per grain (+1 for the gray levels)")
        out = np.repeat(lam[:n_g], self.nd)
        return out if not self.m else np.concatenate([out, np.full(self.m, lam[n_g])])

    def standard_deviations(self, sigma: float, active) -> np.ndarray:
        """sigma sqrt(diag M_i^-1) per grain unknown (3.10b), (3.13), in the scaled variables,
        from each grain's block restricted to its active unknowns; inf where inactive."""
        nd = self.nd
        act_q = active[:self.n_q].reshape(-1, nd)
        std = np.full(act_q.shape, np.inf)
        for i, block in enumerate(self.blocks):
            sel = np.flatnonzero(act_q[i])
            if sel.size:
                sub = block[np.ix_(sel, sel)]
                std[i, sel] = float(sigma) * np.sqrt(np.clip(np.diag(np.linalg.inv(sub)), 0, None))
        return std.ravel()

    # -- solves ------------------------------------------------------------------------------
    def solve(self, lam, active, tolerance: float = 1e-10, max_iterations: int = 1000) -> np.ndarray:
        """delta of (N + Lambda D) delta = -g on the active unknowns (zero elsewhere); lam is a
        scalar or one damping per grain (+ one for the gray levels), see :meth:`_damping`."""
        lam = self._damping(lam)
        if self.method == "direct":
            return self._solve_direct(lam, active)
        return self._solve_cg(lam, active, tolerance, max_iterations)

    def assembled(self) -> sparse.csc_matrix:
        """N = A^T A in the scaled variables, gray-level columns last (SciPy CSC, cached)."""
        if self._n_csc is None:
            a = self.jac.tocsc() @ sparse.diags(self.scale)
            if self.gray is not None:
                a = sparse.hstack([a, sparse.csc_matrix(self.gray)], format="csc")
            self._n_csc = (a.T @ a).tocsc()
        return self._n_csc

    def _solve_direct(self, lam, active) -> np.ndarray:
        n_act = self.assembled()[active][:, active]
        lhs = (n_act + sparse.diags(lam[active] * self.diag[active])).tocsc()
        delta = np.zeros(self.size)
        delta[active] = splinalg.spsolve(lhs, -self.g[active])
        return delta

    def _preconditioner(self, lam, active):
        nd, n_g = self.nd, self.n_q // self.nd
        act_q = active[:self.n_q].reshape(n_g, nd)
        b = self.blocks.copy()
        idx = np.arange(nd)
        b[:, idx, idx] *= 1.0 + lam[:self.n_q].reshape(n_g, nd)
        # inactive unknowns: decouple them (identity row/column), their updates are masked
        b *= act_q[:, :, None] & act_q[:, None, :]
        b[:, idx, idx] += ~act_q
        inv_q = np.linalg.inv(b)
        inv_e = None
        if self.gray is not None:
            act_e = active[self.n_q:]
            e = self.gray_block * (act_e[:, None] & act_e[None, :])
            e[np.diag_indices(self.m)] *= 1.0 + lam[self.n_q:]
            e[np.diag_indices(self.m)] += ~act_e
            inv_e = np.linalg.inv(e)

        def apply(x):
            z = np.einsum("nij,nj->ni", inv_q, x[:self.n_q].reshape(n_g, nd)).ravel()
            if inv_e is not None:
                z = np.concatenate([z, inv_e @ x[self.n_q:]])
            return z * active
        return apply

    def _solve_cg(self, lam, active, tolerance, max_iterations) -> np.ndarray:
        mask = active.astype(np.float64)
        damp = lam * self.diag * mask

        def lhs(v):
            return self.apply_at(self.apply_a(v)) * mask + damp * v

        precond = self._preconditioner(lam, active)
        b = -self.g * mask
        b_norm = float(np.linalg.norm(b))
        x = np.zeros(self.size)
        if b_norm == 0.0:
            return x
        res = b.copy()
        z = precond(res)
        p = z.copy()
        rz = float(res @ z)
        for k in range(1, max_iterations + 1):
            ap = lhs(p)
            curvature = float(p @ ap)
            if not curvature > 0:   # round-off at convergence, or a singular active set
                break
            alpha = rz / curvature
            x += alpha * p
            res -= alpha * ap
            self.cg_iterations += 1
            if np.linalg.norm(res) <= tolerance * b_norm:
                break
            z = precond(res)
            rz_new = float(res @ z)
            p = z + (rz_new / rz) * p
            rz = rz_new
        return x
