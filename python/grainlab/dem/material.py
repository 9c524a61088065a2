"""The model material of thesis sec. 4.2: glass-like spheres with Hertz-Mindlin contacts.

Units are SI throughout (m, kg, s, Pa, N).  Contact law (C++: ``cpp/include/grainlab/dem/
contact_law.hpp``)::

    F_N = E~ sqrt(d) / 3 h^{3/2}          (4.2)    E~ = E / (1 - nu^2),  d = 4 R_i R_j / (R_i + R_j)
    K_N = E~ sqrt(d) / 2 h^{1/2}          (4.3)
    K_T = (2 - 2 nu) / (2 - nu) K_N       (4.4)    (this is Mindlin's 8 G* a exactly)
    F_v = 2 zeta sqrt(m_ij K_N) dh/dt              normal viscous damping

Because K_N grows like h^{1/2}, the collision equation scaled by the maximum overlap and the
impact velocity contains zeta only: the coefficient of restitution is velocity-independent
(Tsuji et al. 1992).  :func:`restitution_from_damping` integrates that scaled equation, and
:class:`Material` accepts either ``damping_ratio`` or ``restitution``.  The default zeta = 0.98
(as Agnolin & Roux 2007a) gives e = 0.123, the "very low restitution" of the thesis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

__all__ = [
    "Material", "GLASS", "restitution_from_damping", "damping_from_restitution",
    "hertz_collision", "HertzCollision",
]


def _scaled_collision(zeta: float):
    """Integrate x'' = -max(0, 5/4 x^{3/2} + 2 zeta sqrt(15/8) x^{1/4} x') from x = 0, x' = 1.

    x is the overlap over the undamped maximum h0 = (5 m v^2 / (4 k))^{2/5}, time is in units of
    h0 / v (k = E~ sqrt(d)/3): the two constants are then numbers, so e depends on zeta only.
    Returns (restitution, duration in units of h0 / v).
    """
    c = 2.0 * zeta * math.sqrt(15.0 / 8.0)

    def force(x, v):
        x = max(x, 0.0)
        return max(0.0, 1.25 * x**1.5 + c * x**0.25 * v)

    def rhs(_t, y):
        return [y[1], -force(y[0], y[1])]

    def released(_t, y):  # the force vanishes on the way out: the grains separate
        return 1.0 if y[1] >= 0.0 else force(y[0], y[1]) if y[0] > 0.0 else -1.0

    released.terminal = True
    released.direction = -1
    sol = solve_ivp(rhs, (0.0, 100.0), [0.0, 1.0], events=released, rtol=1e-11, atol=1e-13, max_step=0.01)
    if sol.status != 1:
        raise RuntimeError(f"scaled collision with damping ratio {zeta} did not end")
    return float(-sol.y[1, -1]), float(sol.t[-1])


@lru_cache(maxsize=256)
def restitution_from_damping(damping_ratio: float) -> float:
    """Normal coefficient of restitution of a binary collision for the damping ratio zeta."""
    if not (damping_ratio >= 0.0 and math.isfinite(damping_ratio)):
        raise ValueError(f"damping ratio must be finite and >= 0, got {damping_ratio!r}")
    return _scaled_collision(float(damping_ratio))[0]


def damping_from_restitution(restitution: float) -> float:
    """The damping ratio zeta whose collisions have the given restitution, 0 < e <= 1."""
    if not (0.0 < restitution <= 1.0):
        raise ValueError(f"restitution must be in (0, 1], got {restitution!r}")
    if restitution == 1.0:
        return 0.0
    hi = 1.0
    while restitution_from_damping(hi) > restitution:
        hi *= 2.0
        if hi > 1e4:
            raise ValueError(f"restitution {restitution} is below what viscous damping can reach")
    return float(brentq(lambda z: restitution_from_damping(z) - restitution, 0.0, hi, xtol=1e-12))


@dataclass(frozen=True)
class Material:
    """Solid the beads are made of, and their contact parameters (SI units).

    ``mu`` may be changed during a simulation (``Simulation.friction``), e.g. for the mu = 0
    assembling stages of Table 4.1.  Give ``restitution`` or ``damping_ratio`` (not both).
    """

    E: float = 70e9
    nu: float = 0.3
    mu: float = 0.3
    density: float = 2500.0
    restitution: float | None = None
    damping_ratio: float | None = None
    _zeta: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("E", "density"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Material.{name} must be finite and positive, got {value!r}")
        if not (-1.0 < self.nu < 0.5):
            raise ValueError(f"Material.nu must be in (-1, 0.5), got {self.nu!r}")
        if not (math.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"Material.mu must be finite and >= 0, got {self.mu!r}")
        if self.restitution is not None and self.damping_ratio is not None:
            raise ValueError("give Material either restitution or damping_ratio, not both")
        if self.restitution is not None:
            zeta = damping_from_restitution(self.restitution)
        elif self.damping_ratio is not None:
            if not (math.isfinite(self.damping_ratio) and self.damping_ratio >= 0):
                raise ValueError(f"Material.damping_ratio must be finite and >= 0, got {self.damping_ratio!r}")
            zeta = float(self.damping_ratio)
        else:
            zeta = 0.98
        object.__setattr__(self, "_zeta", zeta)

    @property
    def zeta(self) -> float:
        """Damping ratio of the normal viscous force."""
        return self._zeta

    @property
    def coefficient_of_restitution(self) -> float:
        return restitution_from_damping(self._zeta)

    @property
    def E_tilde(self) -> float:
        """E / (1 - nu^2), the modulus of (4.2)."""
        return self.E / (1.0 - self.nu**2)

    @property
    def kt_over_kn(self) -> float:
        """K_T / K_N = (2 - 2 nu) / (2 - nu), eq. (4.4)."""
        return (2.0 - 2.0 * self.nu) / (2.0 - self.nu)

    def replace(self, **changes) -> "Material":
        """A copy with some fields changed (damping given as one of the two forms)."""
        base = dict(E=self.E, nu=self.nu, mu=self.mu, density=self.density)
        if "restitution" not in changes and "damping_ratio" not in changes:
            base["damping_ratio"] = self._zeta
        base.update(changes)
        return Material(**base)

    def stiffness_level(self, stress: float) -> float:
        """kappa = (E~ / sigma)^{2/3}, eq. (4.7): contact deflection / diameter ~ 1/kappa."""
        if not stress > 0:
            raise ValueError(f"stress must be positive, got {stress!r}")
        return (self.E_tilde / stress) ** (2.0 / 3.0)

    def mass(self, radius) -> np.ndarray:
        return self.density * (4.0 / 3.0) * np.pi * np.asarray(radius, dtype=np.float64) ** 3

    def moment_of_inertia(self, radius) -> np.ndarray:
        return 0.4 * self.mass(radius) * np.asarray(radius, dtype=np.float64) ** 2


GLASS = Material()


@dataclass(frozen=True)
class HertzCollision:
    """Closed-form head-on Hertz collision (no damping, no friction)."""

    max_overlap: float
    max_force: float
    duration: float
    stiffness_coefficient: float  # k in F = k h^{3/2}
    reduced_mass: float


def hertz_collision(material: Material, radius_1: float, radius_2: float, velocity: float) -> HertzCollision:
    """Hertz's analytic head-on impact at relative speed ``velocity`` (Johnson 1985, sec. 11.1).

    h_max = (5 m v^2 / (4 k))^{2/5}, F_max = k h_max^{3/2}, duration = 2.9432 h_max / v, with
    k = E~ sqrt(d)/3 and m the reduced mass.
    """
    m1, m2 = material.mass(radius_1), material.mass(radius_2)
    m = float(m1 * m2 / (m1 + m2))
    d = 4.0 * radius_1 * radius_2 / (radius_1 + radius_2)
    k = material.E_tilde * math.sqrt(d) / 3.0
    h_max = (5.0 * m * velocity**2 / (4.0 * k)) ** 0.4
    # The duration integral: t = 2 h_max / v * int_0^1 dx / sqrt(1 - x^{5/2}) = 2.9432 h_max / v.
    factor = 2.0 * math.sqrt(math.pi) * math.gamma(1.4) / math.gamma(0.9)
    return HertzCollision(h_max, k * h_max**1.5, factor * h_max / velocity, k, m)
