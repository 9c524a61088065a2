"""Dense frictional periodic packings for the DEM benchmarks, made once and cached as HDF5.

Recipe (fast, not a thesis protocol): granular gas at Phi = 0.45, frictional (mu = 0.3)
isotropic strain-rate compression to Phi = 0.62 at 1e-6 strain per step (well past frictional
jamming, ~0.59), then, in the fixed cell, the motion is quenched (velocities zeroed every 500
steps) and left to settle.  What matters for throughput is a stable contact network (z ~ 4-6)
and the neighbour list of a dense pack, which this gives.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

import grainlab.dem as dem

CACHE = Path(os.environ.get("GRAINLAB_BENCH_CACHE", Path(__file__).resolve().parent / ".cache"))


def dense_packing(n: int, seed: int = 0, settle_steps: int = 20000, verbose: bool = True) -> dem.Simulation:
    """A Simulation holding a dense frictional packing of n glass beads (D1 = 1 mm)."""
    path = CACHE / f"dense_{n}_seed{seed}_v2.h5"
    if path.exists():
        return dem.Simulation.load(path)
    CACHE.mkdir(parents=True, exist_ok=True)
    gas = dem.granular_gas(n, 0.45, 1e-3, seed=seed)
    sim = dem.Simulation(gas, dem.Material(mu=0.3))
    target_fraction = 0.62
    strain = math.log(target_fraction / 0.45) / 3.0
    sim._set_control(modes=["strain_rate"] * 3, strain_rate=[1e-6 / sim.dt] * 3)
    l0 = sim.cell[0]
    sim._advance(lambda: math.log(l0 / sim.cell[0]) >= strain, None, None, None)
    if verbose:
        print(f"# packing {n}: compressed to Phi={sim.solid_fraction():.3f} z={sim.coordination_number():.2f} "
              f"in {sim.steps} steps", flush=True)
    sim._set_control(modes=["fixed"] * 3, strain_rate=[0.0] * 3)
    for _ in range(settle_steps // 500):
        sim.zero_velocities()
        sim.run(steps=500)
    sim.run(steps=settle_steps // 4)
    if verbose:
        print(f"# packing {n}: settled Phi={sim.solid_fraction():.3f} z={sim.coordination_number():.2f} "
              f"p={np.trace(sim.stress()) / 3:.3g} Pa", flush=True)
    sim.save(path)
    return sim
