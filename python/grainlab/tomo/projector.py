"""Forward projection and its exact adjoint (thesis sec. 2.3-2.4).

``project`` computes radiological paths (2.17) through a :class:`Volume` for every pixel of a
geometry; ``backproject`` is the exact transpose of the same operator (same traversal, see
``cpp/include/grainlab/tomo/ray_walk.hpp``), so SART's system matrix is the D-DPC forward model
at q = 0 (2.38).
"""
from __future__ import annotations

import warnings

import numpy as np

from .. import _core
from .._validation import float_array
from .geometry import Geometry, VectorGeometry
from .volume import Volume, box_corners

__all__ = ["project", "backproject", "naive_chord", "METHODS", "GeometryWarning"]

#: Radiological-path algorithms: the chord models of Table 2.1 (``naive`` is the closed-form
#: chord (2.19), 2D only) and ``joseph``, the interpolating model of Joseph (1982) -- voxel
#: values interpolated (bi)linearly in the planes of voxel centres across the ray's major axis,
#: continuous in the ray's position (see ``cpp/include/grainlab/tomo/ray_walk.hpp``).
METHODS = ("jacobs", "siddon", "naive", "joseph")


class GeometryWarning(UserWarning):
    """The geometry is valid but suspicious (e.g. no ray meets the volume)."""


def check_method(method: str, ndim: int, voxel_size) -> str:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "naive":
        if ndim != 2:
            raise ValueError("the naive chord algorithm (2.19) is 2D only; use 'jacobs' or 'siddon' in 3D")
        if not np.isclose(voxel_size[0], voxel_size[1], rtol=1e-12, atol=0):
            raise ValueError("the naive chord algorithm (2.19) needs square voxels")
    return method


def check_subrays(subrays) -> int:
    if int(subrays) != subrays or int(subrays) < 1:
        raise ValueError(f"subrays must be a positive integer (1 = lumped beam), got {subrays!r}")
    return int(subrays)


def vector_geometry(geometry: Geometry, ndim: int) -> VectorGeometry:
    """The per-angle vectors of ``geometry``, checked against the data dimension."""
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry must be a grainlab.tomo geometry, got {type(geometry).__name__}")
    vg = geometry.vectors()
    if vg.ndim != ndim:
        raise ValueError(f"a {vg.ndim}D geometry cannot project {ndim}D data")
    return vg


def check_projection_data(name: str, data, vg: VectorGeometry) -> np.ndarray:
    """Validated float array of the geometry's projection shape."""
    y = float_array(name, data)
    if y.shape != vg.projection_shape:
        raise ValueError(f"{name} shape {y.shape} does not match the geometry's {vg.projection_shape}")
    return y


def check_source_outside(vg: VectorGeometry, lower: np.ndarray, upper: np.ndarray, what: str) -> None:
    """Cone/fan beam: the source must lie outside the box [lower, upper]."""
    if not vg.is_cone:
        return
    inside = np.all((vg.source >= lower) & (vg.source <= upper), axis=1)
    if np.any(inside):
        a = int(np.flatnonzero(inside)[0])
        raise ValueError(f"the X-ray source lies inside the {what} at angle index {a}: {vg.source[a]}")


def check_detector_beyond(vg: VectorGeometry, lower: np.ndarray, upper: np.ndarray, what: str) -> None:
    """Cone/fan beam: the detector must lie beyond the box, on the far side from the source.

    Cone rays end at their pixel; a detector cutting the sample would truncate them.  Parallel
    rays are whole lines, so nothing can go wrong there.
    """
    if not vg.is_cone:
        return
    corners = box_corners(lower, upper)
    if vg.ndim == 3:
        normal = np.cross(vg.det_u, vg.det_v)
    else:
        normal = np.stack([-vg.det_u[:, 1], vg.det_u[:, 0]], axis=1)
    side_src = np.einsum("ad,ad->a", vg.source - vg.det_center, normal)
    side_box = np.einsum("cd,ad->ac", corners, normal) - np.einsum("ad,ad->a", vg.det_center, normal)[:, None]
    wrong = np.any(side_box * side_src[:, None] <= 0, axis=1)
    if np.any(wrong):
        a = int(np.flatnonzero(wrong)[0])
        raise ValueError(f"the detector cuts or precedes the {what} at angle index {a}: "
                         "rays would end inside it (move the detector beyond the sample)")


def project(volume: Volume, geometry: Geometry, method: str = "jacobs", subrays: int = 1,
            beam: str = "integrated") -> np.ndarray:
    """Projections of ``volume`` in ``geometry``: line integrals of attenuation, log(I0/I) (2.5).

    Parameters
    ----------
    volume : :class:`Volume` (float32 or float64; the result has the same dtype).
    geometry : any geometry of :mod:`grainlab.tomo.geometry` of the same dimension.
    method : ``"jacobs"`` (default), ``"siddon"`` or ``"naive"`` (2D only): the voxels as
        piecewise-constant cells, chord lengths times attenuation; ``"joseph"``: the voxel
        values interpolated along the ray (a model of a smooth object; its projection of a
        shifted image varies continuously with the shift).
    subrays : n > 1 traces n x n sub-rays per pixel (n in 2D) at the centres of an even split
        of the pixel and returns -log of their mean intensity (integrated beam, (3.27)); n = 1 is
        the lumped beam through the pixel centre.
    beam : how sub-rays combine.  ``"integrated"`` (default): -log of their mean intensity, the
        physical pixel (3.27).  ``"mean"``: the mean of their line integrals -- its linearisation
        about equal sub-ray paths, a linear operator whose exact adjoint is
        ``backproject(..., subrays=n)``; SART uses it as its system matrix.

    Returns
    -------
    array of shape ``geometry.projection_shape``: (n_angles, rows, cols) or (n_angles, cols).
    """
    if not isinstance(volume, Volume):
        raise TypeError(f"volume must be a grainlab.tomo.Volume, got {type(volume).__name__}")
    vg = vector_geometry(geometry, volume.ndim)
    method = check_method(method, volume.ndim, volume.voxel_size)
    subrays = check_subrays(subrays)
    if beam not in ("integrated", "mean"):
        raise ValueError(f"beam must be 'integrated' or 'mean', got {beam!r}")
    check_source_outside(vg, volume.lower, volume.upper, "volume")
    check_detector_beyond(vg, volume.lower, volume.upper, "volume")
    out, hits = _core.tomo.project_volume(volume.data, list(volume.voxel_size), list(volume.origin), vg,
                                          method, subrays, beam)
    if hits == 0:
        warnings.warn("no ray of the geometry meets the volume: the projections are all zero",
                      GeometryWarning, stacklevel=2)
    return out


def backproject(sinogram, geometry: Geometry, volume_like: Volume, method: str = "jacobs",
                subrays: int = 1) -> Volume:
    """Exact adjoint of the linear :func:`project` -- the lumped beam, or with ``subrays = n``
    the mean of n x n sub-ray line integrals (``beam="mean"``): ``A^T y`` on the grid of
    ``volume_like``.

    ``sinogram`` must have shape ``geometry.projection_shape``; it is used in the dtype of
    ``volume_like``, which the result has as well.  Satisfies <A x, y> = <x, A^T y> to
    round-off (tested).  The result is a :class:`Volume` (it lives on that grid); NumPy takes it
    as its voxel array (``np.asarray``, ``np.vdot``), as it takes :func:`project`'s projections.
    """
    if not isinstance(volume_like, Volume):
        raise TypeError(f"volume_like must be a grainlab.tomo.Volume, got {type(volume_like).__name__}")
    vg = vector_geometry(geometry, volume_like.ndim)
    y = check_projection_data("sinogram", sinogram, vg)
    method = check_method(method, volume_like.ndim, volume_like.voxel_size)
    subrays = check_subrays(subrays)
    check_source_outside(vg, volume_like.lower, volume_like.upper, "volume")
    check_detector_beyond(vg, volume_like.lower, volume_like.upper, "volume")
    y = np.ascontiguousarray(y, dtype=volume_like.dtype)
    data = _core.tomo.backproject_volume(y, list(volume_like.shape), list(volume_like.voxel_size),
                                         list(volume_like.origin), vg, method, subrays)
    return Volume(data, volume_like.voxel_size, volume_like.origin)


def naive_chord(r, alpha, voxel_size: float = 1.0):
    """The closed-form chord (2.19)-(2.22) of a square voxel and its analytic gradient.

    ``r``: distance(s) from the voxel centre to the line (>= 0, length unit); ``alpha``: angle(s)
    of the line to the grid's x axis in **radians** (any value; the square's symmetries fold
    it).  Returns ``(C, dC/dr, dC/dalpha)`` as arrays of the broadcast shape.  C is not
    differentiable at r = r_m, r = r_M and alpha = k pi/4; there the derivative of the branch
    selected by the strict inequalities of (2.19) is returned.  The naive projector sums this
    chord over the voxels along each ray.
    """
    r, alpha = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(alpha))):
        raise ValueError("r and alpha must be finite")
    if np.any(r < 0):
        raise ValueError("r is a distance and must be >= 0")
    h = float(voxel_size)
    if not np.isfinite(h) or h <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size!r}")
    return _core.tomo.chord_2d(np.ascontiguousarray(r), np.ascontiguousarray(alpha), h)
