"""Built-in grain samples for demos and tests.

:func:`syringe_sample` is a small-scale stand-in for the sec. 2.8 experiment: limestone-like
ellipsoidal grains (random semi-axes, orientations, slightly textured attenuation) placed
without overlap in a cylindrical container about e_y.  Deterministic for a given seed.
:func:`star_lattice` is a dense pack of irregular grains for D-DPC at scale (benchmarks, tests).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .phantoms import ellipsoid_volume
from .volume import Volume

__all__ = ["star_lattice", "syringe_sample"]


def syringe_sample(n_grains: int = 15, size: int = 64, seed: int = 0, supersample: int = 2,
                   dtype=np.float32):
    """Ellipsoidal grains in a cylinder, on a ``size^3`` grid of unit voxels.

    Returns ``(volume, labels)``: a :class:`Volume` of attenuation (about 1 per voxel inside
    grains, partial-volume edges from ``supersample``) and an int32 label array (grain k = k).
    Grains have semi-axes of 0.08-0.12 ``size``; the container has radius 0.45 ``size``.
    """
    if n_grains < 1 or size < 16:
        raise ValueError("need n_grains >= 1 and size >= 16")
    rng = np.random.default_rng(seed)
    shape = (size, size, size)
    vol = np.zeros(shape, dtype=np.float64)
    labels = np.zeros(shape, dtype=np.int32)
    radius = 0.45 * size
    placed: list[tuple[np.ndarray, float]] = []
    tries = 0
    while len(placed) < n_grains:
        tries += 1
        if tries > 20000:
            raise ValueError(f"could not place {n_grains} grains in a {size}^3 sample; lower n_grains")
        semi = rng.uniform(0.08, 0.12, size=3) * size
        bound = semi.max()
        c = np.array([rng.uniform(-radius, radius), rng.uniform(-0.5, 0.5) * size, rng.uniform(-radius, radius)])
        if np.hypot(c[0], c[2]) + bound > radius or abs(c[1]) + bound > 0.5 * size - 1:
            continue
        if any(np.linalg.norm(c - d) < bound + r + 1.0 for d, r in placed):
            continue  # bounding spheres apart: no overlap
        placed.append((c, bound))
        rot = Rotation.random(random_state=rng).as_matrix()
        mu = rng.uniform(0.8, 1.2)
        g = ellipsoid_volume(shape, 1.0, semi, center=c, rotation=rot, mu=mu, supersample=supersample)
        labels[g > 0.5 * mu] = len(placed)
        vol += g
    return Volume(vol.astype(dtype), 1.0), labels


def star_lattice(per_side: int, rng, radius=(9.0, 11.0), spacing: int | None = None, half: int | None = None,
                 lobes: int = 4, amplitude: float = 0.22, gradient: float = 0.3, supersample: int = 2,
                 dtype=np.float32) -> tuple[list, int]:
    """A dense pack of ``per_side^3`` irregular grains for D-DPC at scale, voxelised grain by
    grain so that 10^4 grains never need the whole volume.

    Grains are :func:`~grainlab.tomo.phantoms.random_star_grain` (mean radius uniform in
    ``radius``, ``lobes`` lumps of up to +-``amplitude``, an internal attenuation gradient) on a
    cubic lattice of centre spacing ``spacing`` (default 2.4 max radius + 2) jittered by +-1
    voxel, centred on O, unit voxels.  Each grain is discretised (``supersample``) on its own
    box of ``2 half`` voxels (default: max radius + 2, at most half a spacing + 2) on the common
    grid of voxel centres k + 1/2.  Returns (one :class:`Volume` per grain, for
    ``GrainSet.from_volumes``; side length of the sample box).
    """
    from .phantoms import random_star_grain, star_grain_volume

    lo, hi = radius
    spacing = int(spacing or np.ceil(2 * hi * 1.2 + 2))
    if half is None:
        reach = hi * (1 + lobes * amplitude * 0.5)     # lobes rarely all add up; boxes are cropped
        half = int(np.ceil(min(reach, spacing / 2))) + 2
    size = per_side * spacing
    volumes = []
    for idx in np.ndindex(per_side, per_side, per_side):
        centre = (np.array(idx) + 0.5) * spacing - size / 2 + rng.uniform(-1, 1, 3)
        corner = np.floor(centre) - half + 0.5                      # voxel centres at k + 0.5
        grain = random_star_grain(rng, centre - (corner + half - 0.5), rng.uniform(lo, hi), lobes=lobes,
                                  amplitude=amplitude, gradient=gradient)
        g = star_grain_volume((2 * half,) * 3, 1.0, grain, supersample=supersample, origin=(-half + 0.5,) * 3,
                              dtype=dtype)
        volumes.append(Volume(g, 1.0, corner))
    return volumes, size
