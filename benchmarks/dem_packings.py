"""Dense frictional periodic packings for the DEM benchmarks, made once and cached as HDF5.

Recipe (fast, not a thesis protocol): granular gas at Phi = 0.45, frictional (mu = 0.3)
isotropic strain-rate compression at 1e-6 strain per step until the mean stress reaches
100 kPa (just past frictional jamming), then relaxed under isotropic stress control at 100 kPa (spins quenched) for a fixed
number of steps.  What matters for throughput is a stable contact network (z ~ 4-6)
and the neighbour list of a dense pack, which this gives.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

import grainlab.dem as dem

CACHE = Path(os.environ.get("GRAINLAB_BENCH_CACHE", Path(__file__).resolve().parent / ".cache"))


def dense_packing(n: int, seed: int = 0, settle_steps: int = 20000, verbose: bool = True) -> dem.Simulation:
    """A Simulation holding a dense frictional packing of n glass beads (D1 = 1 mm)."""
    path = CACHE / f"dense_{n}_seed{seed}_v4.h5"
    if path.exists():
        return dem.Simulation.load(path)
    CACHE.mkdir(parents=True, exist_ok=True)
    gas = dem.granular_gas(n, 0.45, 1e-3, seed=seed)
    sim = dem.Simulation(gas, dem.Material(mu=0.3))
    sim._set_control(modes=["strain_rate"] * 3, strain_rate=[1e-6 / sim.dt] * 3)
    sim._advance(lambda: np.trace(sim.stress()) / 3 >= 1e5, None, None, None)
    if verbose:
        print(f"# packing {n}: compressed to Phi={sim.solid_fraction():.3f} z={sim.coordination_number():.2f} "
              f"in {sim.steps} steps", flush=True)
    # Near jamming the compressed pack only holds its stress dynamically: relax it under
    # isotropic stress control at 100 kPa (spins quenched at each test) instead of a fixed cell.
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # a benchmark pack need not be fully in equilibrium
        sim.compress(1e5, "isotropic", inertial_number=1e-2, max_steps=settle_steps)
    if verbose:
        print(f"# packing {n}: settled Phi={sim.solid_fraction():.3f} z={sim.coordination_number():.2f} "
              f"p={np.trace(sim.stress()) / 3:.3g} Pa", flush=True)
    sim.save(path)
    return sim
