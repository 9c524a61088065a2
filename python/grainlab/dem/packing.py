"""Sphere packings in a periodic cuboid cell: the state a DEM simulation starts from and returns.

Positions are in metres inside the cell [0, L1) x [0, L2) x [0, L3); velocities are the
fluctuating (periodic) part of the grain velocities, the affine part being carried by the cell
(thesis sec. 4.2).  Diameters follow (4.1), uniform by volume on [D1, ratio D1].
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from .._validation import float_array, per_axis
from .material import GLASS, Material

__all__ = ["Packing", "ContactHistory", "sample_diameters", "fcc_packing", "granular_gas", "agitate", "MAX_INPUT_OVERLAP"]

#: Largest overlap, as a fraction of the smaller diameter, accepted in an input packing.  Hertz
#: deflections are ~ D / kappa (4.7): 0.55 % at 31.6 MPa for glass, so 2 % leaves room for any
#: stress the model is meant for while catching spheres placed on top of each other.
MAX_INPUT_OVERLAP = 0.02


@dataclass
class ContactHistory:
    """The Verlet list of a simulation with each pair's tangential-force history.

    Saved with a packing so that a simulation restarted from it continues bit for bit.
    """

    i: np.ndarray
    j: np.ndarray
    tangential_force: np.ndarray
    history_normal: np.ndarray
    tangential_stiffness: np.ndarray
    reference: np.ndarray            # reduced positions at the list's build
    reference_length: np.ndarray     # cell lengths at the list's build
    builds: int = 0


@dataclass
class Packing:
    """Spheres in a periodic cell (SI units).

    ``d1`` is the diameter scale D1 of (4.1) used for the inertial number (4.5) and the
    equilibrium tolerances; it defaults to the smallest diameter.
    """

    positions: np.ndarray
    radii: np.ndarray
    cell: np.ndarray
    velocities: np.ndarray | None = None
    spins: np.ndarray | None = None
    d1: float | None = None
    contacts: ContactHistory | None = field(default=None, repr=False)

    def __post_init__(self):
        self.radii = float_array("radii", self.radii, 1).astype(np.float64)
        n = self.radii.size
        if np.any(self.radii <= 0):
            raise ValueError(f"radii must be positive; {int(np.sum(self.radii <= 0))} are not")
        self.cell = per_axis("cell lengths", self.cell, 3, positive=True)
        self.positions = _vectors("positions", self.positions, n)
        self.velocities = np.zeros((n, 3)) if self.velocities is None else _vectors("velocities", self.velocities, n)
        self.spins = np.zeros((n, 3)) if self.spins is None else _vectors("spins", self.spins, n)
        self.positions = np.mod(self.positions, self.cell)
        self.positions[self.positions >= self.cell] = 0.0  # mod of -tiny rounds to L
        if self.d1 is None:
            self.d1 = float(2.0 * self.radii.min())
        elif not (np.isfinite(self.d1) and self.d1 > 0):
            raise ValueError(f"d1 must be a positive diameter, got {self.d1!r}")
        reach = 2.0 * (2.0 * self.radii.max())
        if np.any(self.cell <= reach):
            raise ValueError(
                f"cell lengths {self.cell} must exceed twice the largest diameter ({reach:.4g}): a pair "
                "would otherwise touch through two periodic images")

    @property
    def n(self) -> int:
        return int(self.radii.size)

    @property
    def volume(self) -> float:
        return float(np.prod(self.cell))

    def solid_fraction(self) -> float:
        """Phi = sum of sphere volumes / cell volume (overlaps neglected, ~ 1/kappa)."""
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii**3) / self.volume)

    def overlaps(self, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs (i < j) closer than R_i + R_j + margin, nearest periodic image: (i, j, h)."""
        tree = cKDTree(self.positions, boxsize=self.cell)
        pairs = tree.query_pairs(2.0 * self.radii.max() + margin, output_type="ndarray")
        if pairs.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        i, j = pairs[:, 0], pairs[:, 1]
        d = self.positions[j] - self.positions[i]
        d -= self.cell * np.round(d / self.cell)
        h = self.radii[i] + self.radii[j] - np.linalg.norm(d, axis=1)
        keep = h > -margin
        order = np.lexsort((j[keep], i[keep]))
        return i[keep][order], j[keep][order], h[keep][order]

    def check_overlaps(self, max_overlap: float = MAX_INPUT_OVERLAP) -> None:
        """Raise if a pair overlaps by more than ``max_overlap`` times the smaller diameter."""
        i, j, h = self.overlaps()
        if h.size == 0:
            return
        frac = h / (2.0 * np.minimum(self.radii[i], self.radii[j]))
        worst = int(np.argmax(frac))
        if frac[worst] > max_overlap:
            raise ValueError(
                f"grains {i[worst]} and {j[worst]} overlap by {frac[worst]:.3g} of the smaller diameter "
                f"(allowed {max_overlap:g}); {int(np.sum(frac > max_overlap))} pairs exceed it")

    def copy(self) -> "Packing":
        return replace(self, positions=self.positions.copy(), radii=self.radii.copy(), cell=self.cell.copy(),
                       velocities=self.velocities.copy(), spins=self.spins.copy(), contacts=self.contacts)


def _vectors(name, value, n):
    a = float_array(name, value, 2).astype(np.float64)
    if a.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), got {a.shape}")
    return np.ascontiguousarray(a)


def sample_diameters(n: int, d1: float, ratio: float = 1.2, rng=None) -> np.ndarray:
    """n diameters with the pdf (4.1) on [d1, ratio d1]: uniform by volume.

    The cdf of (4.1) is P(D) = (1/d1^2 - 1/D^2) / (1/d1^2 - 1/d2^2), inverted in closed form.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not (d1 > 0 and np.isfinite(d1)):
        raise ValueError(f"d1 must be positive, got {d1!r}")
    if not ratio >= 1.0:
        raise ValueError(f"ratio must be >= 1, got {ratio!r}")
    rng = np.random.default_rng(rng)
    if ratio == 1.0:
        return np.full(int(n), float(d1))
    d2 = ratio * d1
    u = rng.random(int(n))
    return 1.0 / np.sqrt(1.0 / d1**2 - u * (1.0 / d1**2 - 1.0 / d2**2))


def fcc_packing(cells_per_side: int | tuple[int, int, int], diameter: float, lattice_constant: float | None = None) -> Packing:
    """A face-centred cubic crystal of equal spheres (conventional cube of side a, 4 per cube).

    With the default a = sqrt(2) D the spheres just touch (Phi = 0.7405); a smaller a compresses
    the crystal (used to check the stress tensor against the analytic Hertz crystal).
    """
    m = np.broadcast_to(np.asarray(cells_per_side, dtype=int), (3,))
    if np.any(m < 1):
        raise ValueError(f"cells_per_side must be >= 1, got {cells_per_side!r}")
    a = np.sqrt(2.0) * diameter if lattice_constant is None else float(lattice_constant)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*(np.arange(k) for k in m), indexing="ij"), -1).reshape(-1, 3)
    sites = (grid[:, None, :] + basis[None, :, :]).reshape(-1, 3) + 0.25  # off the cell faces
    return Packing(sites * a, np.full(len(sites), 0.5 * diameter), m * a, d1=diameter)


def _random_sequential_addition(diameters: np.ndarray, side: float, rng, max_attempts: int = 2000) -> np.ndarray:
    """Non-overlapping random centres in a periodic cube, one sphere after the other (RSA)."""
    n = diameters.size
    nb = max(1, int(side // diameters.max()))
    width = side / nb
    bins: dict[tuple[int, int, int], list[int]] = {}
    centres = np.empty((n, 3))
    for i in range(n):
        for _ in range(max_attempts):
            x = rng.random(3) * side
            key = tuple((x // width).astype(int) % nb)
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        for j in bins.get(((key[0] + dx) % nb, (key[1] + dy) % nb, (key[2] + dz) % nb), ()):
                            d = centres[j] - x
                            d -= side * np.round(d / side)
                            if d @ d < (0.5 * (diameters[i] + diameters[j])) ** 2:
                                ok = False
                                break
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                centres[i] = x
                bins.setdefault(key, []).append(i)
                break
        else:
            raise RuntimeError(f"random sequential addition could not place grain {i} of {n}")
    return centres


def granular_gas(n: int, solid_fraction: float = 0.45, d1: float = 1e-3, ratio: float = 1.2, seed=0,
                 material: Material = GLASS, mixing_time: float = 20.0, progress: bool | None = None) -> Packing:
    """A granular gas: n grains with diameters (4.1), no contact, no kinetic energy (sec. 4.3).

    Built without memory of any lattice: random sequential addition at a dilute solid fraction
    (0.25, far below RSA saturation 0.38), then a frictionless elastic gas compressed
    isotropically to ``solid_fraction`` over ``mixing_time`` mean free times (Enskog's collision
    rate at the final density), which stays below hard-sphere freezing (0.494) and so
    disordered.  The velocity scale only sets how deep collisions go (~1e-3 D; in a frictionless
    elastic gas only that ratio matters).  Finally the motion is damped away with every contact
    open and the velocities are zeroed.  Same seed, same gas.
    """
    from .simulation import Simulation  # the gas is made by running the engine itself

    if not (0.0 < solid_fraction < 0.494):
        raise ValueError(f"a granular gas needs 0 < solid_fraction < 0.494 (hard-sphere freezing), got {solid_fraction!r}")
    rng = np.random.default_rng(seed)
    diameters = sample_diameters(n, d1, ratio, rng)
    volume = float(np.sum(np.pi / 6.0 * diameters**3))
    start_fraction = min(0.25, solid_fraction)
    side0 = (volume / start_fraction) ** (1.0 / 3.0)
    side = (volume / solid_fraction) ** (1.0 / 3.0)
    if side <= 2.0 * (2.0 * diameters.max() + 0.1 * d1):
        raise ValueError(f"{n} grains make a cell of {side / d1:.2f} D1: too small for a periodic cell (need n >~ 30)")
    gas = Packing(_random_sequential_addition(diameters, side0, rng), 0.5 * diameters, np.full(3, side0), d1=d1)
    if mixing_time <= 0 and start_fraction == solid_fraction:
        return gas

    collider = material.replace(mu=0.0, damping_ratio=0.0)
    m = collider.mass(0.5 * d1)
    k = collider.E_tilde * np.sqrt(d1) / 3.0
    speed = float(np.sqrt(4.0 * k * (1e-3 * d1) ** 2.5 / (5.0 * 0.5 * m)))  # h_max = 1e-3 d1 head on
    velocities = rng.normal(size=(n, 3)) * speed / np.sqrt(3.0)
    velocities -= velocities.mean(axis=0)
    gas.velocities = velocities
    # Enskog: collision frequency 24 Phi g(Phi) v_T / (sqrt(pi) D), with g the Carnahan-Starling
    # contact value and v_T the thermal speed per component.
    g = (1.0 - solid_fraction / 2.0) / (1.0 - solid_fraction) ** 3
    v_thermal = speed / np.sqrt(3.0)
    free_time = float(np.sqrt(np.pi) * np.mean(diameters) / (24.0 * solid_fraction * g * v_thermal))
    duration = max(mixing_time, 1.0) * free_time
    sim = Simulation(gas, collider, progress=progress)
    rate = np.log(side0 / side) / duration
    sim._set_control(modes=["strain_rate"] * 3, strain_rate=[rate] * 3)
    sim._advance(lambda: sim.cell[0] <= side * (1.0 + 1e-12), None, None, None)
    sim._set_control(modes=["fixed"] * 3, strain_rate=[0.0] * 3)
    # Stop the gas without closing any gap: overdamped, frictionless, zero velocities repeatedly.
    sim.material = collider.replace(damping_ratio=5.0)
    for _ in range(1000):
        sim.zero_velocities()
        sim.run(steps=200)
        if sim.n_contacts == 0:
            break
    else:
        raise RuntimeError("granular_gas: could not open every contact of the mixed gas")
    sim.zero_velocities()
    out = sim.packing(with_contacts=False)
    # the compression stops at a chunk end, slightly past the target: dilate back to the exact
    # size (distances only grow, so no contact is created)
    out.positions = out.positions * (side / out.cell)
    out.cell = np.full(3, side)
    out.d1 = d1
    return out


def agitate(packing: Packing, material: Material = GLASS, *, free_times: float = 20.0,
            collision_depth: float = 1e-5, seed=0, progress: bool | None = None) -> Packing:
    """Mix a packing as a frictionless, elastic granular gas in its fixed cell (the "mixing
    step" of Agnolin and Roux 2007a that turns a dilated RCP state into DLi, sec. 4.3).

    Every grain gets a random (Maxwellian, zero-mean) velocity whose head-on collisions go
    ``collision_depth`` x D1 deep (1e-5 by default, far below the 1e-3 gaps of a x1.001
    dilated pack, so the grains collide as hard spheres), the gas runs for ``free_times``
    mean free times (Enskog's rate at the pack's solid fraction), and the motion is then
    damped away: velocities zeroed, overdamped frictionless relaxation until every contact is
    open (or the remaining overlaps are below round-off of a compression), velocities zeroed.
    Same seed, same result.
    """
    from .simulation import Simulation

    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a grainlab.dem.Packing, got {type(packing).__name__}")
    if not (free_times > 0 and np.isfinite(free_times)):
        raise ValueError(f"free_times must be positive, got {free_times!r}")
    if not (0 < collision_depth < 1e-2):
        raise ValueError(f"collision_depth must be in (0, 1e-2) diameters, got {collision_depth!r}")
    rng = np.random.default_rng(seed)
    d1 = packing.d1
    collider = material.replace(mu=0.0, damping_ratio=0.0)
    m = collider.mass(0.5 * d1)
    k = collider.E_tilde * np.sqrt(d1) / 3.0
    speed = float(np.sqrt(4.0 * k * (collision_depth * d1) ** 2.5 / (5.0 * 0.5 * m)))
    velocities = rng.normal(size=(packing.n, 3)) * speed / np.sqrt(3.0)
    velocities -= velocities.mean(axis=0)
    gas = Packing(packing.positions, packing.radii, packing.cell, velocities, np.zeros((packing.n, 3)), d1=d1)
    phi = gas.solid_fraction()
    g = (1.0 - phi / 2.0) / (1.0 - phi) ** 3
    free_time = float(np.sqrt(np.pi) * np.mean(2.0 * packing.radii) / (24.0 * phi * g * (speed / np.sqrt(3.0))))
    sim = Simulation(gas, collider, progress=progress)
    sim.run(time=free_times * free_time)
    sim.material = collider.replace(damping_ratio=5.0)
    for _ in range(200):
        sim.zero_velocities()
        sim.run(steps=200)
        if sim.n_contacts == 0:
            break
    sim.zero_velocities()
    out = sim.packing(with_contacts=False)
    out.d1 = d1
    return out
