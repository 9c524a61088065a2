"""The block-sparse Jacobian dP/dq of a grain assembly (thesis (2.34)).

Grain i's 6 (2D: 3) columns are non-zero only on its footprint (Fig. 2.8), so the Jacobian is
stored as the kernel writes it: per grain, per angle, the pixels of its footprint rectangle in
row-major order with the grain's dofs innermost.  :class:`BlockJacobian` offers the products the
Levenberg-Marquardt step needs (J v, J^T r, the per-grain Fisher blocks J_i^T J_i) from that
layout without forming a global sparse matrix -- the kernels are in
``cpp/include/grainlab/tomo/block_jacobian.hpp`` -- and :meth:`BlockJacobian.tocsc` for users
who want a ``scipy.sparse`` matrix.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse

from .. import _core

__all__ = ["BlockJacobian", "footprint_pixels"]


def footprint_pixels(footprint, rows: int, cols: int) -> np.ndarray:
    """Flat pixel indices of one grain's footprint, (n_angles, 4) rectangles, in storage order."""
    pix = []
    for a, (r0, r1, c0, c1) in enumerate(footprint):
        if r1 > r0 and c1 > c0:
            rr = (a * rows + np.arange(r0, r1))[:, None] * cols
            pix.append((rr + np.arange(c0, c1)[None, :]).ravel())
    return np.concatenate(pix) if pix else np.zeros(0, dtype=np.int64)


class BlockJacobian:
    """dP/dq of :meth:`GrainSet.project`, stored per grain on its footprint.

    footprints : (n_grains, n_angles, 4) int64 rectangles ``[row0, row1) x [col0, col1)``.
    offsets : (n_grains + 1,) first value of each grain in ``values``.
    values : float64, grain by grain, footprint pixels in order, dofs innermost.
    projection_shape : shape of the projections (rows = flattened projections).
    dofs : motion parameters per grain (6 in 3D, 3 in 2D).
    Column ``i * dofs + k`` is the derivative with respect to component k of grain i's motion.
    """

    def __init__(self, footprints, offsets, values, projection_shape, dofs: int):
        self.footprints = np.ascontiguousarray(footprints, dtype=np.int64)
        self.offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        self.values = np.ascontiguousarray(values, dtype=np.float64)
        self.projection_shape = tuple(int(s) for s in projection_shape)
        self.dofs = int(dofs)
        self._op = _core.tomo.BlockJacobian(self.footprints, self.offsets, self.values,
                                            list(self.projection_shape), self.dofs)

    @property
    def n_grains(self) -> int:
        return self.footprints.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        return int(np.prod(self.projection_shape)), self.n_grains * self.dofs

    @property
    def nbytes(self) -> int:
        return self.values.nbytes + self.footprints.nbytes + self.offsets.nbytes

    def matvec(self, v) -> np.ndarray:
        """J v as a flat pixel vector; v has n_grains * dofs entries."""
        return self._op.apply(np.ascontiguousarray(v, dtype=np.float64)).ravel()

    def rmatvec(self, r) -> np.ndarray:
        """J^T r; r is a projection-shaped or flat pixel vector."""
        return self._op.apply_transpose(np.ascontiguousarray(r, dtype=np.float64).ravel())

    def footprint_sums(self, x) -> np.ndarray:
        """Per-grain sums of a pixel vector (e.g. squared residuals) over each footprint."""
        return self._op.footprint_sums(np.ascontiguousarray(x, dtype=np.float64).ravel())

    def gram_blocks(self) -> np.ndarray:
        """Per-grain Fisher blocks J_i^T J_i, shape (n_grains, dofs, dofs) (3.9a), (3.12)."""
        return self._op.gram_blocks()

    def in_rotation_axes(self, axes, translations: int = 3) -> "BlockJacobian":
        """The Jacobian with respect to rotations about per-grain orthonormal ``axes`` (n_grains,
        r, r) -- columns of axes[i] -- instead of the coordinate axes: with w = axes[i] w', the
        rotation columns become J_w axes[i] (chain rule).  The translation columns (the first
        ``translations``) are unchanged."""
        nd, t = self.dofs, int(translations)
        v = np.asarray(axes, dtype=np.float64)
        values = self.values.copy()
        # only the grains whose axes are not the coordinate axes change
        for g in np.flatnonzero(np.any(v != np.eye(nd - t), axis=(1, 2))):
            block = values[self.offsets[g]:self.offsets[g + 1]].reshape(-1, nd)
            block[:, t:] = block[:, t:] @ v[g]
        return BlockJacobian(self.footprints, self.offsets, values, self.projection_shape, nd)

    def _rows_cols(self) -> tuple[int, int]:
        s = self.projection_shape
        return (s[1], s[2]) if len(s) == 3 else (1, s[1])

    def tocsc(self) -> sparse.csc_matrix:
        """The same Jacobian as a ``scipy.sparse`` CSC matrix of shape :attr:`shape`."""
        rows_n, cols_n = self._rows_cols()
        nd = self.dofs
        # each grain's footprint pixels are in increasing flat order, so every column's rows
        # come out sorted and the CSC arrays can be written directly
        indices, data, counts = [], [], []
        for g in range(self.n_grains):
            pix = footprint_pixels(self.footprints[g], rows_n, cols_n)
            block = self.values[self.offsets[g]:self.offsets[g + 1]].reshape(pix.size, nd)
            indices.append(np.tile(pix, nd))
            data.append(block.T.ravel())
            counts.append(np.full(nd, pix.size))
        indptr = np.concatenate([[0], np.cumsum(np.concatenate(counts))])
        return sparse.csc_matrix((np.concatenate(data), np.concatenate(indices), indptr), shape=self.shape)
