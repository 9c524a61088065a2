"""From detector images to projections: flat- and dark-field correction (Beer-Lambert, (3.18)).

A radiograph I, the open-beam (flat) field F and the dark field D give the line integrals of
attenuation ``P = -log((I - D) / (F - D))`` (2.5).  Flat and dark fields may be single frames
or stacks of frames (averaged: their noise then falls as 1 / sqrt(frames)).  Every pixel must
have F > D (a flat field at or below the dark field has no defined transmission) and I > D
(zero or negative counts after dark subtraction: fully absorbed, dead or saturated pixels);
``clip`` turns the latter into a floor transmission instead of an error.
"""
from __future__ import annotations

import numpy as np

__all__ = ["line_integrals_from_counts", "average_frames"]


def average_frames(name: str, frames, detector_shape) -> np.ndarray:
    """A single (rows, cols) field from one frame or a stack (frames, rows, cols), float64."""
    a = np.asarray(frames, dtype=np.float64)
    if a.ndim == 3:
        if a.shape[0] == 0:
            raise ValueError(f"the {name} field stack is empty")
        a = a.mean(axis=0)
    if a.shape != tuple(detector_shape):
        raise ValueError(f"the {name} field has shape {a.shape}: it must match the detector {tuple(detector_shape)} "
                         "of the radiographs")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"the {name} field contains NaN or inf ({int(np.sum(~np.isfinite(a)))} pixels)")
    return a


def _where(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)[0]
    return "(" + ", ".join(str(int(i)) for i in idx) + ")"


def line_integrals_from_counts(counts, flat, dark=None, clip: float | None = None,
                               dtype=np.float32) -> np.ndarray:
    """Projections ``-log((I - D) / (F - D))`` from raw images.

    Parameters
    ----------
    counts : (n, rows, cols) or (rows, cols) raw radiographs I.
    flat : open-beam field F, one frame (rows, cols) or a stack (frames, rows, cols), averaged.
    dark : dark field D, likewise; default 0 (a detector whose offset is already removed).
    clip : a pixel with I - D <= clip (F - D) (no or almost no transmitted signal) is an error
        naming how many and where, unless ``clip`` is given (e.g. 1e-4): such pixels then get
        the transmission ``clip``, i.e. the projection value -log(clip).
    """
    c = np.asarray(counts, dtype=np.float64)
    if c.ndim not in (2, 3) or c.size == 0:
        raise ValueError(f"radiographs must be (rows, cols) or (n, rows, cols), got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError(f"the radiographs contain NaN or inf ({int(np.sum(~np.isfinite(c)))} pixels)")
    shape = c.shape[-2:]
    f = average_frames("flat", flat, shape)
    d = np.zeros(shape) if dark is None else average_frames("dark", dark, shape)
    den = f - d
    bad = den <= 0
    if np.any(bad):
        raise ValueError(f"{int(bad.sum())} flat-field pixels are not above the dark field (first at row, col "
                         f"{_where(bad)}): the transmission (Beer-Lambert) is undefined there")
    num = c - d
    if clip is not None:
        if not (np.isfinite(clip) and 0 < clip < 1):
            raise ValueError(f"clip must be a transmission in (0, 1), got {clip!r}")
        t = np.maximum(num / den, clip)
    else:
        low = num <= 0
        if np.any(low):
            raise ValueError(f"{int(low.sum())} pixels have intensity <= dark field (first at "
                             f"{_where(low)}): zero transmission, the log (Beer-Lambert) is undefined; "
                             "pass clip=1e-4 (or --clip) to floor the transmission there")
        t = num / den
    return (-np.log(t)).astype(dtype)
