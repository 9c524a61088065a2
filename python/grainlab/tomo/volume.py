"""Voxel volumes: attenuation arrays placed in the sample frame (thesis (2.16)-(2.18))."""
from __future__ import annotations

import numpy as np

from .._validation import float_array, per_axis


def box_corners(lower, upper) -> np.ndarray:
    """Corners of axis-aligned boxes: lower/upper (..., d) -> (..., 2^d, d), corner k taking
    upper along the axes whose bit is set in k."""
    lower, upper = np.asarray(lower), np.asarray(upper)
    d = lower.shape[-1]
    bits = (np.arange(2 ** d)[:, None] >> np.arange(d)[None, :]) & 1
    return np.where(bits == 1, upper[..., None, :], lower[..., None, :])


class Volume:
    """An attenuation field sampled on a regular grid.

    Parameters
    ----------
    data : float32 or float64 array, ``[z, y, x]`` in 3D or ``[z, x]`` in 2D.
    voxel_size : scalar or per-axis sizes in ``(x, [y,] z)`` order, in the user's length unit.
    origin : physical position ``(x, [y,] z)`` of the *centre of voxel 0* (``data[0, 0, 0]``).
        Default: the grid is centred on the rotation axis, ``origin_c = -(n_c - 1)/2 * h_c``,
        i.e. voxel planes at ``-(n_c/2) h_c + k h_c`` as in Siddon's (2.26)-(2.27).

    Voxel ``data[k, j, i]`` has its centre at ``origin + (i h_x, j h_y, k h_z)``.
    """

    def __init__(self, data, voxel_size=1.0, origin=None):
        self.data = float_array("volume data", data, ndim=(2, 3))
        d = self.data.ndim
        self.voxel_size = per_axis("voxel_size", voxel_size, d, positive=True)
        n_xyz = np.array(self.data.shape[::-1], dtype=np.float64)
        if origin is None:
            self.origin = -(n_xyz - 1) / 2.0 * self.voxel_size
        else:
            self.origin = per_axis("origin", origin, d)

    def __array__(self, dtype=None, copy=None):
        """The voxel values, so that NumPy functions take a Volume as they take the array
        :func:`~grainlab.tomo.project` returns (``np.asarray(backproject(...))``)."""
        if copy is False and dtype is not None and np.dtype(dtype) != self.data.dtype:
            raise ValueError("a Volume's data cannot be viewed in another dtype without a copy")
        a = self.data if dtype is None else self.data.astype(dtype, copy=False)
        return a.copy() if copy else a

    @property
    def ndim(self) -> int:
        return self.data.ndim

    @property
    def shape(self) -> tuple[int, ...]:
        return self.data.shape

    @property
    def dtype(self) -> np.dtype:
        return self.data.dtype

    @property
    def lower(self) -> np.ndarray:
        """Lower corner of the grid box, (x, [y,] z)."""
        return self.origin - 0.5 * self.voxel_size

    @property
    def upper(self) -> np.ndarray:
        """Upper corner of the grid box, (x, [y,] z)."""
        return self.lower + np.array(self.shape[::-1]) * self.voxel_size

    def corners(self) -> np.ndarray:
        """The 2^d corners of the grid box, shape (2^d, d)."""
        return box_corners(self.lower, self.upper)

    def __repr__(self) -> str:
        return (f"Volume(shape={self.shape}, dtype={self.dtype}, voxel_size={self.voxel_size.tolist()}, "
                f"origin={self.origin.tolist()})")
