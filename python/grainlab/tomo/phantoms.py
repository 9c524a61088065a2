"""Analytic phantoms: exact projections and voxel discretisations (thesis sec. 3.3).

Two families of functions, sharing the conventions of :mod:`grainlab.tomo.geometry`:

* **Exact line integrals** of simple shapes (ellipse, ellipsoid, sphere, axis-aligned box,
  ellipse with a linear attenuation) along the rays of any :class:`~grainlab.tomo.geometry.Geometry`
  (``Parallel2D``, ``Fan2D``, ``Parallel3D``, ``ConeBeam3D``, ``VectorGeometry``).  They return an
  array of the geometry's ``projection_shape``.  Eq. (3.21) of the thesis is the parallel-beam
  special case of :func:`ellipse_projection`; here the chord of *any* ray is obtained from the
  ray/quadric intersection, so fan and cone beams are exact too.  Parallel rays are full lines;
  cone (fan) rays are limited to the segment from the source to the pixel (``t`` in
  ``[0, t_max]``), so an object behind the detector or behind the source is clipped correctly.
* **Voxel discretisations** of the same shapes on the volume convention of the package: an array
  of shape ``[z, x]`` (2D) or ``[z, y, x]`` (3D), a scalar or per-axis voxel size ``h`` (per-axis
  given in physical order ``(x, z)`` / ``(x, y, z)``), and ``origin``, the physical position of the
  *centre* of voxel ``[0, 0(, 0)]``; by default the volume is centred on ``O``:
  ``origin_c = -(n_c - 1) / 2 * h_c``.  ``supersample=1`` is the thesis's *sharp* discretisation
  (a voxel gets the attenuation at its centre); ``supersample=k`` averages the values at the
  centres of a ``k x k (x k)`` sub-grid, the *smooth* (partial-volume) discretisation (the thesis
  uses ``k = 10``).

Detector integration (eq. (3.27)): with ``subrays = n > 1`` each pixel is split into ``n``
(2D) or ``n x n`` (3D) sub-pixels; the returned value is ``-log(mean(exp(-P_i)))`` over the
sub-ray line integrals ``P_i`` (*integrated beam*).  ``subrays = 1`` gives the line integral
along the ray through the pixel centre (*lumped beam*, eq. (2.4)).

Lengths are in the user's unit (the unit of the geometry), attenuations in inverse units, so a
projection value is dimensionless.  Angles are in degrees.  Everything is plain NumPy, meant as
the reference ("exact") side of comparisons such as eq. (3.22) (:func:`relative_error`).
"""
from __future__ import annotations

import itertools

import numpy as np

from .geometry import Geometry, stage_rotation

__all__ = [
    "ellipse_projection",
    "linear_ellipse_projection",
    "thesis_linear_attenuation",
    "ellipsoid_projection",
    "sphere_projection",
    "box_projection",
    "ellipse_image",
    "linear_ellipse_image",
    "ellipsoid_volume",
    "sphere_volume",
    "StarGrain",
    "random_star_grain",
    "star_grain_volume",
    "relative_error",
]

# Largest number of voxels evaluated at once by the discretisations (bounds the temporaries).
_CHUNK_VOXELS = 1 << 22


# -- argument checking ---------------------------------------------------------------------------
def _positive(name: str, value) -> float:
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _finite(name: str, value) -> float:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _vector(name: str, value, ndim: int) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (ndim,):
        raise ValueError(f"{name} must have {ndim} components in physical order, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf")
    return v


def _semi_axes(value, ndim: int) -> np.ndarray:
    s = _vector("semi_axes", value, ndim)
    if np.any(s <= 0.0):
        raise ValueError(f"semi-axes must be positive, got {value!r}")
    return s


def _rotation(value, ndim: int) -> np.ndarray:
    if value is None:
        return np.eye(ndim)
    r = np.asarray(value, dtype=np.float64)
    if r.shape != (ndim, ndim) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite {ndim}x{ndim} matrix, got shape {r.shape}")
    if not np.allclose(r.T @ r, np.eye(ndim), rtol=0.0, atol=1e-9):
        raise ValueError("rotation must be orthogonal (it maps the local frame to the sample frame)")
    return r


def _ellipse_rotation(angle_deg) -> np.ndarray:
    """Local -> sample rotation of an ellipse, the stage convention [[c, s], [-s, c]] in (x, z)."""
    return stage_rotation(_finite("angle_deg", angle_deg), 2)


def _check_geometry(geometry, ndims) -> "Geometry":
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry must be a grainlab.tomo.geometry.Geometry, got {type(geometry).__name__}")
    vg = geometry.vectors()
    if vg.ndim not in ndims:
        raise ValueError(f"this phantom needs a {' or '.join(f'{d}D' for d in ndims)} geometry, "
                         f"got a {vg.ndim}D one")
    return vg


# -- rays and detector integration ----------------------------------------------------------------
def _sample_rays(geometry, ndims, subrays):
    """Sample-frame rays ``origin + t * direction`` with their parameter range ``[t_lo, t_hi]``."""
    vg = _check_geometry(geometry, ndims)
    origins, directions, t_max = vg.rays(subrays)
    t_lo = 0.0 if vg.is_cone else -np.inf
    return origins, directions, t_lo, t_max


def _detector_integrate(p: np.ndarray) -> np.ndarray:
    """Combine sub-ray line integrals (last axis) into pixel values, eq. (3.27).

    One sub-ray: the lumped-beam line integral itself.  Several: ``-log(mean(exp(-p)))``,
    evaluated as ``m - log(mean(exp(-(p - m))))`` with ``m = min(p)``, which never underflows
    and returns exactly ``m`` when all sub-rays agree.
    """
    if p.shape[-1] == 1:
        return p[..., 0]
    m = p.min(axis=-1)
    return m - np.log(np.mean(np.exp(-(p - m[..., None])), axis=-1))


def _quadric_chord(origins, directions, t_lo, t_hi, center, rotation, semi):
    """Intersection of rays with the ellipsoid ``|S^-1 R^T (X - center)| <= 1`` (any dimension).

    Returns ``(length, rel_mid)``: the length of the part of each ray inside the body (within
    ``[t_lo, t_hi]``) and the position of that chord's midpoint relative to ``center`` (only
    meaningful where ``length > 0``).  The quadratic is solved about the point of the ray nearest
    to ``center`` so that distant sources do not cost precision.
    """
    rel = origins - center
    t_c = -np.einsum("...i,...i->...", rel, directions)
    perp = rel + t_c[..., None] * directions                 # nearest point, relative to centre
    q = (perp @ rotation) / semi                              # R^T perp, scaled: local unit-ball frame
    e = (directions @ rotation) / semi
    a = np.einsum("...i,...i->...", e, e)                     # > 0: directions are unit vectors
    b = np.einsum("...i,...i->...", q, e)
    c = np.einsum("...i,...i->...", q, q) - 1.0
    disc = b * b - a * c
    hit = disc > 0.0
    root = np.sqrt(np.where(hit, disc, 0.0))
    lo = np.maximum(t_c + (-b - root) / a, t_lo)
    hi = np.minimum(t_c + (-b + root) / a, t_hi)
    length = np.where(hit, np.maximum(hi - lo, 0.0), 0.0)
    rel_mid = perp + (0.5 * (lo + hi) - t_c)[..., None] * directions
    return length, rel_mid


# -- exact projections ----------------------------------------------------------------------------
def ellipse_projection(geometry, a, b, center=(0.0, 0.0), angle_deg=0.0, mu=1.0, subrays=1) -> np.ndarray:
    """Exact projection of a homogeneous ellipse (2D geometries), eq. (3.21) for any ray.

    Parameters
    ----------
    geometry : 2D Geometry (``Parallel2D``, ``Fan2D`` or a 2D ``VectorGeometry``).
    a, b : semi-axes along the ellipse's local x and local z (length unit of the geometry).
    center : ellipse centre ``(x, z)`` in the sample frame.
    angle_deg : rotation of the ellipse in degrees; in ``(x, z)`` coordinates the matrix
        ``[[c, s], [-s, c]]`` (the stage convention of eq. (2.8)) maps local to sample coordinates.
    mu : constant attenuation inside (inverse length unit).
    subrays : sub-rays per pixel; ``> 1`` gives the integrated beam of eq. (3.27).

    Returns the line integrals, shape ``geometry.projection_shape``.  For a parallel beam and an
    ellipse centred on O this is eq. (3.21) with ``alpha = theta + angle_deg`` (``r`` the detector
    coordinate; an off-centre ellipse shifts ``r`` by ``center . (cos theta, sin theta)``).
    """
    semi = _semi_axes((a, b), 2)
    mu = _finite("mu", mu)
    o, d, t_lo, t_hi = _sample_rays(geometry, (2,), subrays)
    length, _ = _quadric_chord(o, d, t_lo, t_hi, _vector("center", center, 2), _ellipse_rotation(angle_deg), semi)
    return _detector_integrate(mu * length)


def linear_ellipse_projection(geometry, a, b, gradient, mu0, center=(0.0, 0.0), angle_deg=0.0,
                              subrays=1) -> np.ndarray:
    """Exact projection of the heterogeneous ellipse of eq. (3.23) (2D geometries).

    Inside the ellipse (same ``a, b, center, angle_deg`` as :func:`ellipse_projection`) the
    attenuation is ``mu(X) = mu0 + gradient . (X - center)``; ``gradient`` is given in sample-frame
    ``(x, z)`` components (inverse length squared), ``mu0`` is the attenuation at the centre.
    Since ``mu`` is linear along a ray, the line integral is exactly the chord length times ``mu``
    at the chord midpoint.  The field is used as given, also where it is negative.

    Use :func:`thesis_linear_attenuation` for the parameters of eq. (3.23)::

        linear_ellipse_projection(geometry, a, a / 2, *thesis_linear_attenuation(a))
    """
    semi = _semi_axes((a, b), 2)
    g = _vector("gradient", gradient, 2)
    mu0 = _finite("mu0", mu0)
    o, d, t_lo, t_hi = _sample_rays(geometry, (2,), subrays)
    length, rel_mid = _quadric_chord(o, d, t_lo, t_hi, _vector("center", center, 2),
                                     _ellipse_rotation(angle_deg), semi)
    return _detector_integrate(length * (mu0 + rel_mid @ g))


def thesis_linear_attenuation(a) -> tuple[np.ndarray, float]:
    """``(gradient, mu0)`` of the thesis's linear field, eq. (3.23), for major semi-axis ``a``.

    ``mu(x, z) = -5/(7a) x + 2/(7a) z + 3/5`` in coordinates centred on the ellipse, i.e.
    ``gradient = (-5/(7a), 2/(7a))`` in ``(x, z)`` and ``mu0 = 3/5``; pass them to
    :func:`linear_ellipse_projection` / :func:`linear_ellipse_image`.
    """
    a = _positive("a", a)
    return np.array([-5.0 / (7.0 * a), 2.0 / (7.0 * a)]), 0.6


def ellipsoid_projection(geometry, semi_axes, center=(0.0, 0.0, 0.0), rotation=None, mu=1.0,
                         subrays=1) -> np.ndarray:
    """Exact projection of a homogeneous ellipsoid (3D geometries).

    Parameters
    ----------
    geometry : 3D Geometry (``Parallel3D``, ``ConeBeam3D`` or a 3D ``VectorGeometry``).
    semi_axes : ``(a, b, c)`` along the ellipsoid's local x, y, z (length unit).
    center : centre ``(x, y, z)`` in the sample frame.
    rotation : 3x3 orthogonal matrix mapping local to sample coordinates (``None``: identity).
    mu : constant attenuation inside (inverse length unit).
    subrays : ``n`` gives ``n x n`` sub-rays per pixel (integrated beam, eq. (3.27)).

    Returns the line integrals, shape ``geometry.projection_shape``.
    """
    semi = _semi_axes(semi_axes, 3)
    mu = _finite("mu", mu)
    o, d, t_lo, t_hi = _sample_rays(geometry, (3,), subrays)
    length, _ = _quadric_chord(o, d, t_lo, t_hi, _vector("center", center, 3), _rotation(rotation, 3), semi)
    return _detector_integrate(mu * length)


def sphere_projection(geometry, radius, center=None, mu=1.0, subrays=1) -> np.ndarray:
    """Exact projection of a homogeneous sphere (3D geometry) or disc (2D geometry).

    ``radius`` in the length unit, ``center`` in physical order (default: O), ``mu`` constant
    attenuation; a ray at distance ``r < radius`` from the centre has ``mu * 2 sqrt(radius^2 - r^2)``
    (clipped to the source-pixel segment for cone rays).
    """
    vg = _check_geometry(geometry, (2, 3))
    nd = vg.ndim
    r = _positive("radius", radius)
    c = np.zeros(nd) if center is None else _vector("center", center, nd)
    mu = _finite("mu", mu)
    o, d, t_lo, t_hi = _sample_rays(vg, (nd,), subrays)
    length, _ = _quadric_chord(o, d, t_lo, t_hi, c, np.eye(nd), np.full(nd, r))
    return _detector_integrate(mu * length)


def box_projection(geometry, lower, upper, mu=1.0, subrays=1) -> np.ndarray:
    """Exact projection of a homogeneous axis-aligned box (2D rectangle or 3D box).

    ``lower`` and ``upper`` are opposite corners in sample-frame physical order (``(x, z)`` or
    ``(x, y, z)``), ``lower < upper`` componentwise; ``mu`` constant attenuation.  The chord is
    found with the slab method (intersection of the per-axis parameter intervals); a ray parallel
    to a face lying exactly in that face's plane counts as inside.
    """
    vg = _check_geometry(geometry, (2, 3))
    nd = vg.ndim
    lo_c = _vector("lower", lower, nd)
    hi_c = _vector("upper", upper, nd)
    if np.any(hi_c <= lo_c):
        raise ValueError(f"need lower < upper componentwise, got {lower!r} and {upper!r}")
    mu = _finite("mu", mu)
    o, d, t_lo, t_hi = _sample_rays(vg, (nd,), subrays)
    moving = d != 0.0
    t1 = np.divide(lo_c - o, d, out=np.zeros_like(o), where=moving)
    t2 = np.divide(hi_c - o, d, out=np.zeros_like(o), where=moving)
    enter = np.where(moving, np.minimum(t1, t2), -np.inf).max(axis=-1)
    leave = np.where(moving, np.maximum(t1, t2), np.inf).min(axis=-1)
    missed = np.any(~moving & ((o < lo_c) | (o > hi_c)), axis=-1)
    # At least one component of a unit direction is non-zero, so ``enter``/``leave`` are finite.
    length = np.maximum(np.minimum(leave, t_hi) - np.maximum(enter, t_lo), 0.0)
    return _detector_integrate(mu * np.where(missed, 0.0, length))


# -- voxel discretisations ------------------------------------------------------------------------
def _grid(shape, voxel_size, origin, ndim):
    """Validated (shape, h, origin); ``h`` and ``origin`` in physical order, ``shape`` in array order."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != ndim or any(s < 1 for s in shape):
        raise ValueError(f"shape must be {ndim} positive sizes in array order "
                         f"({'[z, x]' if ndim == 2 else '[z, y, x]'}), got {shape!r}")
    h = np.atleast_1d(np.asarray(voxel_size, dtype=np.float64))
    if h.size == 1:
        h = np.repeat(h, ndim)
    if h.shape != (ndim,) or not np.all(np.isfinite(h)) or np.any(h <= 0.0):
        raise ValueError(f"voxel_size must be positive, a scalar or {ndim} values in physical order, "
                         f"got {voxel_size!r}")
    n_phys = np.array(shape[::-1], dtype=np.float64)
    org = -(n_phys - 1.0) / 2.0 * h if origin is None else _vector("origin", origin, ndim)
    return shape, h, org


def _discretise(shape, voxel_size, origin, supersample, dtype, ndim, field):
    """Average ``field`` over the ``k**ndim`` sub-voxel centres of every voxel.

    ``field(coords)`` receives the physical coordinates as a list in physical order of arrays
    that broadcast to the (chunk of the) volume and returns the attenuation there.  The volume is
    processed in slabs along the first array axis and sub-offsets are accumulated one at a time,
    so the temporaries stay a few chunks in size whatever ``supersample`` is.
    """
    shape, h, org = _grid(shape, voxel_size, origin, ndim)
    k = int(supersample)
    if k != supersample or k < 1:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    # Physical axis c is array axis ndim - 1 - c; centres as arrays broadcasting over the volume.
    centres = []
    for c in range(ndim):
        axis = ndim - 1 - c
        x = org[c] + h[c] * np.arange(shape[axis], dtype=np.float64)
        centres.append(x.reshape([-1 if ax == axis else 1 for ax in range(ndim)]))
    offsets = ((np.arange(k) + 0.5) / k - 0.5)[:, None] * h[None, :]       # (k, ndim)
    out = np.empty(shape, dtype=dtype)
    slab = max(1, _CHUNK_VOXELS // max(1, int(np.prod(shape[1:]))))
    zc = ndim - 1                                                            # physical index of z
    for start in range(0, shape[0], slab):
        stop = min(shape[0], start + slab)
        base = [x if c != zc else x[start:stop] for c, x in enumerate(centres)]
        acc = np.zeros((stop - start,) + shape[1:], dtype=np.float64)
        for idx in itertools.product(range(k), repeat=ndim):
            acc += field([base[c] + offsets[idx[c], c] for c in range(ndim)])
        if k > 1:
            acc /= k ** ndim
        out[start:stop] = acc
    return out


def _inside_quadric(coords, center, rotation, semi):
    """Boolean ``|S^-1 R^T (X - center)| <= 1`` on broadcastable coordinate arrays."""
    nd = len(coords)
    rel = [coords[j] - center[j] for j in range(nd)]
    q = 0.0
    for i in range(nd):
        u = rel[0] * rotation[0, i]
        for j in range(1, nd):
            u = u + rel[j] * rotation[j, i]
        q = q + (u / semi[i]) ** 2
    return q <= 1.0


def ellipse_image(shape, voxel_size, a, b, center=(0.0, 0.0), angle_deg=0.0, mu=1.0, supersample=1,
                  origin=None, dtype=np.float64) -> np.ndarray:
    """Discretised homogeneous ellipse on a ``[z, x]`` image.

    ``a, b, center, angle_deg, mu`` as in :func:`ellipse_projection`; ``voxel_size`` scalar or
    ``(h_x, h_z)``; ``origin`` the ``(x, z)`` centre of pixel ``[0, 0]`` (default: image centred
    on O).  ``supersample=1``: sharp discretisation, a pixel is ``mu`` if its centre is inside (or
    on) the ellipse, else 0; ``supersample=k``: mean over a ``k x k`` sub-grid of centres
    (smooth / partial-volume discretisation, ``k = 10`` in the thesis).
    """
    semi = _semi_axes((a, b), 2)
    c = _vector("center", center, 2)
    rot = _ellipse_rotation(angle_deg)
    mu = _finite("mu", mu)
    return _discretise(shape, voxel_size, origin, supersample, dtype, 2,
                       lambda x: mu * _inside_quadric(x, c, rot, semi))


def linear_ellipse_image(shape, voxel_size, a, b, gradient, mu0, center=(0.0, 0.0), angle_deg=0.0,
                         supersample=1, origin=None, dtype=np.float64) -> np.ndarray:
    """Discretised heterogeneous ellipse, ``mu = mu0 + gradient . (X - center)`` inside.

    Parameters as in :func:`linear_ellipse_projection` and :func:`ellipse_image`; the field is
    sampled at the pixel centre (``supersample=1``) or averaged over the ``k x k`` sub-pixel
    centres that fall inside the ellipse.
    """
    semi = _semi_axes((a, b), 2)
    g = _vector("gradient", gradient, 2)
    mu0 = _finite("mu0", mu0)
    c = _vector("center", center, 2)
    rot = _ellipse_rotation(angle_deg)

    def field(x):
        mu = mu0 + g[0] * (x[0] - c[0]) + g[1] * (x[1] - c[1])
        return np.where(_inside_quadric(x, c, rot, semi), mu, 0.0)

    return _discretise(shape, voxel_size, origin, supersample, dtype, 2, field)


def ellipsoid_volume(shape, voxel_size, semi_axes, center=(0.0, 0.0, 0.0), rotation=None, mu=1.0,
                     supersample=1, origin=None, dtype=np.float64) -> np.ndarray:
    """Discretised homogeneous ellipsoid on a ``[z, y, x]`` volume.

    ``semi_axes, center, rotation, mu`` as in :func:`ellipsoid_projection`; ``voxel_size`` scalar
    or ``(h_x, h_y, h_z)``; ``origin`` the ``(x, y, z)`` centre of voxel ``[0, 0, 0]`` (default:
    volume centred on O).  ``supersample=1`` is the sharp discretisation, ``k`` the mean over a
    ``k x k x k`` sub-grid.
    """
    semi = _semi_axes(semi_axes, 3)
    c = _vector("center", center, 3)
    rot = _rotation(rotation, 3)
    mu = _finite("mu", mu)
    return _discretise(shape, voxel_size, origin, supersample, dtype, 3,
                       lambda x: mu * _inside_quadric(x, c, rot, semi))


def sphere_volume(shape, voxel_size, radius, center=None, mu=1.0, supersample=1, origin=None,
                  dtype=np.float64) -> np.ndarray:
    """Discretised homogeneous sphere (``[z, y, x]`` shape) or disc (``[z, x]`` shape).

    The dimension follows ``len(shape)``; ``center`` in physical order (default: O); other
    parameters as in :func:`ellipsoid_volume`.
    """
    nd = len(tuple(shape))
    if nd not in (2, 3):
        raise ValueError(f"shape must be [z, x] or [z, y, x], got {shape!r}")
    r = _positive("radius", radius)
    c = np.zeros(nd) if center is None else _vector("center", center, nd)
    mu = _finite("mu", mu)
    semi = np.full(nd, r)
    rot = np.eye(nd)
    return _discretise(shape, voxel_size, origin, supersample, dtype, nd,
                       lambda x: mu * _inside_quadric(x, c, rot, semi))


# -- error measure --------------------------------------------------------------------------------
class StarGrain:
    """An irregular, star-shaped grain: surface radius
    r(n) = radius * (1 + sum_j a_j P_{l_j}(n . m_j)) about its centre, n a unit direction,
    P_l the Legendre polynomials (degrees 2-4 give sand-like lumps), m_j unit axes; attenuation
    mu * (1 + g . (x - centre) / radius), a linear internal gradient (texture that makes
    rotations observable even for round grains, like the thesis's linear-attenuation ellipse).

    The shape is star-shaped as long as sum |a_j| < 1.  All lengths in the volume's unit.
    """

    def __init__(self, center, radius, axes, degrees, amplitudes, gradient=(0.0, 0.0, 0.0), mu=1.0):
        self.center = _vector("center", center, 3)
        self.radius = _positive("radius", radius)
        self.axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
        self.axes /= np.linalg.norm(self.axes, axis=1, keepdims=True)
        self.degrees = np.asarray(degrees, dtype=np.int64).ravel()
        self.amplitudes = np.asarray(amplitudes, dtype=np.float64).ravel()
        if not (self.axes.shape[0] == self.degrees.size == self.amplitudes.size):
            raise ValueError("axes, degrees and amplitudes must have one entry per lobe")
        if np.abs(self.amplitudes).sum() >= 1.0:
            raise ValueError("sum |amplitudes| must be < 1 for a star-shaped grain")
        self.gradient = _vector("gradient", gradient, 3)
        self.mu = _finite("mu", mu)

    @property
    def max_radius(self) -> float:
        return self.radius * (1.0 + np.abs(self.amplitudes).sum())

    def field(self, coords, center=None, rotation=None):
        """Attenuation at broadcastable physical coordinates ``coords = [x, y, z]``, for the grain
        moved to ``center`` and rotated by ``rotation`` (reference pose by default)."""
        c = self.center if center is None else _vector("center", center, 3)
        rot = np.eye(3) if rotation is None else _rotation(rotation, 3)
        rel = [coords[j] - c[j] for j in range(3)]
        # back to the reference frame: X = R^T (x - c)
        ref = [rel[0] * rot[0, i] + rel[1] * rot[1, i] + rel[2] * rot[2, i] for i in range(3)]
        dist = np.sqrt(ref[0] ** 2 + ref[1] ** 2 + ref[2] ** 2)
        safe = np.where(dist > 0, dist, 1.0)
        shape = 1.0
        for m, deg, amp in zip(self.axes, self.degrees, self.amplitudes):
            cosang = (ref[0] * m[0] + ref[1] * m[1] + ref[2] * m[2]) / safe
            shape = shape + amp * np.polynomial.legendre.legval(cosang, np.eye(int(deg) + 1)[int(deg)])
        inside = dist <= self.radius * shape
        texture = 1.0 + (ref[0] * self.gradient[0] + ref[1] * self.gradient[1] + ref[2] * self.gradient[2]) / self.radius
        return self.mu * inside * texture


def random_star_grain(rng, center, radius, lobes: int = 6, amplitude: float = 0.12, gradient: float = 0.2,
                      mu=(0.8, 1.2)) -> StarGrain:
    """A random :class:`StarGrain`: ``lobes`` Legendre lobes of degree 2-4 about random axes with
    amplitudes uniform in +-amplitude, a gradient of random direction and size ``gradient``,
    mu uniform in the ``mu`` range."""
    axes = rng.normal(size=(lobes, 3))
    g = rng.normal(size=3)
    return StarGrain(center, radius, axes, rng.integers(2, 5, lobes), rng.uniform(-amplitude, amplitude, lobes),
                     gradient * g / np.linalg.norm(g), rng.uniform(*mu))


def star_grain_volume(shape, voxel_size, grain: StarGrain, center=None, rotation=None, supersample=1, origin=None,
                      dtype=np.float64) -> np.ndarray:
    """Discretised :class:`StarGrain` (moved to ``center``, rotated by ``rotation``) on a
    ``[z, y, x]`` volume; other parameters as in :func:`ellipsoid_volume`."""
    if not isinstance(grain, StarGrain):
        raise TypeError(f"grain must be a StarGrain, got {type(grain).__name__}")
    return _discretise(shape, voxel_size, origin, supersample, dtype, 3,
                       lambda x: grain.field(x, center, rotation))


def relative_error(p_exact, p_model) -> float:
    """Relative discretisation error of eq. (3.22).

    ``sqrt( sum (P_ex - P)^2 / sum P_ex^2 )`` over all angles and pixels; both arrays must have
    the same shape and ``p_exact`` must not be identically zero.
    """
    pe = np.asarray(p_exact, dtype=np.float64)
    pm = np.asarray(p_model, dtype=np.float64)
    if pe.shape != pm.shape:
        raise ValueError(f"shapes differ: {pe.shape} and {pm.shape}")
    denom = float(np.sum(pe * pe))
    if not denom > 0.0:
        raise ValueError("p_exact is identically zero (or not finite): the relative error is undefined")
    return float(np.sqrt(np.sum((pe - pm) ** 2) / denom))
