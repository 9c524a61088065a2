"""The force-carrying contact network of a packing: contacts, rattlers, coordination (sec. 4.3).

Both the elastic moduli (ch. 5) and the internal-state measures (sec. 4.3) work on this
network.  Contacts are taken from the DEM engine itself (a :class:`Simulation`, or one built
on the fly from a :class:`Packing` with its contact history), so forces, branch vectors and
the sliding flags are exactly those the simulation has.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .material import Material
from .packing import Packing

__all__ = ["ContactNetwork", "contact_network", "find_rattlers"]


@dataclass
class ContactNetwork:
    """Arrays over the contacts (i < j, user grain indices), SI units.

    ``normal`` and ``branch`` point from i to the nearest image of j; ``tangential_force`` is
    exerted by i on j.  ``normal_force`` is the elastic Hertz force (4.2) of the overlap (the
    DEM's viscous part vanishes at rest); ``dem_normal_force`` is the engine's total one.
    """

    n_grains: int
    i: np.ndarray
    j: np.ndarray
    normal: np.ndarray
    branch: np.ndarray
    distance: np.ndarray
    overlap: np.ndarray
    normal_force: np.ndarray
    dem_normal_force: np.ndarray
    tangential_force: np.ndarray
    sliding: np.ndarray
    radii: np.ndarray          # of all grains
    positions: np.ndarray      # of all grains (m, in the cell)
    cell: np.ndarray
    stress: np.ndarray         # sigma (4.6) contact part, compression positive

    @property
    def size(self) -> int:
        return int(self.i.size)

    @property
    def volume(self) -> float:
        return float(np.prod(self.cell))

    def solid_fraction(self) -> float:
        """Phi of all grains in the cell (rattlers included, overlaps neglected)."""
        return float(np.sum(4.0 / 3.0 * np.pi * self.radii**3) / self.volume)

    def coordination(self) -> float:
        """z = 2 N_c / N over all grains of the cell, N_c the contacts of this network."""
        return 2.0 * self.size / self.n_grains

    def stress_parts(self) -> tuple[np.ndarray, np.ndarray]:
        """The contact stress (4.6) split into what the normal and the tangential forces carry:
        (sum F_N n (x) l, sum F_T (x) l) / V, with the engine's normal force (damping included),
        so the two add up to :attr:`stress`.  The thesis's (4.17) neglects the second."""
        normal = np.einsum("k,ka,kb->ab", self.dem_normal_force, self.normal, self.branch) / self.volume
        tangential = np.einsum("ka,kb->ab", self.tangential_force, self.branch) / self.volume
        return normal, tangential

    def effective_diameter(self) -> np.ndarray:
        """d_ij = 4 R_i R_j / (R_i + R_j) of (4.2)."""
        ri, rj = self.radii[self.i], self.radii[self.j]
        return 4.0 * ri * rj / (ri + rj)

    def degree(self, keep: np.ndarray | None = None) -> np.ndarray:
        """Force-carrying contacts per grain (only contacts between ``keep`` grains if given)."""
        sel = np.ones(self.size, bool) if keep is None else keep[self.i] & keep[self.j]
        return np.bincount(self.i[sel], minlength=self.n_grains) + np.bincount(self.j[sel], minlength=self.n_grains)

    def subset(self, mask: np.ndarray) -> "ContactNetwork":
        """The network restricted to the contacts in ``mask``."""
        fields = ("i", "j", "normal", "branch", "distance", "overlap", "normal_force", "dem_normal_force",
                  "tangential_force", "sliding")
        return ContactNetwork(self.n_grains, *(getattr(self, f)[mask] for f in fields), self.radii, self.positions,
                              self.cell, self.stress)


def contact_network(state, material: Material | None = None) -> ContactNetwork:
    """The force-carrying contacts of a :class:`Simulation` or a :class:`Packing` (+ material).

    The state is loaded into a fresh :class:`Simulation` whose forces are evaluated once with a
    zero time step (the stored tangential forces, turned to the current normals, no increment):
    the network is exactly the engine's, and the caller's simulation is not advanced.
    """
    from .simulation import Simulation

    sim = _as_simulation(state, material)
    if sim is state:
        sim = Simulation(sim.packing(), sim.material, skin=sim.skin, progress=False)
    c = sim.contacts()
    branch = np.asarray(c["branch"], float)
    distance = np.linalg.norm(branch, axis=1)
    radii = sim.radii
    overlap = radii[c["i"]] + radii[c["j"]] - distance
    touching = overlap > 0.0
    m = sim.material
    ri, rj = radii[c["i"]], radii[c["j"]]
    d = 4.0 * ri * rj / (ri + rj)
    fn = m.E_tilde * np.sqrt(d) / 3.0 * np.where(touching, overlap, 0.0) ** 1.5
    net = ContactNetwork(sim.n, np.asarray(c["i"], np.int64), np.asarray(c["j"], np.int64),
                         branch / distance[:, None], branch, distance, overlap, fn,
                         np.asarray(c["normal_force"], float), np.asarray(c["tangential_force"], float),
                         np.asarray(c["sliding"], bool), radii, sim.positions, sim.cell, sim.contact_stress())
    return net.subset(touching)


def _as_simulation(state, material):
    from .simulation import Simulation

    if isinstance(state, Simulation):
        if material is not None and material != state.material:
            raise ValueError("a Simulation carries its own material; do not pass another one")
        return state
    if isinstance(state, Packing):
        if material is None:
            raise ValueError("a Packing needs its Material (the contact law's parameters)")
        return Simulation(state, material, progress=False)
    raise TypeError(f"expected a grainlab.dem.Simulation or Packing, got {type(state).__name__}")


def find_rattlers(network: ContactNetwork, min_contacts: int = 2) -> np.ndarray:
    """Boolean mask of rattlers: grains left with fewer than ``min_contacts`` force-carrying
    contacts once the other rattlers are removed (removal repeated until nothing changes).

    ``min_contacts = 2`` for frictional grains (one contact cannot be balanced); use 4 (d + 1)
    for frictionless ones.
    """
    if int(min_contacts) != min_contacts or min_contacts < 1:
        raise ValueError(f"min_contacts must be a positive integer, got {min_contacts!r}")
    keep = np.ones(network.n_grains, bool)
    while True:
        low = keep & (network.degree(keep) < min_contacts)
        if not low.any():
            return ~keep
        keep &= ~low
