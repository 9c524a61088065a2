"""Synthetic scanner: the stand-in for a real experiment (thesis sec. 2.8).

A :class:`Sample` is a set of *analytic* bodies -- :class:`Ellipsoid` grains, irregular
:class:`~grainlab.tomo.phantoms.StarGrain` grains and a :class:`Tube` container -- moved
exactly (a grain moved by (u, w) is the same shape at a new centre and orientation; nothing is
resampled).  A :class:`Scanner` turns a sample into radiographs that are **not** made by the
D-DPC voxel model:

* ellipsoids and tubes: exact line integrals (ray/quadric intersections, any geometry);
* star grains (no closed form): a voxelisation ``fine`` times finer than the reconstruction
  grid, in the grain's moved pose, projected by the chord model;

each along ``subrays x subrays`` sub-rays per pixel, summed over bodies per sub-ray and
combined as a detected intensity (integrated beam, eq. (3.27)).  Then Beer-Lambert with a
photon count ``i0`` per pixel, a slow drift of the source intensity and of the effective
attenuation (the gray-level a, b of (2.42)), photon (Poisson) noise or the thesis's detector
model (3.16), a dark current, and flat / dark fields averaged over a few frames.
:func:`flat_field_correct` turns radiographs back into projections ``-log((I - D) / (F - D))``.

Lengths are the geometry's unit (mm for the sec. 2.8 set-up), attenuations their inverse.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from .. import _core
from .geometry import ConeBeam3D, Geometry, VectorGeometry
from .phantoms import StarGrain, _discretise, _inside_quadric, _quadric_chord, random_star_grain
from .preprocess import line_integrals_from_counts
from .projector import project
from .volume import Volume

__all__ = ["Ellipsoid", "Tube", "Sample", "Scanner", "Radiographs", "flat_field_correct", "syringe",
           "ellipsoid_pack", "thesis_geometry", "sub_geometry"]

# Rays (sub-rays) processed at once by the analytic integrals; bounds the temporaries.
_CHUNK_RAYS = 1 << 20


def _rotation_matrix(rotvec) -> np.ndarray:
    w = np.asarray(rotvec, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(w)):
        raise ValueError("rotation vector contains NaN or inf")
    return Rotation.from_rotvec(w).as_matrix()


def _moved_pose(center, rotation, translation, rotvec, about):
    """Pose of a body after x -> R (x - about) + about + translation (about = own centre if None)."""
    r = _rotation_matrix(rotvec if rotvec is not None else np.zeros(3))
    t = np.asarray(translation, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(t)):
        raise ValueError("translation contains NaN or inf")
    p = center if about is None else np.asarray(about, dtype=np.float64).reshape(3)
    return r @ (center - p) + p + t, r @ rotation


# -- bodies ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes along the columns of ``rotation`` (local -> sample).

    Attenuation mu (1 + g . xi + xi^T H xi) at local coordinates xi = R^T (x - center):
    homogeneous by default; ``gradient`` g (1/length) and the symmetric ``curvature`` H
    (1/length^2) give a grain internal texture that turns with it, so that its rotation is
    visible even where its shape is nearly symmetric.  Line integrals stay closed-form: on a
    chord of length L with midpoint m (relative to the centre, sample frame) and direction d,
    the integral is mu [L (1 + g_s . m + m^T H_s m) + L^3 / 12 d^T H_s d], g_s = R g,
    H_s = R H R^T.
    """

    center: np.ndarray
    semi_axes: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    mu: float = 1.0
    gradient: np.ndarray | None = None
    curvature: np.ndarray | None = None

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64).reshape(3))
        semi = np.asarray(self.semi_axes, dtype=np.float64).reshape(3)
        if not np.all(semi > 0) or not np.all(np.isfinite(semi)):
            raise ValueError(f"ellipsoid semi-axes must be positive, got {semi}")
        object.__setattr__(self, "semi_axes", semi)
        rot = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9):
            raise ValueError("ellipsoid rotation must be orthogonal")
        object.__setattr__(self, "rotation", rot)
        g = np.zeros(3) if self.gradient is None else np.asarray(self.gradient, dtype=np.float64).reshape(3)
        h = np.zeros((3, 3)) if self.curvature is None else np.asarray(self.curvature, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(h))):
            raise ValueError("ellipsoid gradient and curvature must be finite")
        if not np.allclose(h, h.T, rtol=0, atol=1e-12 * max(np.abs(h).max(), 1e-300)):
            raise ValueError("ellipsoid curvature must be a symmetric 3 x 3 matrix")
        # xi = S eta with |eta| <= 1: 1 + g.xi + xi^T H xi >= 1 - |S g| - ||S H S||_2
        sg = np.linalg.norm(semi * g)
        shs = np.abs(np.linalg.eigvalsh(semi[:, None] * h * semi[None, :])).max()
        if sg + shs >= 1.0:
            raise ValueError(f"ellipsoid texture makes the attenuation negative inside "
                             f"(|S g| + ||S H S|| = {sg + shs:.3g} >= 1)")
        object.__setattr__(self, "gradient", g)
        object.__setattr__(self, "curvature", h)

    @property
    def textured(self) -> bool:
        return bool(np.any(self.gradient) or np.any(self.curvature))

    @property
    def bounding_radius(self) -> float:
        return float(self.semi_axes.max())

    @property
    def volume(self) -> float:
        return float(4.0 / 3.0 * np.pi * np.prod(self.semi_axes))

    def half_extents(self, frame=None) -> np.ndarray:
        """Half-widths of the ellipsoid along the axes of ``frame`` (columns; default the sample
        axes): sqrt(sum_k (M_ik s_k)^2) with M = frame^T rotation."""
        m = self.rotation if frame is None else np.asarray(frame).T @ self.rotation
        return np.sqrt(((m * self.semi_axes[None, :]) ** 2).sum(axis=1))

    def moved(self, translation, rotvec=None, about=None) -> "Ellipsoid":
        c, r = _moved_pose(self.center, self.rotation, translation, rotvec, about)
        return replace(self, center=c, rotation=r)

    def line_integrals(self, origins, directions, t_lo, t_hi) -> np.ndarray:
        length, mid = _quadric_chord(origins, directions, t_lo, t_hi, self.center, self.rotation, self.semi_axes)
        if not self.textured:
            return self.mu * length
        g_s = self.rotation @ self.gradient
        h_s = self.rotation @ self.curvature @ self.rotation.T
        inner = 1.0 + mid @ g_s + np.einsum("...i,ij,...j->...", mid, h_s, mid)
        along = np.einsum("...i,ij,...j->...", directions, h_s, directions)
        return self.mu * (length * inner + length ** 3 / 12.0 * along)

    def field(self, coords) -> np.ndarray:
        inside = _inside_quadric(coords, self.center, self.rotation, self.semi_axes)
        if not self.textured:
            return self.mu * inside
        # local coordinates xi_i = sum_j (x_j - c_j) R_ji
        rel = [coords[j] - self.center[j] for j in range(3)]
        xi = [sum(rel[j] * self.rotation[j, i] for j in range(3)) for i in range(3)]
        value = 1.0 + sum(self.gradient[i] * xi[i] for i in range(3))
        for i in range(3):
            for j in range(3):
                value = value + self.curvature[i, j] * xi[i] * xi[j]
        return self.mu * inside * value


def _cylinder_interval(o, d, radius, half_height):
    """Ray parameters [lo, hi] inside x^2 + z^2 <= r^2, |y| <= h/2 (local frame); lo > hi: miss."""
    a = d[..., 0] ** 2 + d[..., 2] ** 2
    # about the point nearest the axis, for precision with distant sources
    safe = np.where(a > 0, a, 1.0)
    t_c = -(o[..., 0] * d[..., 0] + o[..., 2] * d[..., 2]) / safe
    px = o[..., 0] + t_c * d[..., 0]
    pz = o[..., 2] + t_c * d[..., 2]
    disc = radius ** 2 - px ** 2 - pz ** 2
    half = np.sqrt(np.maximum(disc, 0.0) / safe)
    big = np.inf
    lo = np.where(a > 0, np.where(disc > 0, t_c - half, big), np.where(o[..., 0] ** 2 + o[..., 2] ** 2 < radius ** 2, -big, big))
    hi = np.where(a > 0, np.where(disc > 0, t_c + half, -big), np.where(o[..., 0] ** 2 + o[..., 2] ** 2 < radius ** 2, big, -big))
    dy = d[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half_height - o[..., 1]) / dy
        t2 = (half_height - o[..., 1]) / dy
    inside_slab = np.abs(o[..., 1]) <= half_height
    ylo = np.where(dy != 0, np.minimum(t1, t2), np.where(inside_slab, -big, big))
    yhi = np.where(dy != 0, np.maximum(t1, t2), np.where(inside_slab, big, -big))
    return np.maximum(lo, ylo), np.minimum(hi, yhi)


@dataclass(frozen=True)
class Tube:
    """A cylindrical container wall (e.g. the sec. 2.8 polypropylene syringe): the solid between
    radii ``inner`` and ``outer`` about the local e_y axis, ``height`` long, with a bottom of
    thickness ``bottom`` (0: open tube).  ``rotation`` maps local to sample axes."""

    center: np.ndarray
    inner: float
    outer: float
    height: float
    mu: float
    bottom: float = 0.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))
        if not (0 < self.inner < self.outer) or not self.height > 0 or not (0 <= self.bottom < self.height):
            raise ValueError("tube needs 0 < inner < outer, height > 0 and 0 <= bottom < height")

    @property
    def bounding_radius(self) -> float:
        return float(np.hypot(self.outer, self.height / 2))

    def moved(self, translation, rotvec=None, about=None) -> "Tube":
        c, r = _moved_pose(self.center, self.rotation, translation, rotvec, about)
        return replace(self, center=c, rotation=r)

    def _local(self, o, d):
        return (o - self.center) @ self.rotation, d @ self.rotation

    def line_integrals(self, origins, directions, t_lo, t_hi) -> np.ndarray:
        o, d = self._local(origins, directions)
        h2 = self.height / 2

        def chord(radius, y_shift, half):
            lo, hi = _cylinder_interval(o - np.array([0.0, y_shift, 0.0]), d, radius, half)
            return np.maximum(np.minimum(hi, t_hi) - np.maximum(lo, t_lo), 0.0)

        outer = chord(self.outer, 0.0, h2)
        # the cavity: inner radius, from the top of the bottom plate to the top of the tube
        cavity = chord(self.inner, self.bottom / 2, h2 - self.bottom / 2)
        return self.mu * (outer - cavity)

    def field(self, coords) -> np.ndarray:
        rel = [coords[j] - self.center[j] for j in range(3)]
        loc = [rel[0] * self.rotation[0, i] + rel[1] * self.rotation[1, i] + rel[2] * self.rotation[2, i]
               for i in range(3)]
        r2 = loc[0] ** 2 + loc[2] ** 2
        h2 = self.height / 2
        in_outer = (r2 <= self.outer ** 2) & (np.abs(loc[1]) <= h2)
        in_cavity = (r2 < self.inner ** 2) & (loc[1] > -h2 + self.bottom) & (loc[1] <= h2)
        return self.mu * (in_outer & ~in_cavity)


@dataclass(frozen=True)
class StarBody:
    """A :class:`StarGrain` in a pose (centre, rotation): no closed-form projection, so it is
    projected through a voxelisation ``fine`` times finer than the scanner's ``voxel_size``."""

    grain: StarGrain
    center: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        object.__setattr__(self, "center", np.asarray(self.center, dtype=np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))

    @property
    def bounding_radius(self) -> float:
        return float(self.grain.max_radius)

    @property
    def mu(self) -> float:
        return float(self.grain.mu)

    def moved(self, translation, rotvec=None, about=None) -> "StarBody":
        c, r = _moved_pose(self.center, self.rotation, translation, rotvec, about)
        return replace(self, center=c, rotation=r)

    def field(self, coords) -> np.ndarray:
        return self.grain.field(coords, self.center, self.rotation)

    def fine_volume(self, voxel_size: float) -> Volume:
        """The grain in its pose on its own box of voxels of size ``voxel_size`` (2x2x2 sub-samples)."""
        half = int(np.ceil(self.bounding_radius * (1 + 0.2 * abs(self.grain.gradient).max()) / voxel_size)) + 2
        n = 2 * half
        corner = self.center - (half - 0.5) * voxel_size
        data = _discretise((n, n, n), voxel_size, corner, 2, np.float64, 3, self.field)
        return Volume(data, voxel_size, corner)


# -- the sample --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sample:
    """Grains (``Ellipsoid`` / ``StarBody``) and an optional container (``Tube``)."""

    grains: tuple
    container: Tube | None = None

    def __post_init__(self):
        object.__setattr__(self, "grains", tuple(self.grains))
        if not self.grains:
            raise ValueError("a sample needs at least one grain")

    @property
    def n_grains(self) -> int:
        return len(self.grains)

    @property
    def bodies(self) -> tuple:
        return self.grains + ((self.container,) if self.container is not None else ())

    @property
    def centres(self) -> np.ndarray:
        """(n, 3) grain centres: the centres of rotation of :meth:`move_grains`."""
        return np.array([g.center for g in self.grains])

    def move_grains(self, q) -> "Sample":
        """Each grain i moved by q_i = (u, w): rotation vector w (radians) about its own centre,
        then translation u (length unit).  The container stays."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n_grains, 6):
            raise ValueError(f"q must have shape ({self.n_grains}, 6), got {q.shape}")
        return replace(self, grains=tuple(g.moved(qi[:3], qi[3:]) for g, qi in zip(self.grains, q)))

    def rigid_motion(self, translation, rotvec=None, about=(0.0, 0.0, 0.0)) -> "Sample":
        """The whole sample (container too) moved rigidly about the point ``about``."""
        grains = tuple(g.moved(translation, rotvec, about) for g in self.grains)
        cont = None if self.container is None else self.container.moved(translation, rotvec, about)
        return Sample(grains, cont)

    def grain_motions(self, moved: "Sample") -> np.ndarray:
        """The exact q_i = (u, w) taking each grain of ``self`` to its pose in ``moved`` (about
        the grain's centre), the truth D-DPC should find."""
        if moved.n_grains != self.n_grains:
            raise ValueError("the two samples have different numbers of grains")
        q = np.zeros((self.n_grains, 6))
        for i, (a, b) in enumerate(zip(self.grains, moved.grains)):
            q[i, :3] = b.center - a.center
            q[i, 3:] = Rotation.from_matrix(b.rotation @ a.rotation.T).as_rotvec()
        return q

    def check_no_overlap(self, gap: float = 0.0) -> None:
        """Raise ValueError if two grains overlap (within ``gap``) or a grain leaves the container."""
        for i in range(self.n_grains):
            for j in range(i):
                if _bodies_overlap(self.grains[i], self.grains[j], gap):
                    raise ValueError(f"grains {j} and {i} overlap")
        if self.container is not None:
            for i, g in enumerate(self.grains):
                if not _inside_tube(g, self.container, gap):
                    raise ValueError(f"grain {i} is not inside the container's cavity")

    def voxelise(self, shape, voxel_size, origin=None, supersample: int = 2, dtype=np.float32):
        """The sample on a ``[z, y, x]`` grid (partial-volume ``supersample``): returns the
        attenuation :class:`Volume` and the true labels (grain i = i + 1, container = n + 1,
        each voxel to the body covering its centre)."""
        vol = np.zeros(tuple(shape), dtype=np.float64)
        labels = np.zeros(tuple(shape), dtype=np.int32)
        for k, body in enumerate(self.bodies):
            g = _discretise(shape, voxel_size, origin, supersample, np.float64, 3, body.field)
            c = _discretise(shape, voxel_size, origin, 1, np.float64, 3, body.field)
            vol += g
            labels[c > 0] = k + 1
        first = Volume(vol.astype(dtype), voxel_size, origin)
        return first, labels


def _quadric_matrix(e: Ellipsoid, grow: float = 0.0) -> np.ndarray:
    s = e.semi_axes + grow
    return e.rotation @ np.diag(1.0 / s ** 2) @ e.rotation.T


def _bodies_overlap(a, b, gap: float) -> bool:
    """Exact for two ellipsoids (Perram-Wertheim contact function, maximised over lambda); other
    bodies by their bounding spheres."""
    d = b.center - a.center
    dist = float(np.linalg.norm(d))
    if dist > a.bounding_radius + b.bounding_radius + gap:
        return False
    if not (isinstance(a, Ellipsoid) and isinstance(b, Ellipsoid)):
        return True
    ai = np.linalg.inv(_quadric_matrix(a, gap / 2))
    bi = np.linalg.inv(_quadric_matrix(b, gap / 2))
    lam = np.linspace(1e-3, 1 - 1e-3, 199)[:, None, None]
    x = np.linalg.solve((1 - lam) * ai + lam * bi, np.broadcast_to(d, (lam.shape[0], 3))[..., None])[..., 0]
    f = lam[:, 0, 0] * (1 - lam[:, 0, 0]) * (x @ d)
    return float(f.max()) < 1.0          # F(lambda) < 1 for every lambda <=> the ellipsoids overlap


def _inside_tube(g, tube: Tube, gap: float) -> bool:
    loc = (g.center - tube.center) @ tube.rotation
    r = g.bounding_radius + gap
    if isinstance(g, Ellipsoid):
        ext = g.half_extents(tube.rotation) + gap             # exact, along the tube's axes
        # radial reach bounded by the larger horizontal extent
        radial = np.hypot(loc[0], loc[2]) + max(ext[0], ext[2])
        lo, hi = loc[1] - ext[1], loc[1] + ext[1]
    else:
        radial = np.hypot(loc[0], loc[2]) + r
        lo, hi = loc[1] - r, loc[1] + r
    return radial <= tube.inner and lo >= -tube.height / 2 + tube.bottom and hi <= tube.height / 2


# -- sample generators -------------------------------------------------------------------------------
def syringe(n_grains: int = 15, seed: int = 0, diameter: float = 10.0, height: float = 30.0, wall: float = 0.8,
            grain_size: float = 4.0, elongation: float = 0.25, mu_grain=(0.045, 0.055), mu_container: float = 0.02,
            texture: float = 0.0, max_tries: int = 200_000) -> Sample:
    """The sec. 2.8 specimen: ``n_grains`` limestone-like ellipsoidal grains of mean diameter
    ``grain_size`` (semi-axes ``grain_size / 2 * (1 +- elongation)``, random orientation) in a
    polypropylene syringe of inner ``diameter``, ``height`` and ``wall`` thickness, axis e_y,
    centred on O.  Lengths in mm; default attenuations in 1/mm (limestone ~0.05/mm and
    polypropylene ~0.02/mm at 100 kV).  Grains are deposited one by one: each is lowered at
    random positions until it rests (exact ellipsoid overlap test, 0.05 mm gaps), and the lowest
    resting place is kept -- deterministic for a seed.

    ``texture`` > 0 gives every grain an internal attenuation variation of up to about
    +-``texture`` (relative): a random gradient and a random quadratic term (:class:`Ellipsoid`),
    drawn from a stream of their own, so the grains' shapes and places do not change with it.
    Real grains are not homogeneous; a homogeneous grain close to a sphere or a spheroid shows
    almost nothing of a rotation about its near-symmetry axis.
    """
    rng = np.random.default_rng(seed)
    if n_grains < 1:
        raise ValueError("n_grains must be >= 1")
    inner = diameter / 2
    tube = Tube(np.zeros(3), inner, inner + wall, height + wall, mu_container, bottom=wall)
    cav_lo = -(height + wall) / 2 + wall
    grains: list[Ellipsoid] = []
    tries = 0
    while len(grains) < n_grains:
        # deposition: a grain of random shape and orientation is lowered at a few random (x, z)
        # until it touches the bottom or another grain; the lowest resting place is kept
        best = None
        semi = grain_size / 2 * rng.uniform(1 - elongation, 1 + elongation, 3)
        rot = Rotation.random(random_state=rng).as_matrix()
        mu = rng.uniform(*mu_grain)
        ext = Ellipsoid(np.zeros(3), semi, rot).half_extents()      # extent along x, y, z
        room = inner - max(ext[0], ext[2]) - 0.05
        if room <= 0:
            tries += 1
            continue
        for _ in range(16):
            tries += 1
            if tries > max_tries:
                raise ValueError(f"could not place {n_grains} grains of {grain_size} mm in the syringe "
                                 f"({len(grains)} placed); lower n_grains or grain_size")
            r = room * np.sqrt(rng.uniform())
            phi = rng.uniform(0, 2 * np.pi)
            y = cav_lo + ext[1] + 0.05
            while True:
                e = Ellipsoid(np.array([r * np.cos(phi), y, r * np.sin(phi)]), semi, rot, mu)
                if _inside_tube(e, tube, 0.05) and not any(_bodies_overlap(e, g, 0.05) for g in grains):
                    break
                y += 0.1
                if y > cav_lo + height:
                    e = None
                    break
            if e is not None and (best is None or e.center[1] < best.center[1]):
                best = e
        if best is None:
            raise ValueError(f"could not place {n_grains} grains of {grain_size} mm in the syringe "
                             f"({len(grains)} placed); lower n_grains or grain_size")
        grains.append(best)
    if texture > 0:
        if not texture < 1.0:
            raise ValueError(f"texture must be in [0, 1), got {texture!r}")
        tex = np.random.default_rng([seed, 7531])
        textured = []
        for g in grains:
            a = g.semi_axes
            grad = tex.normal(size=3)
            grad *= 0.5 * texture / np.linalg.norm(a * grad)          # |S g| = texture / 2
            m = tex.normal(size=(3, 3))
            curv = (m + m.T) / 2
            sc = a[:, None] * curv * a[None, :]
            curv *= 0.5 * texture / np.abs(np.linalg.eigvalsh(sc)).max()   # ||S H S|| = texture / 2
            textured.append(replace(g, gradient=grad, curvature=curv))
        grains = textured
    return Sample(tuple(grains), tube)


def ellipsoid_pack(per_side: int, seed: int = 0, grain_size: float = 1.0, elongation: float = 0.2,
                   spacing: float | None = None, irregular: bool = False, mu=(0.8, 1.2)) -> Sample:
    """A dense pack of ``per_side^3`` grains (a few hundred for per_side = 6-7) on a jittered
    cubic lattice of ``spacing`` (default 1.15 x the largest grain), centred on O, no container.
    Grains are random ellipsoids or, with ``irregular``, star-shaped grains
    (:func:`~grainlab.tomo.phantoms.random_star_grain`); overlaps are excluded exactly
    (ellipsoids) or by bounding spheres (star grains)."""
    rng = np.random.default_rng(seed)
    r_max = grain_size / 2 * (1 + elongation)
    spacing = float(spacing or 2.3 * r_max)
    grains = []
    for idx in np.ndindex(per_side, per_side, per_side):
        c = (np.array(idx) - (per_side - 1) / 2) * spacing
        for _ in range(100):
            jit = c + rng.uniform(-1, 1, 3) * 0.05 * spacing
            if irregular:
                sg = random_star_grain(rng, np.zeros(3), grain_size / 2, lobes=4, amplitude=elongation / 2,
                                       gradient=0.2, mu=mu)
                g = StarBody(sg, jit, Rotation.random(random_state=rng).as_matrix())
            else:
                g = Ellipsoid(jit, grain_size / 2 * rng.uniform(1 - elongation, 1 + elongation, 3),
                              Rotation.random(random_state=rng).as_matrix(), rng.uniform(*mu))
            if not any(_bodies_overlap(g, o, 0.0) for o in grains[-3 * per_side * per_side:]):
                grains.append(g)
                break
        else:
            raise ValueError("could not place a grain on the lattice; increase spacing")
    return Sample(tuple(grains))


# -- geometry helpers --------------------------------------------------------------------------------
def thesis_geometry(angles, binning: int = 1, detector_shape=(312, 176)) -> ConeBeam3D:
    """The sec. 2.8 cone beam (source-object 1385.46 mm, source-detector 1567.04 mm, 127 um
    pixels, 0.112 mm per voxel at the axis), cropped to ``detector_shape`` pixels at binning 1
    (enough for the syringe), with ``binning`` x ``binning`` pixels merged."""
    b = int(binning)
    if b < 1:
        raise ValueError("binning must be >= 1")
    rows, cols = (int(np.ceil(s / b)) for s in detector_shape)
    return ConeBeam3D(1385.46, 1567.04, 0.127 * b, (rows, cols), angles)


def sub_geometry(geometry: Geometry, subrays: int) -> VectorGeometry:
    """The same detector split into ``subrays x subrays`` sub-pixels per pixel (pixel (i, j),
    sub-pixel (a, b) is row ``i * s + a``, column ``j * s + b``): one ray per sub-pixel centre."""
    vg = geometry.vectors()
    s = int(subrays)
    if vg.ndim != 3:
        raise ValueError("the scanner is 3D")
    rows, cols = vg.detector_shape
    return VectorGeometry(det_center=vg.det_center, det_u=vg.det_u / s, det_v=vg.det_v / s,
                          detector_shape=(rows * s, cols * s), source=vg.source, ray_direction=vg.ray_direction)


def _ball_footprints(vg: VectorGeometry, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Per body and angle, the pixel rectangle [r0, r1) x [c0, c1) holding the shadow of the
    ball (centre, radius): the grain-footprint kernel of D-DPC (``_core.tomo.grain_footprints``)
    applied to each ball's bounding cube, written as a box of voxels of size h <= radius / 20
    (a box at most h larger than the cube)."""
    h = 0.05 * float(radii.min())
    shapes = np.repeat(np.ceil(2 * radii / h).astype(np.int64)[:, None], 3, axis=1)
    first = centres - (shapes - 1) / 2 * h                       # centre of each box's first voxel
    return _core.tomo.grain_footprints(np.ascontiguousarray(shapes), np.ascontiguousarray(first),
                                       np.ascontiguousarray(centres), [h] * 3, np.zeros((len(radii), 6)), vg)


# -- the scanner -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Radiographs:
    """Raw detector images: ``counts`` (n_angles, rows, cols), and the averaged ``flat`` and
    ``dark`` fields (rows, cols) taken with the scan."""

    counts: np.ndarray
    flat: np.ndarray
    dark: np.ndarray


def flat_field_correct(radiographs: Radiographs, dtype=np.float32) -> np.ndarray:
    """Projections ``-log((I - D) / (F - D))`` (Beer-Lambert, (3.18)), by
    :func:`grainlab.tomo.preprocess.line_integrals_from_counts`; a pixel with ``I - D <= 0`` or
    ``F - D <= 0`` has no defined log and raises ValueError naming how many."""
    c = np.asarray(radiographs.counts, dtype=np.float64)
    if c.ndim != 3:
        raise ValueError(f"counts must be (n_angles, rows, cols), got shape {c.shape}")
    return line_integrals_from_counts(c, radiographs.flat, radiographs.dark, dtype=dtype)


@dataclass(frozen=True)
class Scanner:
    """A laboratory scanner for :class:`Sample` objects.

    geometry : the acquisition geometry (e.g. :func:`thesis_geometry`).
    i0 : photons per pixel in an open-beam image (source at nominal intensity).
    noise : ``"poisson"`` (photon counting), ``"detector"`` (gray levels G with the thesis's
        sigma(G) = sqrt(0.6 G - 2230) + 3.66, eq. (3.16), G = i0 at open beam), or ``None``.
    frames : images averaged per radiograph (the thesis: 40); noise falls as 1/sqrt(frames).
    flat_frames : images averaged for the flat and dark fields.
    dark : mean dark-current level (counts), with the same noise model.
    subrays : sub-rays per pixel side (integrated beam, (3.27)).
    fine : refinement of the star grains' voxelisation with respect to ``voxel_size``.
    voxel_size : reconstruction voxel size, the scale of the star grains' voxelisation.
    """

    geometry: Geometry
    i0: float = 1e5
    noise: str | None = "poisson"
    frames: int = 1
    flat_frames: int = 20
    dark: float = 100.0
    subrays: int = 2
    fine: int = 4
    voxel_size: float = 0.112
    chunk_angles: int = 8

    def __post_init__(self):
        if self.noise not in ("poisson", "detector", None):
            raise ValueError(f"noise must be 'poisson', 'detector' or None, got {self.noise!r}")
        if not (np.isfinite(self.i0) and self.i0 > 0):
            raise ValueError("i0 must be a positive photon count")
        if self.frames < 1 or self.flat_frames < 1 or self.subrays < 1 or self.fine < 1:
            raise ValueError("frames, flat_frames, subrays and fine must be >= 1")
        if self.geometry.vectors().ndim != 3:
            raise ValueError("the scanner needs a 3D geometry")

    # -- noiseless physics --------------------------------------------------------------------
    def line_integrals(self, sample: Sample) -> np.ndarray:
        """Exact projections of ``sample`` (float64, the geometry's projection shape): for every
        sub-ray the sum over bodies of the line integrals, combined per pixel as
        ``-log(mean exp(-P))`` (integrated beam).  The reference that no voxel model produced."""
        if not isinstance(sample, Sample):
            raise TypeError(f"sample must be a grainlab.tomo.scanner.Sample, got {type(sample).__name__}")
        vg = self.geometry.vectors()
        n = vg.n_angles
        s = self.subrays
        rows, cols = vg.detector_shape
        out = np.empty((n, rows, cols))
        step = max(1, min(self.chunk_angles, _CHUNK_RAYS // (rows * cols * s * s)))
        stars = [b for b in sample.bodies if isinstance(b, StarBody)]
        analytic = [b for b in sample.bodies if not isinstance(b, StarBody)]
        fine = [b.fine_volume(self.voxel_size / self.fine) for b in stars]
        for start in range(0, n, step):
            idx = np.arange(start, min(n, start + step))
            sub = sub_geometry(vg.select(idx), s)
            o, d, t_max = sub.rays(1)
            o, d, t_max = o[..., 0, :], d[..., 0, :], t_max[..., 0]
            t_lo = 0.0 if sub.is_cone else -np.inf
            acc = np.zeros(o.shape[:-1])
            # only the detector rectangle each body's bounding ball can shadow
            fps = _ball_footprints(sub, np.array([b.center for b in analytic]),
                                   np.array([b.bounding_radius for b in analytic])) if analytic else []
            for body, fp in zip(analytic, fps):
                for a, (r0, r1, c0, c1) in enumerate(fp):
                    if r1 > r0 and c1 > c0:
                        win = (a, slice(r0, r1), slice(c0, c1))
                        tm = t_max[win] if np.ndim(t_max) else t_max
                        acc[win] += body.line_integrals(o[win], d[win], t_lo, tm)
            for v in fine:
                acc += project(v, sub).astype(np.float64)
            acc = acc.reshape(idx.size, rows, s, cols, s)
            m = acc.min(axis=(2, 4), keepdims=True)
            out[idx] = (m - np.log(np.mean(np.exp(-(acc - m)), axis=(2, 4), keepdims=True)))[:, :, 0, :, 0]
        return out

    # -- detector ----------------------------------------------------------------------------
    def _detect(self, mean_counts, frames, rng):
        if self.noise is None:
            return mean_counts
        if self.noise == "poisson":
            # the sum of `frames` Poisson images is Poisson with `frames` times the mean
            return rng.poisson(mean_counts * frames).astype(np.float64) / frames
        from ..ddpc.noise import detector_sigma
        sigma = detector_sigma(np.maximum(mean_counts, 3716.7)) / np.sqrt(frames)
        return mean_counts + rng.normal(0.0, 1.0, mean_counts.shape) * sigma

    def scan(self, sample: Sample, rng: np.random.Generator, intensity: float = 1.0, gain: float = 1.0,
             drift: float = 0.0) -> Radiographs:
        """Radiographs of ``sample``: counts ``dark + i0 * intensity_k * exp(-gain * P)``.

        ``intensity`` is the source intensity during this scan relative to the flat field
        (a scan-wide offset b = log(intensity) in the projections); ``gain`` scales the effective
        attenuation (a spectrum change: the a of (2.42)); ``drift`` adds a slow linear drift of
        the intensity over the scan (relative change from first to last angle).
        """
        p = self.line_integrals(sample)
        n = p.shape[0]
        level = intensity * (1.0 + drift * (np.arange(n) / max(n - 1, 1) - 0.5))
        if np.any(level <= 0):
            raise ValueError("source intensity must stay positive")
        mean = self.dark + self.i0 * level[:, None, None] * np.exp(-gain * p)
        counts = self._detect(mean, self.frames, rng)
        shape = p.shape[1:]
        flat = self._detect(np.full(shape, self.dark + self.i0), self.flat_frames, rng)
        dark = self._detect(np.full(shape, self.dark), self.flat_frames, rng) if self.noise != "detector" else \
            np.full(shape, self.dark)
        return Radiographs(counts, flat, dark)

    def projections(self, sample: Sample, rng: np.random.Generator, dtype=np.float32, **scan_options) -> np.ndarray:
        """:meth:`scan` followed by :func:`flat_field_correct`."""
        return flat_field_correct(self.scan(sample, rng, **scan_options), dtype=dtype)
