"""Input checks shared by the Python layer: kernels receive only validated, typed data."""
from __future__ import annotations

import numpy as np

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def float_array(name: str, value, ndim: int | tuple[int, ...] | None = None) -> np.ndarray:
    """A C-contiguous float32/float64 array without NaN/inf; other dtypes are an error."""
    a = np.asarray(value)
    if a.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {a.dtype}")
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else ndim
        if a.ndim not in allowed:
            raise ValueError(f"{name} must have {' or '.join(map(str, allowed))} dimensions, got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} is empty (shape {a.shape})")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return np.ascontiguousarray(a)


def per_axis(name: str, value, ndim: int, positive: bool = False) -> np.ndarray:
    """A scalar or an (x, [y,] z)-ordered sequence, as a float64 array of length ndim."""
    v = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if v.size == 1:
        v = np.repeat(v, ndim)
    if v.shape != (ndim,):
        raise ValueError(f"{name} must be a scalar or have {ndim} components in (x, {'y, ' if ndim == 3 else ''}z) order, got {value!r}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf")
    if positive and np.any(v <= 0):
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v
