"""Discrete element simulations of Hertz-Mindlin spheres in a periodic cell (thesis ch. 4).

* :mod:`~grainlab.dem.material` -- the contact law's parameters, restitution <-> damping.
* :mod:`~grainlab.dem.packing` -- sphere packings, diameters (4.1), granular gases, FCC crystals.
* :mod:`~grainlab.dem.simulation` -- time stepping, strain/stress control, equilibrium, restart.
* :mod:`~grainlab.dem.network` -- the force-carrying contact network, rattlers.
* :mod:`~grainlab.dem.measures` -- internal-state measures: Phi, e, z, z*, x0, force moments,
  fabric (c~2, A2, A4), force anisotropy f~2, the K0 estimate (4.17), friction mobilisation.
* :mod:`~grainlab.dem.elasticity` -- stiffness matrix (A.6), elastic moduli (5.7), Voigt/Reuss
  estimates, DEM probes of the quasi-elastic range (sec. 4.5, ch. 5).
* :mod:`~grainlab.dem.protocols` -- the six preparations DHi, DHo, DLi, DLo, LLi, LLo (sec. 4.3).
* :mod:`~grainlab.dem.oedometer` -- loading programs: stops, equilibrations, records (sec. 4.4-4.6).
* :mod:`~grainlab.dem.campaign` -- states x samples x programs on dask.distributed, resumable.
* :mod:`~grainlab.dem.report` -- Table 4.1 and the chapter-4 figures of a campaign.

The kernels (neighbour lists, contact loop, integrator, stiffness assembly) are C++/OpenMP in
``cpp/include/grainlab/dem``; this package validates inputs and drives them.
"""
from .material import (GLASS, HertzCollision, Material, damping_from_restitution, hertz_collision,
                       restitution_from_damping)
from .packing import MAX_INPUT_OVERLAP, ContactHistory, Packing, agitate, fcc_packing, granular_gas, sample_diameters
from .simulation import (EQUILIBRIUM_TOLERANCES, EquilibriumReport, Simulation, SimulationError, Terminated,
                         clear_stop_request, request_stop, stop_requested)
from .network import ContactNetwork, contact_network, find_rattlers
from .measures import InternalState, internal_state
from .elasticity import (ElasticModuli, FloppyModeError, NotInEquilibriumError, StiffnessMatrix, elastic_moduli,
                         elastic_strain_integral, probe_response, quasi_elastic_range, reuss_estimate,
                         stiffness_matrix, transversely_isotropic, voigt_estimates)
from .protocols import STATES, Preparation, PreparationError, prepare
from .oedometer import THESIS_STOPS, LoadingProgram, ProgramError, read_run, run_program

__all__ = [
    "Material", "GLASS", "HertzCollision", "hertz_collision", "restitution_from_damping", "damping_from_restitution",
    "Packing", "ContactHistory", "fcc_packing", "granular_gas", "agitate", "sample_diameters", "MAX_INPUT_OVERLAP",
    "Simulation", "SimulationError", "EquilibriumReport", "EQUILIBRIUM_TOLERANCES", "Terminated", "request_stop",
    "clear_stop_request", "stop_requested",
    "ContactNetwork", "contact_network", "find_rattlers", "InternalState", "internal_state",
    "StiffnessMatrix", "stiffness_matrix", "ElasticModuli", "elastic_moduli", "transversely_isotropic",
    "voigt_estimates", "reuss_estimate", "probe_response", "quasi_elastic_range", "elastic_strain_integral",
    "NotInEquilibriumError", "FloppyModeError",
    "STATES", "Preparation", "PreparationError", "prepare",
    "THESIS_STOPS", "LoadingProgram", "ProgramError", "run_program", "read_run",
]
