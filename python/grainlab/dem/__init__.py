"""Discrete element simulations of Hertz-Mindlin spheres in a periodic cell (thesis ch. 4).

* :mod:`~grainlab.dem.material` -- the contact law's parameters, restitution <-> damping.
* :mod:`~grainlab.dem.packing` -- sphere packings, diameters (4.1), granular gases, FCC crystals.
* :mod:`~grainlab.dem.simulation` -- time stepping, strain/stress control, equilibrium, restart.

The kernels (neighbour lists, contact loop, integrator) are C++/OpenMP in
``cpp/include/grainlab/dem``; this package validates inputs and drives them.
"""
from .material import (GLASS, HertzCollision, Material, damping_from_restitution, hertz_collision,
                       restitution_from_damping)
from .packing import MAX_INPUT_OVERLAP, ContactHistory, Packing, fcc_packing, granular_gas, sample_diameters
from .simulation import EQUILIBRIUM_TOLERANCES, EquilibriumReport, Simulation, SimulationError

__all__ = [
    "Material", "GLASS", "HertzCollision", "hertz_collision", "restitution_from_damping", "damping_from_restitution",
    "Packing", "ContactHistory", "fcc_packing", "granular_gas", "sample_diameters", "MAX_INPUT_OVERLAP",
    "Simulation", "SimulationError", "EquilibriumReport", "EQUILIBRIUM_TOLERANCES",
]
