"""Regenerate the small equilibrated packings the tests load (run from the repository root):

    PYTHONPATH=python python tests/data/make_packings.py [name ...]

They are made by the DEM engine and stored because equilibrating even 200 grains takes minutes:
``frictional_200.h5`` -- a granular gas (Phi = 0.45, seed 3) compressed isotropically to
10 kPa with mu = 0.3 at I <= 1e-2 until the sec. 4.3 criteria hold (an LLi-type state with
mobilised friction), saved as a full Simulation state (exact restart);
``frictionless_then_frictional_200.h5`` -- the same gas compressed with mu = 0, then mu = 0.3
switched on and equilibrated (a DHi-type state: the tangential forces start from zero, so
none is at the Coulomb limit and a small probe stays elastic).
"""
from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import grainlab.dem as dem

HERE = Path(__file__).resolve().parent


def frictional_200(path: Path) -> None:
    t0 = time.perf_counter()
    gas = dem.granular_gas(200, 0.45, 1e-3, seed=3)
    sim = dem.Simulation(gas, dem.Material(mu=0.3), progress=False)
    report = sim.compress(1e4, "isotropic", inertial_number=1e-2, max_steps=3_000_000)
    if not report.converged:
        sys.exit(f"not converged: {report}")
    sim.save(path, overwrite=True)
    print(f"{path.name}: {report}; Phi = {sim.solid_fraction():.4f}, z = {sim.coordination_number():.3f} "
          f"({time.perf_counter() - t0:.0f} s)")




def frictionless_then_frictional_200(path: Path) -> None:
    """DHi-like: the same gas compressed isotropically with mu = 0 at I <= 1e-2, then mu = 0.3
    and equilibrated (tangential forces start from zero, so no contact is at the Coulomb limit)."""
    t0 = time.perf_counter()
    gas = dem.granular_gas(200, 0.45, 1e-3, seed=3)
    sim = dem.Simulation(gas, dem.Material(mu=0.0), progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        first = sim.compress(1e4, "isotropic", inertial_number=1e-2, max_steps=400_000)
    sim.friction = 0.3
    report = sim.equilibrate(max_steps=3_000_000)
    if not report.converged:
        sys.exit(f"not converged: {report}")
    sim.save(path, overwrite=True)
    print(f"{path.name}: mu = 0 stage {first}; {report}; Phi = {sim.solid_fraction():.4f}, "
          f"z = {sim.coordination_number():.3f} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    which = sys.argv[1:] or ["frictional_200", "frictionless_then_frictional_200"]
    for name in which:
        globals()[name](HERE / f"{name}.h5")
