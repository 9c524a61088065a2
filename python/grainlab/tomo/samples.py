"""Built-in grain samples for demos and tests.

:func:`syringe_sample` is a small-scale stand-in for the sec. 2.8 experiment: limestone-like
ellipsoidal grains (random semi-axes, orientations, slightly textured attenuation) placed
without overlap in a cylindrical container about e_y.  Deterministic for a given seed.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .phantoms import ellipsoid_volume
from .volume import Volume

__all__ = ["syringe_sample"]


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
