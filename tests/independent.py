"""An independent renderer for tests: data that grainlab's scanner and projectors did not make.

Everything here is written from the closed forms, with NumPy only, so that the pipeline is
tested on input it was not tuned on:

* :class:`Ellipsoid` -- a homogeneous ellipsoid ``(x - c)^T A (x - c) <= 1``,
  ``A = R diag(a)^-2 R^T``, moved rigidly about its centre;
* :func:`radiographs` -- its line integrals along every sub-ray of every pixel of a cone or
  parallel beam (the chord of a ray ``o + t d`` is ``2 sqrt(disc) / (d^T A d)`` from the
  quadratic ``t^2 d^T A d + 2 t d^T A (o - c) + (o - c)^T A (o - c) - 1 = 0``), summed over
  bodies per sub-ray and combined as a detected intensity ``-log mean exp(-P)`` (the physical
  pixel), then optionally photon counts, flat and dark fields;
* :func:`voxelise` -- partial-volume occupancy by supersampling each voxel.

The pixel grid is built here from the geometry's vectors (``det_center``, ``det_u``, ``det_v``,
``source`` / ``ray_direction``), by the definition in grainlab's README, not by
``Geometry.rays``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Ellipsoid:
    centre: np.ndarray
    semi_axes: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    mu: float = 1.0

    def matrix(self) -> np.ndarray:
        r = np.asarray(self.rotation, dtype=np.float64)
        return r @ np.diag(1.0 / np.asarray(self.semi_axes, dtype=np.float64) ** 2) @ r.T

    def moved(self, translation, rotvec) -> "Ellipsoid":
        """x -> R (x - c) + c + u: the same body about its own centre (its centre of mass)."""
        r = Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()
        return Ellipsoid(np.asarray(self.centre, dtype=np.float64) + np.asarray(translation, dtype=np.float64),
                         self.semi_axes, r @ self.rotation, self.mu)

    def chords(self, origins, directions) -> np.ndarray:
        """Length of each line ``o + t d`` (unit d, t unbounded) inside the ellipsoid."""
        a = self.matrix()
        w = origins - np.asarray(self.centre, dtype=np.float64)
        ad = directions @ a
        qa = np.einsum("...i,...i->...", ad, directions)
        qb = np.einsum("...i,...i->...", ad, w)
        qc = np.einsum("...i,ij,...j->...", w, a, w)
        disc = qb * qb - qa * (qc - 1.0)
        return 2.0 * np.sqrt(np.clip(disc, 0.0, None)) / qa


def ellipsoid_sample(rng, n: int = 12, grid: int = 48, r_min: float = 3.6, r_max: float = 7.0,
                     dense: int = 3) -> list:
    """``n`` ellipsoids of distinct sizes (longest semi-axes evenly spread over
    [r_min, r_max] voxels, the others 0.7-0.9 and 0.55-0.75 of it), random orientations, at
    least 1.5 voxels apart (bounding spheres) inside a grid of ``grid`` voxels centred on the
    origin; attenuation 0.06 per voxel, 0.12 for the first ``dense`` placed (+-10 %)."""
    sizes = np.linspace(r_min, r_max, n)
    rng.shuffle(sizes)
    bodies = []
    for k, r in enumerate(sizes):
        for _ in range(5000):
            axes = r * np.array([1.0, rng.uniform(0.7, 0.9), rng.uniform(0.55, 0.75)])
            c = rng.uniform(-grid / 2 + axes[0] + 2.5, grid / 2 - axes[0] - 2.5, 3)
            if all(np.linalg.norm(c - b.centre) > axes[0] + b.semi_axes[0] + 1.5 for b in bodies):
                mu = (0.12 if k < dense else 0.06) * rng.uniform(0.9, 1.1)
                bodies.append(Ellipsoid(c, axes, Rotation.random(random_state=rng).as_matrix(), mu))
                break
        else:
            raise ValueError(f"could not place grain {k} of {n} in a grid of {grid} voxels")
    return bodies


def pixel_rays(geometry, subrays: int):
    """Sub-ray origins and unit directions, shape (n_angles, rows, cols, s*s, 3), from the
    vectors of ``geometry.vectors()``: pixel (i, j) sub-pixel (a, b) sits at
    det_center + (j - (cols-1)/2 + (b + 1/2)/s - 1/2) det_u + (i - (rows-1)/2 + (a + 1/2)/s - 1/2) det_v."""
    vg = geometry.vectors()
    rows, cols = vg.detector_shape
    s = int(subrays)
    sub = (np.arange(s) + 0.5) / s - 0.5
    jj = (np.arange(cols) - (cols - 1) / 2.0)[None, :, None, None] + sub[None, None, None, :]
    ii = (np.arange(rows) - (rows - 1) / 2.0)[:, None, None, None] + sub[None, None, :, None]
    jj, ii = np.broadcast_arrays(jj, ii)                          # (rows, cols, s, s)
    jj = jj.reshape(rows, cols, s * s)
    ii = ii.reshape(rows, cols, s * s)
    pix = (vg.det_center[:, None, None, None, :] + jj[None, ..., None] * vg.det_u[:, None, None, None, :]
           + ii[None, ..., None] * vg.det_v[:, None, None, None, :])
    if vg.source is not None:
        d = pix - vg.source[:, None, None, None, :]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return np.broadcast_to(vg.source[:, None, None, None, :], pix.shape), d
    d = np.broadcast_to(vg.ray_direction[:, None, None, None, :], pix.shape)
    return pix, d


def line_integrals(bodies, geometry, subrays: int = 4) -> np.ndarray:
    """Per pixel ``-log mean_s exp(-sum_bodies mu chord)`` over subrays x subrays sub-rays."""
    out = []
    vg = geometry.vectors()
    for k in range(vg.n_angles):                     # one angle at a time bounds the temporaries
        o, d = pixel_rays(vg.select([k]), subrays)
        total = np.zeros(o.shape[:-1])
        for b in bodies:
            total += b.mu * b.chords(o, d)
        low = total.min(axis=-1, keepdims=True)
        out.append((low - np.log(np.mean(np.exp(-(total - low)), axis=-1, keepdims=True)))[..., 0])
    return np.concatenate(out, axis=0)


def radiographs(bodies, geometry, rng, i0: float = 2e4, subrays: int = 4, gain: float = 1.0,
                intensity: float = 1.0, dark: float = 50.0, flat_frames: int = 10):
    """Photon counts of a scan: ``dark + i0 intensity exp(-gain P)`` with Poisson noise, and
    flat / dark fields (``flat_frames`` frames each) as a lab writes them."""
    p = line_integrals(bodies, geometry, subrays)
    counts = rng.poisson(dark + i0 * intensity * np.exp(-gain * p)).astype(np.float64)
    shape = p.shape[1:]
    flat = rng.poisson(dark + i0, (flat_frames,) + shape).astype(np.float64)
    darks = rng.poisson(dark, (flat_frames,) + shape).astype(np.float64)
    return counts, flat, darks


def voxelise(bodies, shape_zyx, voxel_size: float, origin, supersample: int = 4):
    """(attenuation, labels): partial-volume occupancy of each body on the grid (labels 1..n by
    the largest occupancy, 0 where none), by ``supersample``^3 points per voxel."""
    nz, ny, nx = shape_zyx
    origin = np.asarray(origin, dtype=np.float64)
    s = int(supersample)
    sub = ((np.arange(s) + 0.5) / s - 0.5) * voxel_size
    occupancy = np.zeros((len(bodies),) + tuple(shape_zyx))
    mu = np.zeros(tuple(shape_zyx))
    for k, b in enumerate(bodies):
        reach = float(np.max(b.semi_axes)) + voxel_size
        lo = np.floor((np.asarray(b.centre) - reach - origin) / voxel_size).astype(int)
        hi = np.ceil((np.asarray(b.centre) + reach - origin) / voxel_size).astype(int) + 1
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [nx, ny, nz])
        zz, yy, xx = np.mgrid[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]]
        centres = origin + np.stack([xx, yy, zz], axis=-1) * voxel_size
        a = b.matrix()
        acc = np.zeros(xx.shape)
        for dx in sub:
            for dy in sub:
                for dz in sub:
                    w = centres + np.array([dx, dy, dz]) - np.asarray(b.centre)
                    acc += np.einsum("...i,ij,...j->...", w, a, w) <= 1.0
        box = (slice(lo[2], hi[2]), slice(lo[1], hi[1]), slice(lo[0], hi[0]))
        occupancy[k][box] = acc / s ** 3
        mu[box] += b.mu * acc / s ** 3
    labels = np.where(occupancy.max(axis=0) > 0, np.argmax(occupancy, axis=0) + 1, 0).astype(np.int32)
    return mu, labels
