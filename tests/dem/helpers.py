"""Small DEM scenes shared by the tests: two-grain encounters driven dynamically or kinematically."""
from __future__ import annotations

import numpy as np

import grainlab.dem as dem

R = 0.5e-3            # 1 mm glass beads
BOX = 10e-3


def pair(material, overlap=0.0, separation_axis=(1.0, 0.0, 0.0), centre=(5e-3, 5e-3, 5e-3), radii=(R, R),
         velocities=None, **kwargs) -> dem.Simulation:
    """Two grains whose centres are R1 + R2 - overlap apart along ``separation_axis``."""
    n = np.asarray(separation_axis, float)
    n /= np.linalg.norm(n)
    c = np.asarray(centre, float)
    dist = radii[0] + radii[1] - overlap
    x = np.array([c - 0.5 * dist * n, c + 0.5 * dist * n])
    p = dem.Packing(x, list(radii), [BOX] * 3, velocities=velocities)
    return dem.Simulation(p, material, **kwargs)


def heavy(material: dem.Material) -> dem.Material:
    """The same contact law on grains too heavy to be accelerated: motions are imposed exactly."""
    return material.replace(density=1e30)
