"""Driving the DEM core: time stepping, cell control, equilibrium, checkpoints (thesis sec. 4.2).

A :class:`Simulation` owns the C++ state (``grainlab._core.dem.HertzMindlinSystem``) and runs it
in chunks.  Everything that changes the trajectory is decided on a fixed schedule of absolute
step numbers (multiples of :attr:`Simulation.SCHEDULE`): the time step update, equilibrium tests,
callbacks and checkpoints.  A run continued from a checkpoint therefore replays the
uninterrupted one bit for bit, and the result does not depend on how a user splits calls.

Conventions (the thesis's): stresses and strain rates are positive in compression,
eps_dot_alpha = -Ldot_alpha / L_alpha; velocities are the fluctuating part (sec. 4.2).
"""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .. import _core
from ..io.dem_state import read_state, write_state
from ..io.mesh import write_grains_vtu
from .material import GLASS, Material
from .packing import MAX_INPUT_OVERLAP, ContactHistory, Packing

__all__ = ["Simulation", "SimulationError", "EquilibriumReport", "EQUILIBRIUM_TOLERANCES", "Terminated",
           "request_stop", "clear_stop_request", "stop_requested"]

_Axis = _core.dem.AxisControl

#: The thesis's equilibrium criteria (sec. 4.3), relative to F1 = sigma1 D1^2.
EQUILIBRIUM_TOLERANCES = {"force": 1e-4, "torque": 1e-4, "kinetic_energy": 1e-8, "stress": 1e-4}

#: When equilibrate's end-game aids act (the spin quench, the optional final drag): a test found
#: the largest force below "force" F1 and the static stress error below "stress" (100 and 10
#: times the criteria).
DRAG_ENGAGE = {"force": 1e-2, "stress": 1e-3}


class SimulationError(RuntimeError):
    """The simulation blew up (non-finite state or overlaps beyond any Hertzian range)."""


class Terminated(KeyboardInterrupt):
    """A stop was requested while a simulation ran: SIGTERM (``kill``, a batch scheduler's notice
    before it kills a job: SLURM at the time limit or on ``scancel``) or :func:`request_stop`.

    The run stopped at the end of its current chunk and wrote its checkpoint first, as for
    Ctrl-C; it derives from KeyboardInterrupt so that whatever handles Ctrl-C handles it too,
    and ``except Exception`` does not swallow it.
    """


# Stop requests reach the running chunk loops through one event: a signal handler may only set a
# flag (it runs between bytecodes of the main thread), and simulations driven from other threads
# (a dask worker's task threads) cannot install handlers at all.
_STOP = threading.Event()


def request_stop():
    """Ask every simulation running in this process to checkpoint and raise :class:`Terminated`
    at the end of its current chunk (thread-safe).  A request made while none runs stops the
    next one at its first chunk; :func:`clear_stop_request` withdraws it."""
    _STOP.set()


def clear_stop_request():
    _STOP.clear()


def stop_requested() -> bool:
    return _STOP.is_set()


def sigterm_is_ours() -> bool:
    """Whether this thread may take SIGTERM over: the main thread (the only one that can hold
    handlers), with SIGTERM still at its default action (a handler of the user's or of a
    framework, such as the ``dask worker`` command's, stays in charge)."""
    return threading.current_thread() is threading.main_thread() and \
        signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@contextmanager
def sigterm_handler(handler):
    """While the body runs, SIGTERM calls ``handler(signum, frame)`` instead of killing the
    process, where :func:`sigterm_is_ours`; the default action comes back after."""
    if not sigterm_is_ours():
        yield
        return
    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _stop_on_signal(signum, frame):
    _STOP.set()


@dataclass(frozen=True)
class EquilibriumReport:
    """The equilibrium test of sec. 4.3 at one instant, each figure in the thesis's units."""

    converged: bool
    steps: int                  # steps the call took
    force: float                # max_i |F_i| / F1
    torque: float               # max_i |T_i| / (F1 D1)
    kinetic_energy: float       # (translational + rotational) per grain / (F1 D1)
    stress: float               # max over controlled axes |sigma_aa - target| / target (0 if none)
    stress_scale: float         # sigma1 used for F1

    def __str__(self):
        flag = "equilibrium" if self.converged else "NOT in equilibrium"
        return (f"{flag} after {self.steps} steps: force {self.force:.2e} F1, torque {self.torque:.2e} F1 D1, "
                f"kinetic {self.kinetic_energy:.2e} F1 D1/grain, stress error {self.stress:.2e}")


class Simulation:
    """Hertz-Mindlin spheres in a periodic cell.

    Parameters
    ----------
    packing : Packing
        Initial state (validated: radii, finiteness, overlaps below ``MAX_INPUT_OVERLAP`` = 2 % of
        the smaller diameter, or below the blow-up limit of 10 % for a packing that carries its
        contact history, i.e. continues a simulation, as ``Simulation.packing()`` gives).
    material : Material
    skin : float, optional
        Verlet skin in metres (default 0.1 D1).
    time_step : float, optional
        Fixed time step.  By default it is ``time_step_fraction`` of the shortest linearised
        contact period 2 pi sqrt(m_ij / K_N), updated every :attr:`SCHEDULE` steps from the
        stiffest contact, the stress target and the fastest grain (so a gas gets a step that
        resolves its first collisions).
    time_step_fraction : float
        dt / (2 pi sqrt(m/K)); 0.02 by default.  Velocity Verlet is stable below 1/pi.
    checkpoint : path, optional
        HDF5 file written every ``checkpoint_every`` steps, at the end of each call and when a
        run stops on Ctrl-C, SIGTERM or :func:`request_stop` (at the end of the running chunk).
    progress : bool, optional
        tqdm progress bar (default: when stderr is a terminal).
    """

    SCHEDULE = 100          # steps between time-step updates / tests (restart granularity)
    STABILITY_LIMIT = 1.0 / math.pi
    MAX_OVERLAP_FRACTION = 0.1   # h / D beyond which the state is declared blown up

    def __init__(self, packing: Packing, material: Material = GLASS, *, skin: float | None = None,
                 time_step: float | None = None, time_step_fraction: float = 0.02,
                 checkpoint=None, checkpoint_every: int | None = None, progress: bool | None = None,
                 _storage_order=None, _continued: bool = False):
        if not isinstance(packing, Packing):
            raise TypeError(f"packing must be a grainlab.dem.Packing, got {type(packing).__name__}")
        if not isinstance(material, Material):
            raise TypeError(f"material must be a grainlab.dem.Material, got {type(material).__name__}")
        # A packing that carries its contact history continues a simulation: its overlaps are the
        # deflections of its contacts (h / D ~ kappa^-1 x a few in the force tail: 2.4 % at 31.6 MPa
        # for glass), bounded by the engine's blow-up limit.  A fresh packing is user input: 2 %.
        packing.check_overlaps(self.MAX_OVERLAP_FRACTION if packing.contacts is not None or _continued
                               else MAX_INPUT_OVERLAP)
        if not (0.0 < time_step_fraction < self.STABILITY_LIMIT):
            raise ValueError(f"time_step_fraction must be in (0, 1/pi) for stability, got {time_step_fraction!r}")
        self.d1 = float(packing.d1)
        self.skin = 0.1 * self.d1 if skin is None else float(skin)
        if not (self.skin > 0 and math.isfinite(self.skin)):
            raise ValueError(f"skin must be positive, got {skin!r}")
        if np.any(packing.cell <= 2.0 * (4.0 * packing.radii.max() + self.skin)):
            raise ValueError(f"cell {packing.cell} too small for the Verlet reach 2 D_max + skin on both sides")
        self.time_step_fraction = float(time_step_fraction)
        self._fixed_dt = None if time_step is None else float(time_step)
        if self._fixed_dt is not None and not (self._fixed_dt > 0 and math.isfinite(self._fixed_dt)):
            raise ValueError(f"time_step must be positive, got {time_step!r}")
        self.checkpoint = None if checkpoint is None else os.fspath(checkpoint)
        self.checkpoint_every = checkpoint_every
        if checkpoint_every is not None and (int(checkpoint_every) != checkpoint_every or checkpoint_every < 1):
            raise ValueError(f"checkpoint_every must be a positive number of steps, got {checkpoint_every!r}")
        self.progress = progress

        # Storage order: grains are kept sorted by cell-list bin, so that a grain's neighbours
        # sit near it in memory (the contact loop reads them at every step); users see their
        # own order through _order / _slot.  Fixed at construction: quasi-static runs keep
        # their neighbours, and a checkpoint stores it for an exact restart.
        self._order = (_spatial_order(packing.positions / packing.cell, 4.0 * packing.radii.max() + self.skin, packing.cell)
                       if _storage_order is None else np.asarray(_storage_order, dtype=np.int64))
        self._slot = np.empty_like(self._order)
        self._slot[self._order] = np.arange(self._order.size)
        radii = packing.radii[self._order]
        self._max_radius = float(radii.max())
        self._mass = material.mass(radii)
        self._inertia = material.moment_of_inertia(radii)
        self._core = _core.dem.HertzMindlinSystem(
            np.ascontiguousarray(packing.positions[self._order] / packing.cell), radii, self._mass, self._inertia,
            packing.cell, self.skin)
        self._core.velocities = packing.velocities[self._order]
        self._core.spins = packing.spins[self._order]
        self._material = material
        self._apply_material()
        self._control = {"modes": ["fixed"] * 3, "strain_rate": [0.0] * 3, "target_stress": [0.0] * 3,
                         "cell_mass": float(self._mass.sum()), "cell_damping_ratio": 1.0,
                         "max_strain_rate": math.inf, "drag_rate": 0.0}
        self._apply_control()
        self.dt = self._fixed_dt if self._fixed_dt is not None else 0.0
        if packing.contacts is not None:
            self._restore_contacts(self._to_storage(packing.contacts))
        else:
            self._core.rebuild()
        # dt = 0: the forces of the given state, no time elapsed (a fixed step would add one
        # tangential increment v_t dt from the initial velocities before the first step)
        self._core.compute_forces(0.0)
        if self._fixed_dt is None:
            self.dt = self._automatic_time_step()
        self._check_time_step()

    # ------------------------------------------------------------------ configuration
    @property
    def material(self) -> Material:
        return self._material

    @material.setter
    def material(self, material: Material):
        if not isinstance(material, Material):
            raise TypeError("material must be a grainlab.dem.Material")
        if material.density != self._material.density:
            raise ValueError("the density of a running simulation cannot change (masses are state)")
        self._material = material
        self._apply_material()

    @property
    def friction(self) -> float:
        """Coulomb coefficient mu, switchable during a run (e.g. mu = 0 assembling stages)."""
        return self._material.mu

    @friction.setter
    def friction(self, mu: float):
        self.material = self._material.replace(mu=float(mu))

    def _apply_material(self):
        m = self._material
        self._core.set_law(m.E_tilde, m.kt_over_kn, m.mu, m.zeta)

    def _apply_control(self):
        c = self._control
        self._core.set_control([getattr(_Axis, mode) for mode in c["modes"]], np.asarray(c["strain_rate"], float),
                               np.asarray(c["target_stress"], float), float(c["cell_mass"]),
                               float(c["cell_damping_ratio"]), float(c["max_strain_rate"]))
        self._core.drag_rate = float(c.get("drag_rate", 0.0))     # files before the drag: none

    def _set_control(self, **changes):
        self._control.update(changes)
        self._apply_control()

    # ------------------------------------------------------------------ measures
    @property
    def n(self) -> int:
        return int(self._core.size)

    @property
    def time(self) -> float:
        return float(self._core.time)

    @property
    def steps(self) -> int:
        return int(self._core.steps)

    @property
    def cell(self) -> np.ndarray:
        return np.array(self._core.cell_length)

    @property
    def positions(self) -> np.ndarray:
        return np.array(self._core.reduced_positions)[self._slot] * self.cell

    @property
    def velocities(self) -> np.ndarray:
        """Fluctuating velocities v' (the affine part is strain_rate o x)."""
        return np.array(self._core.velocities)[self._slot]

    @property
    def spins(self) -> np.ndarray:
        return np.array(self._core.spins)[self._slot]

    @property
    def forces(self) -> np.ndarray:
        return np.array(self._core.forces)[self._slot]

    @property
    def torques(self) -> np.ndarray:
        return np.array(self._core.torques)[self._slot]

    @property
    def radii(self) -> np.ndarray:
        return np.array(self._core.radius)[self._slot]

    @property
    def masses(self) -> np.ndarray:
        return self._mass[self._slot]

    @property
    def n_contacts(self) -> int:
        return int(self._core.n_contacts)

    def stress(self) -> np.ndarray:
        """Stress tensor (4.6), kinetic + contact terms, compression positive (Pa)."""
        return np.array(self._core.stress)

    def contact_stress(self) -> np.ndarray:
        return np.array(self._core.contact_stress)

    def static_stress(self) -> np.ndarray:
        """:meth:`stress` less what the contacts' dashpots give the cell's own strain rate: the
        stress the pack keeps once its cell stops.  A light stress-controlled cell can creep at
        the rate whose dashpot forces make up a static stress error; the equilibrium test
        judges this stress.  Computed on the last step of each run and on every call
        from Python."""
        return self.stress() - np.array(self._core.affine_viscous_stress)

    def strain_rate(self) -> np.ndarray:
        """eps_dot_alpha = -Ldot_alpha / L_alpha (compression positive), 1/s."""
        return -np.array(self._core.cell_rate) / self.cell

    def solid_fraction(self) -> float:
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii**3) / np.prod(self.cell))

    def coordination_number(self) -> float:
        """z = 2 N_contacts / N (all grains, rattlers included)."""
        return 2.0 * self.n_contacts / self.n

    def mass_d1(self) -> float:
        """m1, the mass of a grain of diameter D1 (4.5)."""
        return float(self._material.mass(0.5 * self.d1))

    def inertial_number(self, axis: int = 0) -> float:
        """I = |eps_dot| sqrt(m1 / (D1 sigma)) (4.5) on ``axis`` at its current stress."""
        sigma = self.stress()[axis, axis]
        if sigma <= 0:
            return math.inf if self.strain_rate()[axis] != 0 else 0.0
        return float(abs(self.strain_rate()[axis]) * math.sqrt(self.mass_d1() / (self.d1 * sigma)))

    def rate_for_inertial_number(self, inertial_number: float, stress: float) -> float:
        """The strain rate giving inertial number I at stress sigma (4.5)."""
        return float(inertial_number * math.sqrt(self.d1 * stress / self.mass_d1()))

    def stiffness_level(self, axis: int = 0) -> float:
        """kappa = (E~ / sigma_aa)^{2/3} (4.7)."""
        return self._material.stiffness_level(float(self.stress()[axis, axis]))

    def energies(self) -> dict:
        """Kinetic (translational, rotational) and elastic contact energies, J."""
        kt, kr = self._core.kinetic_energy()
        return {"translational": kt, "rotational": kr, "elastic": float(self._core.elastic_energy),
                "total": kt + kr + float(self._core.elastic_energy)}

    def contacts(self) -> dict:
        """Arrays over the contacts, sorted by (i, j) with i < j: i, j, force (on j from i, N),
        normal_force, tangential_force (on j), branch (i -> j, nearest image, m), sliding."""
        c = dict(self._core.pairs(True))
        i, j = self._order[c["i"]], self._order[c["j"]]
        swap = i > j                       # report user indices with i < j: vectors i -> j flip
        for key in ("force", "tangential_force", "branch", "history_normal"):
            c[key] = np.where(swap[:, None], -c[key], c[key])
        c["i"], c["j"] = np.where(swap, j, i), np.where(swap, i, j)
        order = np.lexsort((c["j"], c["i"]))
        return {k: v[order] for k, v in c.items()}

    def set_velocities(self, velocities=None, spins=None):
        """Replace the fluctuating velocities and/or spins (N, 3), e.g. to drive grains kinematically."""
        from .packing import _vectors
        if velocities is not None:
            self._core.velocities = _vectors("velocities", velocities, self.n)[self._order]
        if spins is not None:
            self._core.spins = _vectors("spins", spins, self.n)[self._order]

    def zero_velocities(self):
        """Remove all kinetic energy (velocities and spins set to zero)."""
        self._core.velocities = np.zeros((self.n, 3))
        self._core.spins = np.zeros((self.n, 3))
        self._core.kinetic_stress = np.zeros((3, 3))

    def equilibrium(self, stress_scale: float | None = None) -> EquilibriumReport:
        """The sec. 4.3 criteria now, with F1 = sigma1 D1^2 (sigma1 the control target or sigma_11)."""
        c = self._control
        controlled = [a for a in range(3) if c["modes"][a] == "stress"]
        if stress_scale is None:
            stress_scale = c["target_stress"][controlled[0]] if controlled else float(self.stress()[0, 0])
        if not stress_scale > 0:
            raise ValueError("the equilibrium test needs a positive stress scale (sigma_1 is not positive)")
        f1 = stress_scale * self.d1**2
        force = float(np.max(np.linalg.norm(self.forces, axis=1))) / f1
        torque = float(np.max(np.linalg.norm(self.torques, axis=1))) / (f1 * self.d1)
        e = self.energies()
        kinetic = (e["translational"] + e["rotational"]) / self.n / (f1 * self.d1)
        sigma = self.static_stress()
        err = max((abs(sigma[a, a] - c["target_stress"][a]) / c["target_stress"][a] for a in controlled), default=0.0)
        tol = EQUILIBRIUM_TOLERANCES
        ok = force <= tol["force"] and torque <= tol["torque"] and kinetic <= tol["kinetic_energy"] and err <= tol["stress"]
        return EquilibriumReport(bool(ok), 0, force, torque, kinetic, float(err), float(stress_scale))

    # ------------------------------------------------------------------ time step
    def _automatic_time_step(self) -> float:
        """fraction x 2 pi / sqrt(max K_N/m) over contacts, the stress target and the fastest grain."""
        m = self._material
        k_over_m = float(self._core.max_kn_over_mass)
        r_min = float(self.radii.min())
        m_pair = float(m.mass(r_min)) / 2.0
        d_min = 2.0 * r_min                       # d_ij of two smallest grains
        targets = [t for t, mode in zip(self._control["target_stress"], self._control["modes"]) if mode == "stress"]
        sigma = max([float(np.max(np.abs(np.diag(self.stress()))))] + targets)
        if sigma > 0:
            # Contact forces reach ~10 <F_N> ~ 10 sigma D^2 in the tail of the force distribution.
            force = 10.0 * sigma * self.d1**2
            kn = 3.0 ** (1.0 / 3.0) / 2.0 * m.E_tilde ** (2.0 / 3.0) * d_min ** (1.0 / 3.0) * force ** (1.0 / 3.0)
            k_over_m = max(k_over_m, kn / m_pair)
        v_max = float(np.max(np.linalg.norm(self.velocities, axis=1))) if self.n else 0.0
        v_max += float(np.max(np.abs(self.strain_rate()) * self.cell))
        if v_max > 0:
            k = m.E_tilde * math.sqrt(d_min) / 3.0
            h_max = (5.0 * m_pair * (2.0 * v_max) ** 2 / (4.0 * k)) ** 0.4
            k_over_m = max(k_over_m, 1.5 * k * math.sqrt(h_max) / m_pair)
        if k_over_m == 0.0:
            # Nothing moves and nothing touches: any step is exact; take one for a 1e-3 D1 overlap.
            k_over_m = m.E_tilde * math.sqrt(d_min * 1e-3 * self.d1) / 2.0 / m_pair
        return self.time_step_fraction * 2.0 * math.pi / math.sqrt(k_over_m)

    def _check_time_step(self):
        k_over_m = float(self._core.max_kn_over_mass)
        if k_over_m > 0 and self.dt * math.sqrt(k_over_m) / (2.0 * math.pi) > self.STABILITY_LIMIT:
            limit = self.STABILITY_LIMIT * 2.0 * math.pi / math.sqrt(k_over_m)
            raise ValueError(f"time step {self.dt:.3g} s is above the stability limit {limit:.3g} s "
                             "(1/pi of the stiffest contact period)")

    # ------------------------------------------------------------------ running
    def run(self, steps: int | None = None, time: float | None = None, callback=None, every: int | None = None):
        """Advance ``steps`` steps or ``time`` seconds with the current cell control.

        ``callback(sim)`` is called every ``every`` steps (absolute step numbers).
        """
        if (steps is None) == (time is None):
            raise ValueError("give exactly one of steps or time")
        if steps is not None:
            if int(steps) != steps or steps < 0:
                raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
            end = self.steps + int(steps)
            self._advance(lambda: self.steps >= end, end - self.steps, callback, every, stop_at=end)
        else:
            if not (time >= 0 and math.isfinite(time)):
                raise ValueError(f"time must be finite and >= 0, got {time!r}")
            t_end = self.time + float(time)
            self._advance(lambda: self.time >= t_end * (1.0 - 1e-15), None, callback, every, time_end=t_end)
        return self

    def strain(self, rate: float | None = None, axis: int = 0, *, inertial_number: float | None = None,
               amount: float | None = None, steps: int | None = None, time: float | None = None,
               callback=None, every: int | None = None):
        """Strain-rate control of one axis, the others fixed (oedometric for axis 0).

        ``rate`` is eps_dot = -Ldot/L in 1/s (> 0 compresses), or give ``inertial_number`` for
        eps_dot = I sqrt(D1 sigma / m1) at the axis's current stress (sign of I: compress > 0).
        Stops after ``amount`` of logarithmic strain ln(L0/L) (signed like the rate), ``steps``
        or ``time``.
        """
        axis = _check_axis(axis)
        if (rate is None) == (inertial_number is None):
            raise ValueError("give exactly one of rate or inertial_number")
        if inertial_number is not None:
            sigma = float(self.stress()[axis, axis])
            if sigma <= 0:
                raise ValueError("a rate from an inertial number needs a positive stress on the axis")
            rate = math.copysign(self.rate_for_inertial_number(abs(inertial_number), sigma), inertial_number)
        if not math.isfinite(rate):
            raise ValueError(f"rate must be finite, got {rate!r}")
        if sum(x is not None for x in (amount, steps, time)) != 1:
            raise ValueError("give exactly one of amount, steps or time")
        modes = ["fixed"] * 3
        modes[axis] = "strain_rate"
        rates = [0.0] * 3
        rates[axis] = float(rate)
        self._set_control(modes=modes, strain_rate=rates, max_strain_rate=math.inf)
        if amount is not None:
            if amount * rate <= 0:
                raise ValueError("amount must have the sign of the rate")
            l0 = self.cell[axis]
            self._advance(lambda: abs(math.log(l0 / self.cell[axis])) >= abs(amount), None, callback, every)
            return self
        return self.run(steps=steps, time=time, callback=callback, every=every)

    def strain_to_stress(self, target_stress: float, *, inertial_number: float, axis: int = 0,
                         max_steps: int | None = None, callback=None, every: int | None = None) -> int:
        """Strain-rate control of ``axis`` (the others fixed) until sigma_aa reaches ``target_stress``.

        Compresses if the target is above the current stress, extends if below.  The rate keeps
        the inertial number (4.5) at the current stress, eps_dot = I sqrt(D1 sigma_aa / m1),
        re-evaluated every :attr:`SCHEDULE` steps (as the thesis's I = 1e-5 loading and 1e-6
        unloading), so the path is the same however a run is split or resumed.  The crossing
        is detected at those boundaries: the stress overshoots by at most one schedule's
        increment.  Returns the steps taken.
        """
        if not (target_stress > 0 and math.isfinite(target_stress)):
            raise ValueError(f"target_stress must be positive and finite, got {target_stress!r}")
        if not (inertial_number > 0 and math.isfinite(inertial_number)):
            raise ValueError(f"inertial_number must be positive, got {inertial_number!r}")
        axis = _check_axis(axis)
        sigma0 = float(self.stress()[axis, axis])
        direction = 1.0 if target_stress > sigma0 else -1.0
        floor = 1e-3 * target_stress   # a rate even if the stress drops to ~0 (a function of the call only: resumable)

        def set_rate():
            sigma = max(float(self.stress()[axis, axis]), floor)
            rates = [0.0] * 3
            rates[axis] = direction * self.rate_for_inertial_number(inertial_number, sigma)
            modes = ["fixed"] * 3
            modes[axis] = "strain_rate"
            self._set_control(modes=modes, strain_rate=rates, max_strain_rate=math.inf)

        start = self.steps
        # A loose pack can lose all its contacts under a small strain increment (a collapse, as
        # a fragile loose frictional state may): the stress then stays ~0 until the pack is
        # compressed to a new jamming density, so stop with the reason instead of running on.
        collapse = 1e-2 * min(target_stress, sigma0) if sigma0 > 0 else 0.0

        def done():
            sigma = float(self.stress()[axis, axis])
            if (sigma - target_stress) * direction >= 0.0:
                return True
            if sigma < collapse:
                raise SimulationError(
                    f"the packing collapsed: sigma_{axis + 1}{axis + 1} fell from {sigma0:.4g} Pa to {sigma:.3g} Pa "
                    f"{self.steps - start} steps into a strain-controlled path to {target_stress:.4g} Pa "
                    f"(z = {self.coordination_number():.2f}); the state is unstable on this path")
            set_rate()
            return False

        set_rate()
        self._advance(done, max_steps, callback, every, test_every=self.SCHEDULE)
        if max_steps is not None and (float(self.stress()[axis, axis]) - target_stress) * direction < 0.0:
            warnings.warn(f"Simulation.strain_to_stress: sigma_{axis + 1}{axis + 1} = {self.stress()[axis, axis]:.4g} Pa "
                          f"has not reached {target_stress:.4g} Pa after {max_steps} steps", RuntimeWarning, stacklevel=2)
        return self.steps - start

    def compress(self, target_stress: float, mode: str = "oedometric", *, inertial_number: float = 1e-3,
                 axis: int = 0, max_steps: int | None = None, callback=None, every: int | None = None,
                 cell_mass: float | None = None, quench_spins: bool = True,
                 final_drag: float = 0.0) -> EquilibriumReport:
        """Stress control to ``target_stress`` (Pa) and on to equilibrium (sec. 4.2-4.3).

        ``mode="oedometric"``: sigma_aa on ``axis`` only, the other lengths fixed;
        ``"isotropic"``: all three.  Each controlled length obeys
        M d2L/dt2 = A (sigma_aa - target) - c dL/dt, with M the total grain mass (default),
        c critical for the cell mode estimated from the contact stiffnesses (Voigt), and
        |eps_dot| capped at the rate of ``inertial_number`` at the target stress (4.5).
        Returns the equilibrium report (warns if ``max_steps`` ran out first); ``quench_spins``
        and ``final_drag`` as in :meth:`equilibrate`.
        """
        if not (target_stress > 0 and math.isfinite(target_stress)):
            raise ValueError(f"target_stress must be positive, got {target_stress!r}")
        if mode not in ("oedometric", "isotropic"):
            raise ValueError(f"mode must be 'oedometric' or 'isotropic', got {mode!r}")
        if not inertial_number > 0:
            raise ValueError(f"inertial_number must be positive, got {inertial_number!r}")
        axis = _check_axis(axis)
        axes = [axis] if mode == "oedometric" else [0, 1, 2]
        modes = ["stress" if a in axes else "fixed" for a in range(3)]
        targets = [float(target_stress) if a in axes else 0.0 for a in range(3)]
        self._set_control(modes=modes, target_stress=targets,
                          max_strain_rate=self.rate_for_inertial_number(inertial_number, target_stress),
                          cell_mass=float(self._mass.sum()) if cell_mass is None else float(cell_mass))
        return self.equilibrate(max_steps=max_steps, callback=callback, every=every, quench_spins=quench_spins,
                                final_drag=final_drag)

    def equilibrate(self, *, max_steps: int | None = None, callback=None, every: int | None = None,
                    quench_spins: bool = True, final_drag: float = 0.0) -> EquilibriumReport:
        """Run until the sec. 4.3 equilibrium criteria hold.

        Stress-controlled axes keep their targets; if nothing is stress controlled, the axial
        length (axis 0) is put under stress control at the current sigma_11 and the others are
        fixed, as when a strain-controlled loading path is stopped to record a configuration.

        ``quench_spins``: the model has no rolling or twisting resistance, so rolling
        mechanisms (rattlers, chains, loosely held clusters) keep their spin forever and the
        kinetic criterion could never be met.  So at each test (every :attr:`SCHEDULE` steps)
        that finds the pack near equilibrium (as for the drag below: forces below
        :data:`DRAG_ENGAGE` ``["force"]`` F1, static stress error below ``["stress"]``) with
        the kinetic criterion failing, all spins are set to zero.  The quench only removes
        kinetic energy, so the state it leads to is a static equilibrium of the same model.
        Measured on a 500-grain pack at 10 kPa: 7.4e-7 F1 D1 per grain left after 6e5 steps
        without it (99 % rotational, in rattlers and 2-3 contact grains), equilibrium 1100 steps
        after switching it on.  Only then, for two reasons: during a compression a quench every
        few contact periods acts as a rolling resistance; and a frictional pack whose last
        imbalance sits on a few grains with a contact at the Coulomb limit must turn them to
        find its equilibrium.  The N = 4000 DLi, seed 1, from one checkpoint (force 1.5e-4 F1,
        torque 3.1e-4 F1 D1, kinetic energy 3e-13 F1 D1 per grain): quench at every test, no
        drag: unchanged after 0.25 M steps; no quench, drag: unchanged after 60 k; neither:
        equilibrium 32 k steps on.

        ``final_drag`` (off by default): while a test finds the pack close to equilibrium
        (forces below :data:`DRAG_ENGAGE` ``["force"]`` F1 and a static stress error below
        ``["stress"]``), the grains' velocities and spins feel a drag dv/dt = -gamma v with
        gamma dt = ``final_drag``; it is off again whenever a test finds them farther (a
        rearrangement runs undragged) and when this call returns.  The normal dashpots damp a
        mode of frequency omega at zeta omega^2 / omega_c, so the slowest modes of a large
        pack (omega ~ omega_c / 170 at N = 4000) are nearly undamped and the last two decades
        of force residual take most of a preparation's steps; a drag near critical for them
        (gamma ~ 2 omega_slow, gamma dt ~ 1e-3) ends that phase sooner.  The state reached is
        a static equilibrium of the same model by the same criteria.
        """
        c = self._control
        if "stress" not in c["modes"]:
            sigma = float(self.stress()[0, 0])
            if sigma <= 0:
                raise ValueError("equilibrate needs a stress target or a positive sigma_11")
            self._set_control(modes=["stress", "fixed", "fixed"], target_stress=[sigma, 0.0, 0.0],
                              max_strain_rate=self.rate_for_inertial_number(1e-5, sigma))
        start = self.steps
        state = {}

        if not (final_drag >= 0.0 and math.isfinite(final_drag) and final_drag < 0.1):
            raise ValueError(f"final_drag is gamma dt, in [0, 0.1); got {final_drag!r}")

        def done():
            report = state["report"] = self.equilibrium()
            near = report.force <= DRAG_ENGAGE["force"] and report.stress <= DRAG_ENGAGE["stress"]
            if quench_spins and near and report.kinetic_energy > EQUILIBRIUM_TOLERANCES["kinetic_energy"]:
                self._core.spins = np.zeros((self.n, 3))
            # decided afresh at every test, the first included: a checkpoint taken while a drag
            # acted carries its rate, which a resumed call without final_drag must not keep
            drag = final_drag / self.dt if final_drag > 0.0 and near and not report.converged else 0.0
            if drag != self._control.get("drag_rate", 0.0):
                self._set_control(drag_rate=drag)
            return report.converged

        try:
            self._advance(done, max_steps, callback, every, test_every=self.SCHEDULE)
        finally:
            if self._control.get("drag_rate", 0.0):
                self._set_control(drag_rate=0.0)
        report = state.get("report") or self.equilibrium()
        report = EquilibriumReport(report.converged, self.steps - start, report.force, report.torque,
                                   report.kinetic_energy, report.stress, report.stress_scale)
        if not report.converged:
            warnings.warn(f"Simulation.equilibrate: {report}", RuntimeWarning, stacklevel=2)
        return report

    def _advance(self, done, max_steps, callback, every, stop_at=None, time_end=None, test_every=1):
        """The chunked loop.  ``done()`` is tested at chunk ends (every ``test_every`` steps)."""
        if every is not None and (int(every) != every or every < 1):
            raise ValueError(f"every must be a positive number of steps, got {every!r}")
        if callback is not None and not callable(callback):
            raise TypeError("callback must be callable")
        start = self.steps
        bar = self._progress_bar(max_steps)
        try:
            with sigterm_handler(_stop_on_signal):
                self._advance_chunks(done, max_steps, callback, every, stop_at, time_end, test_every, start, bar)
        except KeyboardInterrupt:          # Ctrl-C, or Terminated (SIGTERM, request_stop)
            if self.checkpoint:
                self.save(self.checkpoint, overwrite=True)
            raise
        finally:
            if bar is not None:
                bar.close()
        if self.checkpoint:
            self.save(self.checkpoint, overwrite=True)

    def _advance_chunks(self, done, max_steps, callback, every, stop_at, time_end, test_every, start, bar):
        sched = self.SCHEDULE
        test_now = True
        while not (test_now and done()):
            if max_steps is not None and self.steps - start >= max_steps:
                break
            if self.steps % sched == 0 and self._fixed_dt is None:
                self.dt = self._automatic_time_step()
            chunk = sched - self.steps % sched
            for boundary in (every, self.checkpoint_every, test_every if test_every > 1 else None):
                if boundary:
                    chunk = min(chunk, int(boundary) - self.steps % int(boundary))
            if stop_at is not None:
                chunk = min(chunk, stop_at - self.steps)
            if max_steps is not None:
                chunk = min(chunk, start + max_steps - self.steps)
            if time_end is not None:
                left = math.ceil((time_end - self.time) / self.dt - 1e-9)
                chunk = max(1, min(chunk, left))
            ok = self._core.run(int(chunk), float(self.dt))
            self._check_health(ok)
            if bar is not None:
                bar.update(chunk)
            if callback is not None and every and self.steps % int(every) == 0:
                callback(self)
            if self.checkpoint and self.checkpoint_every and self.steps % int(self.checkpoint_every) == 0:
                self.save(self.checkpoint, overwrite=True)
            if _STOP.is_set():
                if threading.current_thread() is threading.main_thread():
                    _STOP.clear()          # consumed; other threads' runs each see it (a campaign clears it per task)
                where = (f"the checkpoint {self.checkpoint} holds it" if self.checkpoint
                         else "no checkpoint file was set")
                raise Terminated(f"stop requested (SIGTERM or request_stop): stopped at step {self.steps}; {where}")
            test_now = test_every == 1 or self.steps % test_every == 0

    def _check_health(self, ok: bool):
        if not ok:
            raise SimulationError(
                f"the state became non-finite near step {self.steps} (time step {self.dt:.3g} s); "
                "the last checkpoint was not touched")
        reach = 2.0 * (4.0 * self._max_radius + self.skin)
        if np.any(self.cell <= reach):
            # the cell lists would miss contacts through two periodic images
            raise SimulationError(
                f"the cell shrank to {self.cell} m at step {self.steps}, below the Verlet reach {reach:.4g} m "
                "(2 D_max + skin on both sides): use more grains; the last checkpoint was not touched")
        frac = float(self._core.max_overlap_fraction)
        if frac > self.MAX_OVERLAP_FRACTION:
            raise SimulationError(
                f"an overlap reached {frac:.3g} of a diameter at step {self.steps}: the simulation exploded "
                f"(time step {self.dt:.3g} s too large, or a control too fast); the last checkpoint was not touched")
        if self._fixed_dt is not None:
            try:
                self._check_time_step()
            except ValueError as err:
                raise SimulationError(str(err)) from None

    def _progress_bar(self, total):
        show = self.progress if self.progress is not None else (sys.stderr.isatty() and (total or 0) > 20000)
        if not show:
            return None
        from tqdm.auto import tqdm
        return tqdm(total=total, unit="step", desc="DEM", leave=False)

    # ------------------------------------------------------------------ state
    def packing(self, with_contacts: bool = True) -> Packing:
        """A snapshot of the grains (with the contact history for an exact restart)."""
        return Packing(self.positions, self.radii, self.cell, self.velocities, self.spins, d1=self.d1,
                       contacts=self._from_storage(self._contact_history()) if with_contacts else None)

    def _contact_history(self) -> ContactHistory:
        """The Verlet list and its history, in storage order."""
        s = self._core.list_state()
        return ContactHistory(np.asarray(s["i"]), np.asarray(s["j"]), np.asarray(s["tangential_force"]),
                              np.asarray(s["history_normal"]), np.asarray(s["tangential_stiffness"]),
                              np.asarray(s["reference"]), np.asarray(s["reference_length"]), int(s["builds"]))

    @staticmethod
    def _relabel(c: ContactHistory, new_index, reference) -> ContactHistory:
        """Pairs renumbered by ``new_index``, put back to i < j (the pair's vectors, defined from
        i to j, change sign when i and j swap) and sorted as the list requires."""
        i, j = new_index[np.asarray(c.i)], new_index[np.asarray(c.j)]
        swap = i > j
        sign = np.where(swap, -1.0, 1.0)[:, None]
        i, j = np.where(swap, j, i), np.where(swap, i, j)
        order = np.lexsort((j, i))
        return ContactHistory(i[order], j[order], (np.asarray(c.tangential_force) * sign)[order],
                              (np.asarray(c.history_normal) * sign)[order], np.asarray(c.tangential_stiffness)[order],
                              reference, np.asarray(c.reference_length), c.builds)

    def _to_storage(self, c: ContactHistory) -> ContactHistory:
        return self._relabel(c, self._slot, np.asarray(c.reference)[self._order])

    def _from_storage(self, c: ContactHistory) -> ContactHistory:
        return self._relabel(c, self._order, np.asarray(c.reference)[self._slot])

    def _restore_contacts(self, c: ContactHistory):
        self._core.restore_list(np.asarray(c.i, np.int64), np.asarray(c.j, np.int64),
                                np.asarray(c.tangential_force, float), np.asarray(c.history_normal, float),
                                np.asarray(c.tangential_stiffness, float), np.asarray(c.reference, float),
                                np.asarray(c.reference_length, float), int(c.builds))

    def _state(self) -> dict:
        c = self._contact_history()
        m = self._material
        return {
            "attrs": {"time": self.time, "steps": self.steps, "time_step": self.dt, "d1": self.d1,
                      "material": {"E": m.E, "nu": m.nu, "mu": m.mu, "density": m.density, "damping_ratio": m.zeta},
                      "settings": {"skin": self.skin, "time_step_fraction": self.time_step_fraction,
                                   "fixed_time_step": self._fixed_dt},
                      "control": self._control},
            "groups": {
                # in storage order, with the order itself (user index of each stored grain)
                "grains": {"reduced_positions": np.array(self._core.reduced_positions),
                           "velocities": np.array(self._core.velocities), "spins": np.array(self._core.spins),
                           "forces": np.array(self._core.forces), "torques": np.array(self._core.torques),
                           "radii": np.array(self._core.radius), "storage_order": self._order},
                "cell": {"length": self.cell, "rate": np.array(self._core.cell_rate)},
                "measures": {"contact_stress": np.array(self._core.contact_stress),
                             "kinetic_stress": np.array(self._core.kinetic_stress),
                             "voigt_modulus": np.array(self._core.voigt_modulus),
                             "affine_viscosity": np.array(self._core.affine_viscosity),
                             "affine_viscous_stress": np.array(self._core.affine_viscous_stress)},
                "contacts": {"i": c.i, "j": c.j, "tangential_force": c.tangential_force,
                             "history_normal": c.history_normal, "tangential_stiffness": c.tangential_stiffness,
                             "reference": c.reference, "reference_length": c.reference_length, "builds": c.builds},
            },
        }

    def save(self, path, overwrite: bool = False) -> None:
        """Write the full state to HDF5 (atomic; refuses a non-finite state)."""
        state = self._state()
        for name, arrays in state["groups"].items():
            for key, value in arrays.items():
                if isinstance(value, np.ndarray) and value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                    raise SimulationError(f"refusing to save a non-finite state ({name}/{key})")
        write_state(path, state, overwrite=overwrite)

    @classmethod
    def load(cls, path, *, group: str = "/", checkpoint=None, checkpoint_every: int | None = None,
             progress: bool | None = None) -> "Simulation":
        """Restore a saved state (the file's root, or ``group``, e.g. ``"records/003/state"`` of
        an oedometer run); continuing it reproduces the uninterrupted run bit for bit."""
        st = read_state(path, group)
        a, g = st["attrs"], st["groups"]
        mat = Material(**a["material"])
        grains, cell = g["grains"], g["cell"]
        c = g["contacts"]
        contacts = ContactHistory(c["i"], c["j"], c["tangential_force"], c["history_normal"],
                                  c["tangential_stiffness"], c["reference"], c["reference_length"], int(c["builds"]))
        packing = Packing(grains["reduced_positions"] * cell["length"], grains["radii"], cell["length"],
                          grains["velocities"], grains["spins"], d1=float(a["d1"]))
        settings = a["settings"]
        n = packing.n
        sim = cls(packing, mat, skin=settings["skin"], time_step=settings["fixed_time_step"],
                  time_step_fraction=settings["time_step_fraction"], checkpoint=checkpoint,
                  checkpoint_every=checkpoint_every, progress=progress, _storage_order=np.arange(n), _continued=True)
        # the file is in storage order (files written before the order existed: identity)
        sim._order = np.asarray(grains.get("storage_order", np.arange(n)), dtype=np.int64)
        sim._slot = np.empty_like(sim._order)
        sim._slot[sim._order] = np.arange(n)
        core = sim._core
        core.reduced_positions = grains["reduced_positions"]   # exact bits, not (x / L)
        core.cell_length = cell["length"]
        core.cell_rate = cell["rate"]
        core.forces = grains["forces"]
        core.torques = grains["torques"]
        core.contact_stress = g["measures"]["contact_stress"]
        core.kinetic_stress = g["measures"]["kinetic_stress"]
        core.voigt_modulus = g["measures"]["voigt_modulus"]
        # files written before the implicit dashpot term: zero, the first step as then
        core.affine_viscosity = g["measures"].get("affine_viscosity", np.zeros(3))
        core.affine_viscous_stress = g["measures"].get("affine_viscous_stress", np.zeros((3, 3)))
        core.time = float(a["time"])
        core.steps = int(a["steps"])
        sim._restore_contacts(contacts)
        sim._control = dict(a["control"])
        sim._apply_control()
        sim.dt = float(a["time_step"])
        return sim

    def to_vtu(self, path) -> None:
        """Grains as VTU points with radius, velocity, spin, force and torque fields (meshio)."""
        write_grains_vtu(path, self.positions, self.radii, velocity=self.velocities, spin=self.spins,
                         force=self.forces, torque=self.torques)


def _spatial_order(reduced, width, cell):
    """Grains sorted by cell-list bin (bins about ``width`` wide), grain index within a bin."""
    nb = np.maximum(1, (np.asarray(cell) // width).astype(np.int64))
    b = np.minimum((reduced * nb).astype(np.int64), nb - 1)
    return np.lexsort((np.arange(len(reduced)), b[:, 2], b[:, 1], b[:, 0])).astype(np.int64)


def _check_axis(axis):
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    return int(axis)
