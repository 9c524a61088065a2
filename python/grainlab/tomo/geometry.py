"""Acquisition geometries in the thesis frame (sec. 2.3, Figs. 2.3-2.4).

Conventions (one set, used everywhere in grainlab):

* Lab frame ``(O, e_x, e_y, e_z)``: ``e_z`` is the beam direction (normal to the detector,
  pointing from source to detector), ``e_y`` the ascending rotation axis, ``e_x = e_y x e_z``.
  ``O`` lies on the rotation axis; for cone beam it is the foot of the normal from the source
  to the detector.
* The stage rotates the sample by ``R_theta`` about ``e_y`` (2.8).  A sample point ``X`` sits
  at ``R_theta X`` in the lab, so lab quantities are brought into the *sample frame* (the frame
  in which volumes and grains are fixed) by ``R_theta^T``.  All ray tracing is done in the
  sample frame.
* Every point or vector is given in physical order ``(x, y, z)`` in 3D and ``(x, z)`` in 2D
  (the Oxz plane).  Only array *shapes* are reversed: volumes are ``[z, y, x]`` in 3D and
  ``[z, x]`` in 2D.
* Projections have shape ``(n_angles, rows, cols)`` in 3D and ``(n_angles, cols)`` in 2D; at
  ``theta = 0`` columns run along ``e_x`` and rows along ``e_y``.  Pixel ``(i, j)`` is centred
  at ``((j - (cols-1)/2) * pixel_x + offset_x, (i - (rows-1)/2) * pixel_y + offset_y)`` on the
  detector.
* Lengths are in the user's unit (mm, or voxels when voxel_size = 1); angles are degrees at
  the API and radians inside.

Every ideal geometry converts to a :class:`VectorGeometry`: per-angle source (or ray direction),
detector centre and detector pixel steps, in the sample frame.  That is what the C++ kernels
consume, and users with calibrated, non-ideal set-ups build one directly (the formulation of
sec. 2.3 does not need an ideal geometry).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.special import cosdg, sindg

__all__ = [
    "Geometry",
    "Parallel2D",
    "Fan2D",
    "Parallel3D",
    "ConeBeam3D",
    "VectorGeometry",
    "stage_rotation",
]


def stage_rotation(theta_deg, ndim: int = 3) -> np.ndarray:
    """Rotation tensor R_theta of the stage about e_y, eq. (2.8).

    Returns an array of shape (n, 3, 3) (or (n, 2, 2) acting on (x, z) when ``ndim == 2``)
    for an array of angles in degrees, or a single matrix for a scalar angle.
    """
    # cos/sin in degrees are exact at multiples of 90 degrees, so ideal geometries at 0/90/180/270
    # have rays exactly parallel to voxel faces (cos(pi/2) in radians is 6e-17, not 0).
    th = np.asarray(theta_deg, dtype=np.float64)
    c, s = cosdg(th) + 0.0, sindg(th) + 0.0  # + 0.0 turns -0.0 into 0.0
    if ndim == 3:
        z, o = np.zeros_like(c), np.ones_like(c)
        r = np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)
    elif ndim == 2:
        r = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)
    else:
        raise ValueError(f"ndim must be 2 or 3, got {ndim}")
    return r


def _as_angles(angles) -> np.ndarray:
    a = np.atleast_1d(np.asarray(angles, dtype=np.float64))
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"angles must be a non-empty 1-D sequence of degrees, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("angles contain NaN or inf")
    return a


def _positive(name: str, value) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _pixel_pair(pixel_size) -> tuple[float, float]:
    """(pixel_x, pixel_y) from a scalar or a pair given as (pixel_x, pixel_y)."""
    p = np.atleast_1d(np.asarray(pixel_size, dtype=np.float64))
    if p.size == 1:
        p = np.repeat(p, 2)
    if p.shape != (2,):
        raise ValueError(f"pixel_size must be a scalar or (pixel_x, pixel_y), got {pixel_size!r}")
    return _positive("pixel_size", p[0]), _positive("pixel_size", p[1])


def _det_count(name: str, n) -> int:
    if int(n) != n or int(n) < 1:
        raise ValueError(f"{name} must be a positive integer (a zero-size detector has no pixels), got {n!r}")
    return int(n)


class Geometry:
    """Common interface of all geometries."""

    ndim: int

    @property
    def n_angles(self) -> int:
        return self.vectors().n_angles

    @property
    def projection_shape(self) -> tuple[int, ...]:
        return self.vectors().projection_shape

    def vectors(self) -> "VectorGeometry":
        """The per-angle sample-frame vectors (computed once; geometries are immutable)."""
        cached = self.__dict__.get("_vectors")
        if cached is None:
            cached = self._make_vectors()
            object.__setattr__(self, "_vectors", cached)
        return cached

    def _make_vectors(self) -> "VectorGeometry":  # pragma: no cover - abstract
        raise NotImplementedError

    def rays(self, subrays: int = 1):
        """Sample-frame rays through the pixel centres (or n x n sub-pixel centres).

        Returns ``(origins, directions, t_max)``: ``origins`` and unit ``directions`` of shape
        ``projection_shape + (s, ndim)`` with ``s = subrays**(ndim-1)`` sub-rays per pixel, and
        ``t_max`` of shape ``projection_shape + (s,)``: the ray is ``origin + t * direction``
        for ``t`` in ``(-inf, inf)`` (parallel) or ``[0, t_max]`` (cone: source to pixel).
        Intended for reference computations (analytic phantoms, tests), not for speed.
        """
        return self.vectors().rays(subrays)


@dataclass(frozen=True)
class VectorGeometry(Geometry):
    """General per-angle geometry in the sample frame.

    Parameters
    ----------
    det_center : (n_angles, ndim) detector centre (the point between the central pixels,
        offsets included).
    det_u : (n_angles, ndim) step from one pixel column to the next (its length is the column
        pitch).
    det_v : (n_angles, 3) step from one pixel row to the next (3D only).
    detector_shape : (rows, cols) in 3D, (cols,) in 2D.
    source : (n_angles, ndim) X-ray source (cone/fan beam), or
    ray_direction : (n_angles, ndim) beam direction (parallel beam); exactly one of the two.

    Pixel ``(i, j)`` is at ``det_center + (j - (cols-1)/2) det_u + (i - (rows-1)/2) det_v``.
    """

    det_center: np.ndarray
    det_u: np.ndarray
    detector_shape: tuple
    det_v: np.ndarray | None = None
    source: np.ndarray | None = None
    ray_direction: np.ndarray | None = None
    ndim: int = field(init=False)

    def __post_init__(self):
        dc = np.ascontiguousarray(self.det_center, dtype=np.float64)
        if dc.ndim != 2 or dc.shape[1] not in (2, 3) or dc.shape[0] == 0:
            raise ValueError(f"det_center must have shape (n_angles, 2 or 3), got {dc.shape}")
        n, d = dc.shape
        object.__setattr__(self, "ndim", d)

        def arr(name, value):
            a = np.ascontiguousarray(value, dtype=np.float64)
            if a.shape != (n, d):
                raise ValueError(f"{name} must have shape {(n, d)}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} contains NaN or inf")
            return a

        object.__setattr__(self, "det_center", arr("det_center", dc))
        object.__setattr__(self, "det_u", arr("det_u", self.det_u))
        if (self.source is None) == (self.ray_direction is None):
            raise ValueError("give exactly one of source (cone/fan beam) or ray_direction (parallel beam)")
        if self.source is not None:
            object.__setattr__(self, "source", arr("source", self.source))
        else:
            rd = arr("ray_direction", self.ray_direction)
            norm = np.linalg.norm(rd, axis=1)
            if np.any(norm == 0):
                raise ValueError("ray_direction has a zero vector")
            object.__setattr__(self, "ray_direction", rd / norm[:, None])
        shape = tuple(int(s) for s in np.atleast_1d(self.detector_shape))
        if d == 3:
            if len(shape) != 2:
                raise ValueError(f"3D detector_shape must be (rows, cols), got {self.detector_shape!r}")
            if self.det_v is None:
                raise ValueError("3D geometries need det_v (the row step)")
            object.__setattr__(self, "det_v", arr("det_v", self.det_v))
        else:
            if len(shape) != 1:
                raise ValueError(f"2D detector_shape must be (cols,), got {self.detector_shape!r}")
            if self.det_v is not None:
                raise ValueError("2D geometries have no det_v")
        for s in shape:
            _det_count("detector size", s)
        object.__setattr__(self, "detector_shape", shape)
        # Singular geometry: the detector must span a line/plane that the rays cross.
        if d == 3:
            normal = np.cross(self.det_u, self.det_v)
        else:
            normal = np.stack([-self.det_u[:, 1], self.det_u[:, 0]], axis=1)
        nn = np.linalg.norm(normal, axis=1)
        if np.any(nn <= 1e-12 * np.linalg.norm(self.det_u, axis=1) ** (d - 1)):
            raise ValueError("singular geometry: detector axes are zero or parallel")
        if self.ray_direction is not None:
            cosang = np.abs(np.einsum("ad,ad->a", normal, self.ray_direction)) / nn
            if np.any(cosang < 1e-9):
                raise ValueError("singular geometry: the beam is parallel to the detector")
        else:
            dist = np.einsum("ad,ad->a", normal, self.det_center - self.source) / nn
            if np.any(np.abs(dist) < 1e-12 * np.linalg.norm(self.det_u, axis=1)):
                raise ValueError("singular geometry: the source lies on the detector")

    # -- Geometry interface -------------------------------------------------------------
    def vectors(self) -> "VectorGeometry":
        return self

    @property
    def n_angles(self) -> int:
        return self.det_center.shape[0]

    @property
    def is_cone(self) -> bool:
        return self.source is not None

    @property
    def projection_shape(self) -> tuple[int, ...]:
        return (self.n_angles,) + self.detector_shape

    @classmethod
    def from_lab_frame(cls, angles, det_center, det_u, detector_shape, det_v=None,
                       source=None, ray_direction=None) -> "VectorGeometry":
        """Build from lab-frame vectors (single vectors or one per angle) and stage angles.

        Applies ``R_theta^T`` (2.8) so that the result is in the sample frame.
        """
        a = _as_angles(angles)
        d = np.asarray(det_center).shape[-1]
        rt = np.swapaxes(stage_rotation(a, d), -1, -2)

        def to_sample(v):
            if v is None:
                return None
            v = np.broadcast_to(np.asarray(v, dtype=np.float64), (a.size, d))
            return np.einsum("aij,aj->ai", rt, v)

        return cls(det_center=to_sample(det_center), det_u=to_sample(det_u),
                   det_v=to_sample(det_v), detector_shape=detector_shape,
                   source=to_sample(source), ray_direction=to_sample(ray_direction))

    def select(self, indices) -> "VectorGeometry":
        """The geometry restricted to the angles ``indices`` (ordered subsets, chunked scans)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == 0 or idx.min() < -self.n_angles or idx.max() >= self.n_angles:
            raise ValueError(f"angle indices must select at least one of the {self.n_angles} angles")
        pick = (lambda a: None if a is None else a[idx])
        return VectorGeometry(det_center=self.det_center[idx], det_u=self.det_u[idx], det_v=pick(self.det_v),
                              detector_shape=self.detector_shape, source=pick(self.source),
                              ray_direction=pick(self.ray_direction))

    def pixel_positions(self, subrays: int = 1) -> np.ndarray:
        """Sample-frame positions of pixel (or sub-pixel) centres.

        Shape ``projection_shape + (s, ndim)`` with ``s = subrays**(ndim-1)``; sub-pixels sit
        at the centres of an n x n split of the pixel (midpoint rule).
        """
        n = int(subrays)
        if n < 1:
            raise ValueError(f"subrays must be >= 1, got {subrays!r}")
        sub = (np.arange(n) + 0.5) / n - 0.5
        cols = self.detector_shape[-1]
        jj = np.arange(cols) - (cols - 1) / 2.0
        if self.ndim == 2:
            x = jj[:, None] + sub[None, :]  # (cols, s)
            return self.det_center[:, None, None, :] + x[None, :, :, None] * self.det_u[:, None, None, :]
        rows = self.detector_shape[0]
        ii = np.arange(rows) - (rows - 1) / 2.0
        sv, su = np.meshgrid(sub, sub, indexing="ij")
        x = jj[None, :, None] + su.ravel()[None, None, :]          # (1, cols, s)
        y = ii[:, None, None] + sv.ravel()[None, None, :]          # (rows, 1, s)
        x, y = np.broadcast_arrays(x, y)
        return (self.det_center[:, None, None, None, :]
                + x[None, ..., None] * self.det_u[:, None, None, None, :]
                + y[None, ..., None] * self.det_v[:, None, None, None, :])

    def rays(self, subrays: int = 1):
        p = self.pixel_positions(subrays)
        extra = (1,) * (p.ndim - 2)
        if self.is_cone:
            a = self.source.reshape((self.n_angles,) + extra + (self.ndim,))
            v = p - a
            t_max = np.linalg.norm(v, axis=-1)
            origins = np.broadcast_to(a, p.shape).copy()
            return origins, v / t_max[..., None], t_max
        d = np.broadcast_to(self.ray_direction.reshape((self.n_angles,) + extra + (self.ndim,)), p.shape)
        return p.copy(), d.copy(), np.full(p.shape[:-1], np.inf)


def _ideal(angles, ndim, det_center_lab, det_u_lab, det_v_lab, shape, source_lab=None, direction_lab=None):
    return VectorGeometry.from_lab_frame(angles, det_center_lab, det_u_lab, shape, det_v=det_v_lab,
                                         source=source_lab, ray_direction=direction_lab)


@dataclass(frozen=True)
class Parallel2D(Geometry):
    """Parallel beam in the Oxz plane: ``n_det`` pixels of ``pixel_size`` along e_x at theta = 0."""

    pixel_size: float
    n_det: int
    angles: np.ndarray
    offset: float = 0.0
    ndim: int = field(default=2, init=False)

    def __post_init__(self):
        object.__setattr__(self, "pixel_size", _positive("pixel_size", self.pixel_size))
        object.__setattr__(self, "n_det", _det_count("n_det", self.n_det))
        object.__setattr__(self, "angles", _as_angles(self.angles))

    def _make_vectors(self) -> VectorGeometry:
        return _ideal(self.angles, 2, (self.offset, 0.0), (self.pixel_size, 0.0), None, (self.n_det,),
                      direction_lab=(0.0, 1.0))


@dataclass(frozen=True)
class Fan2D(Geometry):
    """Fan beam in the Oxz plane: source at (0, -source_origin), flat detector at
    z = source_detector - source_origin (lengths in the user's unit, pixel_size on the detector)."""

    source_origin: float
    source_detector: float
    pixel_size: float
    n_det: int
    angles: np.ndarray
    offset: float = 0.0
    ndim: int = field(default=2, init=False)

    def __post_init__(self):
        for name in ("source_origin", "source_detector", "pixel_size"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.source_detector <= self.source_origin:
            raise ValueError("source_detector must exceed source_origin (the detector lies beyond the axis)")
        object.__setattr__(self, "n_det", _det_count("n_det", self.n_det))
        object.__setattr__(self, "angles", _as_angles(self.angles))

    @property
    def magnification(self) -> float:
        return self.source_detector / self.source_origin

    def _make_vectors(self) -> VectorGeometry:
        return _ideal(self.angles, 2, (self.offset, self.source_detector - self.source_origin),
                      (self.pixel_size, 0.0), None, (self.n_det,), source_lab=(0.0, -self.source_origin))


@dataclass(frozen=True)
class Parallel3D(Geometry):
    """Parallel beam (synchrotron): detector of ``detector_shape = (rows, cols)`` pixels."""

    pixel_size: float | tuple
    detector_shape: tuple
    angles: np.ndarray
    offset: tuple = (0.0, 0.0)
    ndim: int = field(default=3, init=False)

    def __post_init__(self):
        object.__setattr__(self, "pixel_size", _pixel_pair(self.pixel_size))
        rows, cols = (_det_count("detector rows/cols", s) for s in self.detector_shape)
        object.__setattr__(self, "detector_shape", (rows, cols))
        object.__setattr__(self, "angles", _as_angles(self.angles))
        object.__setattr__(self, "offset", tuple(float(o) for o in self.offset))

    def _make_vectors(self) -> VectorGeometry:
        px, py = self.pixel_size
        return _ideal(self.angles, 3, (self.offset[0], self.offset[1], 0.0), (px, 0.0, 0.0), (0.0, py, 0.0),
                      self.detector_shape, direction_lab=(0.0, 0.0, 1.0))


@dataclass(frozen=True)
class ConeBeam3D(Geometry):
    """Cone beam (laboratory source) of sec. 2.3: source at (0, 0, -source_origin), flat
    detector normal to e_z at z = source_detector - source_origin; pixel size on the detector.
    The sec. 2.8 set-up is ``ConeBeam3D(1385.46, 1567.04, 0.127, ...)`` in mm."""

    source_origin: float
    source_detector: float
    pixel_size: float | tuple
    detector_shape: tuple
    angles: np.ndarray
    offset: tuple = (0.0, 0.0)
    ndim: int = field(default=3, init=False)

    def __post_init__(self):
        for name in ("source_origin", "source_detector"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.source_detector <= self.source_origin:
            raise ValueError("source_detector must exceed source_origin (the detector lies beyond the axis)")
        object.__setattr__(self, "pixel_size", _pixel_pair(self.pixel_size))
        rows, cols = (_det_count("detector rows/cols", s) for s in self.detector_shape)
        object.__setattr__(self, "detector_shape", (rows, cols))
        object.__setattr__(self, "angles", _as_angles(self.angles))
        object.__setattr__(self, "offset", tuple(float(o) for o in self.offset))

    @property
    def magnification(self) -> float:
        return self.source_detector / self.source_origin

    def _make_vectors(self) -> VectorGeometry:
        px, py = self.pixel_size
        return _ideal(self.angles, 3, (self.offset[0], self.offset[1], self.source_detector - self.source_origin),
                      (px, 0.0, 0.0), (0.0, py, 0.0), self.detector_shape,
                      source_lab=(0.0, 0.0, -self.source_origin))
