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


def agitated_crystal(rng, cells=3, strain=1e-3, mu=0.3, zeta=0.98, skin_fraction=1e-4, energy_ratio=1.0):
    """A compressed FCC crystal of 1 mm beads with random velocities carrying ``energy_ratio``
    times the stored elastic energy: contacts open, close and slide, and a small skin forces
    Verlet-list rebuilds, so every part of the state changes during a short run."""
    d = 2 * R
    packing = dem.fcc_packing(cells, d, lattice_constant=np.sqrt(2) * d * (1 - strain))
    material = dem.Material(mu=mu, damping_ratio=zeta)
    elastic = dem.Simulation(packing, material).energies()["elastic"]
    v = rng.normal(size=(packing.n, 3))
    v -= v.mean(axis=0)
    mass = material.mass(packing.radii)
    v *= np.sqrt(energy_ratio * elastic / np.sum(0.5 * mass[:, None] * v**2))
    packing.velocities = v
    packing.spins = rng.normal(size=(packing.n, 3)) * np.abs(v).mean() / R
    return packing, material, skin_fraction * d
