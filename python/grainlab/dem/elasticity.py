"""Contact stiffness matrix and elastic moduli of equilibrated packings (thesis sec. 4.5, ch. 5, app. A).

The network of force-carrying contacts of an equilibrated packing behaves, for small load
increments, as a network of springs with the Hertz-Mindlin stiffnesses (4.3)-(4.4).  Its
stiffness matrix K = G^T Kc G (A.6) over the 6 N + 6 degrees of freedom of (5.1) --
fluctuating displacements, rotations and the global strain -- is assembled in C++
(``cpp/include/grainlab/dem/stiffness.hpp``) and gives the moduli

* strain-imposed: C = (k - L K~^-1 L^T) / Omega (5.7), one sparse factorisation, 6 solves;
* stress-imposed: K U = (0, Omega d sigma) (5.3) for the 6 unit stress increments, whose strain
  parts are the compliance S, and C = S^-1 (an independent factorisation, the check).

Conventions: Voigt order (11, 22, 33, 23, 31, 12) with engineering shear strains
(gamma_23 = 2 eps_23), so that d sigma_23 = C_44 gamma_23 = 2 C_44 eps_23 as in (5.4); stresses
and strains positive in compression; thesis axis 1 is our axis 0.

Rattlers (fewer than two force-carrying contacts, removed recursively) carry no load and
are removed; the global translations are removed by tying one grain to the ground (its three
translations deleted, which changes no modulus); a two-coordinated grain keeps one floppy
rotation about the line through its two contact points, which no contact feels, and a
stiffness on that mode alone makes K~ invertible without changing C (it is in the kernel of
G, so L does not see it).  Any other mechanism is an error naming the grains.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.integrate
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .. import _core
from .material import Material
from .network import ContactNetwork, _as_simulation, contact_network, find_rattlers
from .simulation import EQUILIBRIUM_TOLERANCES

__all__ = ["StiffnessMatrix", "stiffness_matrix", "ElasticModuli", "elastic_moduli", "TransverseIsotropy",
           "transversely_isotropic", "VoigtEstimates", "voigt_estimates", "ReussEstimate", "reuss_estimate",
           "NotInEquilibriumError", "FloppyModeError", "ProbeResponse", "probe_response", "QuasiElasticRange",
           "quasi_elastic_range", "elastic_strain_integral", "SOLVERS", "available_solvers", "GRAIN_DOFS", "STRAIN_DOFS"]

GRAIN_DOFS = ("u1", "u2", "u3", "theta1", "theta2", "theta3")
STRAIN_DOFS = ("e11", "e22", "e33", "g23", "g31", "g12")
SOLVERS = ("pardiso", "cholmod", "superlu")


class NotInEquilibriumError(ValueError):
    """The packing is not in mechanical equilibrium: its stiffness matrix would not describe it."""


class FloppyModeError(ValueError):
    """K~ is singular: a mechanism other than the global translations and the 2-contact rotations."""


# --------------------------------------------------------------------------- stiffness matrix
@dataclass
class StiffnessMatrix:
    """K = G^T Kc G (A.6) of a contact network, SI units.

    ``matrix`` is (6 n + 6) square, n = ``grains.size`` (rattlers removed): block a (dofs 6a..6a+5,
    :data:`GRAIN_DOFS`) belongs to user grain ``grains[a]``, the last six are the strain
    (:data:`STRAIN_DOFS`).  Translations are in m, rotations in rad, strains dimensionless; the
    conjugate loads are forces (N), torques (N m) and Omega * d sigma (J).
    """

    matrix: sp.csr_matrix
    grains: np.ndarray
    rattlers: np.ndarray
    network: ContactNetwork            # the contacts between kept grains
    kn: np.ndarray
    kt: np.ndarray
    lever_i: np.ndarray
    lever_j: np.ndarray
    volume: float
    contact_law: str
    sliding: str
    prestress: bool
    two_coordinated: np.ndarray        # user indices of grains with a floppy rotation
    material: Material
    equilibrium: object = None         # the EquilibriumReport checked
    assembly_seconds: float = 0.0

    @property
    def n_dofs(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def dof_grain(self) -> np.ndarray:
        """User grain index of each dof (-1 for the strain dofs)."""
        return np.concatenate([np.repeat(self.grains, 6), np.full(6, -1)])

    @property
    def dof_component(self) -> np.ndarray:
        """Component 0..5 of each dof (GRAIN_DOFS for grains, STRAIN_DOFS for the strain)."""
        return np.tile(np.arange(6), self.grains.size + 1)

    def grain_dofs(self, grain: int) -> np.ndarray:
        """The six dofs of user grain ``grain`` (error for a rattler)."""
        a = np.searchsorted(self.grains, grain)
        if a >= self.grains.size or self.grains[a] != grain:
            raise KeyError(f"grain {grain} is a rattler or does not exist: it has no dofs")
        return 6 * a + np.arange(6)

    def blocks(self):
        """(K~, L, k) of (5.6) as sparse, sparse, dense arrays."""
        g = 6 * self.grains.size
        k = self.matrix
        return k[:g, :g], k[g:, :g], k[g:, g:].toarray()


def _check_equilibrium(sim, require):
    stress = sim.contact_stress()
    scale = float(stress[0, 0]) if stress[0, 0] > 0 else float(np.trace(stress) / 3.0)
    if not scale > 0:
        raise NotInEquilibriumError("the packing carries no compressive stress: no contact network to take moduli of")
    report = sim.equilibrium(stress_scale=scale)
    if not report.converged and require:
        f1 = scale * sim.d1**2
        worst = np.argsort(-np.linalg.norm(sim.forces, axis=1))[:5]
        detail = ", ".join(f"{int(g)}: {np.linalg.norm(sim.forces[g]) / f1:.2e} F1" for g in worst)
        raise NotInEquilibriumError(
            f"packing is not in equilibrium ({report}); largest unbalanced forces (grain: |F|/F1) {detail}. "
            "Equilibrate it first (Simulation.equilibrate) or pass require_equilibrium=False.")
    return report


def stiffness_matrix(state, material: Material | None = None, *, contact_law: str = "hertz",
                     sliding: str = "elastic", prestress: bool = False, normal_stiffness: float | None = None,
                     min_contacts: int = 2, require_equilibrium: bool = True) -> StiffnessMatrix:
    """The stiffness matrix (A.6) of an equilibrated :class:`Simulation` or :class:`Packing`.

    Parameters
    ----------
    state : Simulation or Packing (a packing needs ``material``; its contact history gives F_T)
    contact_law : ``"hertz"`` -- K_N (4.3) at each contact's deflection, K_T = alpha_T K_N (4.4);
        ``"linear"`` -- the same K_N = ``normal_stiffness`` in every contact (default: the mean
        Hertz K_N of the network), K_T = alpha_T K_N (the variant of (5.32)-(5.34)).
    sliding : ``"elastic"`` -- every contact with its K_T, friction not mobilised (A.2), as the
        thesis; ``"free"`` -- contacts at the Coulomb limit |F_T| = mu F_N get K_T = 0 (all of
        them when mu = 0).
    prestress : add the geometric term of the normal forces, -F_N/|r| (I - n n^T) on the relative
        displacement of the centres (Agnolin & Roux 2007c).  It is of relative size
        F_N / (K_N |r|) ~ h / D ~ kappa^-1, i.e. 1e-5 at 10 kPa and 5e-3 at 31.6 MPa for glass.
    min_contacts : rattler threshold (see :func:`~grainlab.dem.network.find_rattlers`).
    require_equilibrium : refuse packings that fail the sec. 4.3 criteria (default).
    """
    if contact_law not in ("hertz", "linear"):
        raise ValueError(f"contact_law must be 'hertz' or 'linear', got {contact_law!r}")
    if sliding not in ("elastic", "free"):
        raise ValueError(f"sliding must be 'elastic' or 'free', got {sliding!r}")
    sim = _as_simulation(state, material)
    net = contact_network(sim)
    # A contact whose viscous force cancels its elastic one is opening: the grains move.  Only
    # contacts whose elastic force exceeds the equilibrium force tolerance (1e-4 F1) count; a
    # barely touching pair (F_N ~ 0) may read zero in a static packing.
    f1 = max(float(np.max(np.diag(net.stress))), 0.0) * sim.d1**2
    bad = (net.dem_normal_force <= 0.0) & (net.normal_force > EQUILIBRIUM_TOLERANCES["force"] * f1)
    if bad.any() and require_equilibrium:
        pairs = ", ".join(f"({a}, {b})" for a, b in zip(net.i[bad][:5], net.j[bad][:5]))
        raise NotInEquilibriumError(
            f"{int(bad.sum())} touching contacts carry a non-positive normal force (the viscous force cancels "
            f"the elastic one: the grains are moving), e.g. {pairs} -- equilibrate the packing first")
    report = _check_equilibrium(sim, require_equilibrium)
    rattler = find_rattlers(net, min_contacts)
    keep = ~rattler
    if keep.sum() < 2:
        raise FloppyModeError("every grain is a rattler: there is no force-carrying network")
    net = net.subset(keep[net.i] & keep[net.j])
    grains = np.flatnonzero(keep)
    slot = np.full(sim.n, -1, np.int64)
    slot[grains] = np.arange(grains.size)

    m = sim.material
    ri, rj = net.radii[net.i], net.radii[net.j]
    kn = m.E_tilde * np.sqrt(net.effective_diameter()) / 2.0 * np.sqrt(net.overlap)          # (4.3)
    if contact_law == "linear":
        kn = np.full_like(kn, float(np.mean(kn)) if normal_stiffness is None else float(normal_stiffness))
        if not (kn[0] > 0 and math.isfinite(kn[0])):
            raise ValueError(f"normal_stiffness must be positive, got {normal_stiffness!r}")
    kt = m.kt_over_kn * kn                                                                      # (4.4)
    if sliding == "free":   # at the Coulomb limit (to round-off; every contact when mu = 0)
        at_limit = net.sliding | (np.linalg.norm(net.tangential_force, axis=1) >= (1 - 1e-9) * m.mu * net.normal_force)
        kt = np.where(at_limit, 0.0, kt)
    lever_i, lever_j = ri - 0.5 * net.overlap, rj - 0.5 * net.overlap   # as the DEM's torques
    geometric = net.normal_force / net.distance if prestress else np.zeros(net.size)
    t0 = time.perf_counter()
    indptr, indices, data = _core.dem.assemble_stiffness(
        grains.size, slot[net.i], slot[net.j], net.normal, net.branch, lever_i, lever_j, kn, kt, geometric)
    dim = 6 * grains.size + 6
    matrix = sp.csr_matrix((data, indices, indptr), shape=(dim, dim))
    seconds = time.perf_counter() - t0
    deg = net.degree()[grains]
    return StiffnessMatrix(matrix, grains, np.flatnonzero(rattler), net, kn, kt, lever_i, lever_j, net.volume,
                           contact_law, sliding, prestress, grains[deg == 2], m, report, seconds)


# --------------------------------------------------------------------------- sparse solvers
# All three factor the Jacobi-scaled K~ (unit diagonal).  Measured on 2 cores
# (benchmarks/bench_elasticity.py, factorisation + 6 solves): 4 000 grains (21 273 dofs,
# 0.67 M nonzeros) PARDISO 0.45-1.55 s (the shared host's speed varied 3x), CHOLMOD 3x and
# SuperLU 7-9x slower; 13 500 grains (71 721 dofs) PARDISO 2.1-6.3 s, CHOLMOD 13-15x slower.
# PARDISO (MKL, METIS ordering, parallel supernodal Cholesky)
# is the default when pypardiso is installed; CHOLMOD (SuiteSparse, through cvxopt)
# otherwise; SuperLU (SciPy) always works.
class _Pardiso:
    """MKL PARDISO, real symmetric positive definite (mtype 2), through pypardiso."""

    name = "pardiso"

    def __init__(self, a):
        import pypardiso
        from pypardiso.pardiso_wrapper import PyPardisoError

        self._solver = pypardiso.PyPardisoSolver(mtype=2)
        self._solver.set_statistical_info_off()
        self._a = sp.triu(a, format="csr")
        self._a.sort_indices()
        try:
            self._solver.factorize(self._a)
        except PyPardisoError as err:
            raise np.linalg.LinAlgError(f"PARDISO: {err} (-4: zero pivot, matrix singular)") from None

    def solve(self, b):
        return np.asarray(self._solver.solve(self._a, np.ascontiguousarray(b, dtype=float))).reshape(np.shape(b))


class _Cholmod:
    """CHOLMOD (supernodal Cholesky, SuiteSparse) through cvxopt."""

    name = "cholmod"

    def __init__(self, a):
        from cvxopt import cholmod, matrix, spmatrix

        self._cholmod, self._matrix = cholmod, matrix
        low = sp.tril(a, format="coo")
        m = spmatrix(matrix(low.data), matrix(low.row.astype(np.int64)), matrix(low.col.astype(np.int64)), a.shape)
        cholmod.options["supernodal"] = 2
        self._factor = cholmod.symbolic(m, uplo="L")
        try:
            cholmod.numeric(m, self._factor)
        except ArithmeticError as err:
            raise np.linalg.LinAlgError(f"CHOLMOD: matrix not positive definite ({err})") from None

    def solve(self, b):
        x = self._matrix(np.asfortranarray(b, dtype=float))
        self._cholmod.solve(self._factor, x)
        return np.array(x).reshape(np.shape(b))


class _SuperLU:
    """SciPy's SuperLU with a symmetric (minimum degree on A^T + A) ordering, no pivoting."""

    name = "superlu"

    def __init__(self, a):
        try:
            self._lu = spla.splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                 options={"SymmetricMode": True})
        except RuntimeError as err:
            raise np.linalg.LinAlgError(f"SuperLU: {err}") from None
        pivots = self._lu.U.diagonal()
        if not np.all(np.isfinite(pivots)) or np.any(pivots <= 1e-14):
            raise np.linalg.LinAlgError("SuperLU: non-positive pivot, matrix not positive definite")

    def solve(self, b):
        return self._lu.solve(np.asarray(b, dtype=float))


_SOLVER_CLASSES = {"pardiso": _Pardiso, "cholmod": _Cholmod, "superlu": _SuperLU}


def available_solvers() -> list[str]:
    """The sparse solvers importable here, fastest first."""
    out = []
    for name, module in (("pardiso", "pypardiso"), ("cholmod", "cvxopt.cholmod")):
        try:
            __import__(module)
            out.append(name)
        except ImportError:
            pass
    return out + ["superlu"]


def _solver_class(solver):
    if solver == "auto":
        return _SOLVER_CLASSES[available_solvers()[0]]
    if solver not in _SOLVER_CLASSES:
        raise ValueError(f"solver must be 'auto' or one of {SOLVERS}, got {solver!r}")
    if solver not in available_solvers():
        raise ImportError(f"solver {solver!r} needs {'pypardiso' if solver == 'pardiso' else 'cvxopt'} "
                          "(pip install 'grainlab[solvers]')")
    return _SOLVER_CLASSES[solver]


# --------------------------------------------------------------------------- moduli
@dataclass
class TransverseIsotropy:
    """The five constants of (5.4) about axis 1 (our axis 0), from the full 6x6 C (Pa).

    Equivalent entries are averaged (C33 with C22, C13 with C12, C66 with C55);
    ``departures`` gives their relative differences, the entries that must vanish (relative to
    C11) and the relative error of (5.5) C22 - C23 = 2 C44.
    """

    C11: float
    C22: float
    C12: float
    C23: float
    C44: float
    C55: float
    departures: dict

    def matrix(self) -> np.ndarray:
        c = np.zeros((6, 6))
        c[0, 0], c[1, 1], c[2, 2] = self.C11, self.C22, self.C22
        c[0, 1] = c[1, 0] = c[0, 2] = c[2, 0] = self.C12
        c[1, 2] = c[2, 1] = self.C23
        c[3, 3], c[4, 4], c[5, 5] = self.C44, self.C55, self.C55
        return c

    @property
    def bulk_modulus(self) -> float:
        """B = (C11 + 2 C22 + 4 C12 + 2 C23) / 9 (5.14)."""
        return (self.C11 + 2.0 * self.C22 + 4.0 * self.C12 + 2.0 * self.C23) / 9.0

    def compliances(self) -> dict:
        """E1, E2, nu12, nu23 of (5.15) from the normal block of C^-1."""
        m = np.linalg.inv(self.matrix()[:3, :3])
        e1, e2 = 1.0 / m[0, 0], 1.0 / m[1, 1]
        return {"E1": e1, "E2": e2, "nu12": -m[0, 1] * e1, "nu23": -m[1, 2] * e2}

    def wave_speeds(self, density: float) -> dict:
        """V_P, V_S along (1) and across (2) the axis (5.17) for the network density rho* (kg/m^3)."""
        return {"VP1": math.sqrt(self.C11 / density), "VP2": math.sqrt(self.C22 / density),
                "VS1": math.sqrt(self.C55 / density), "VS2": math.sqrt(self.C44 / density)}


def transversely_isotropic(c: np.ndarray) -> TransverseIsotropy:
    """Reduce a 6x6 Voigt C to transverse isotropy about axis 1 (sec. 5.3)."""
    c = np.asarray(c, float)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)):
        raise ValueError(f"C must be a finite 6x6 matrix, got shape {c.shape}")
    s = 0.5 * (c + c.T)
    c22, c12, c55 = (s[1, 1] + s[2, 2]) / 2, (s[0, 1] + s[0, 2]) / 2, (s[4, 4] + s[5, 5]) / 2
    zero = np.ones((6, 6), bool)
    for a, b in [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2), (3, 3), (4, 4), (5, 5)]:
        zero[a, b] = zero[b, a] = False
    ti = TransverseIsotropy(float(s[0, 0]), float(c22), float(c12), float(s[1, 2]), float(s[3, 3]), float(c55), {})
    ti.departures = {
        "C22_C33": abs(s[1, 1] - s[2, 2]) / c22,
        "C12_C13": abs(s[0, 1] - s[0, 2]) / abs(c12),
        "C55_C66": abs(s[4, 4] - s[5, 5]) / c55,
        "zero_entries": float(np.max(np.abs(s[zero]))) / s[0, 0],
        "relation_5_5": abs(c22 - s[1, 2] - 2.0 * s[3, 3]) / c22,
    }
    return ti


@dataclass
class ElasticModuli:
    """Elastic moduli of one equilibrated state (Pa, Voigt, engineering shear strains)."""

    C: np.ndarray                  # strain-imposed (5.7)
    C_stress: np.ndarray | None    # stress-imposed (5.3), inverted
    agreement: float               # max |C - C_stress| / max |C|
    symmetry_error: float          # max |C - C^T| / max |C|
    stress: np.ndarray             # sigma (3x3, contact part), compression positive
    solid_fraction: float
    rattler_fraction: float        # x0
    coordination: float            # z = 2 Nc / N, Nc the force-carrying network's contacts
    coordination_nonrattler: float  # z* = z / (1 - x0)
    density: float                 # rho* = rho Phi (1 - x0)
    stiffness: StiffnessMatrix = field(repr=False)
    solver: str = ""
    residual: float = 0.0          # relative residual of the strain-imposed solves
    timings: dict = field(default_factory=dict)

    @property
    def ti(self) -> TransverseIsotropy:
        return transversely_isotropic(self.C)

    @property
    def compliance(self) -> np.ndarray:
        return np.linalg.inv(self.C)

    @property
    def K0(self) -> float:
        """sigma_2 / sigma_1 with sigma_2 the mean lateral stress."""
        return float((self.stress[1, 1] + self.stress[2, 2]) / (2.0 * self.stress[0, 0]))

    @property
    def pressure(self) -> float:
        return float(np.trace(self.stress) / 3.0)

    def wave_speeds(self) -> dict:
        return self.ti.wave_speeds(self.density)

    def voigt(self) -> np.ndarray:
        """Exact Voigt (affine, no rotation) moduli k / Omega (5.18)."""
        return self.stiffness.blocks()[2] / self.stiffness.volume

    def proportional_compliance(self) -> float:
        """S_P (5.29): Delta sigma = delta sigma gives Delta W = Omega S_P delta^2 sigma_1^2 / 2."""
        s = _voigt_vector(self.stress)
        return float(s @ self.compliance @ s / self.stress[0, 0] ** 2)

    def reduced(self) -> np.ndarray:
        """c = C <D> / <K_N> (5.34)."""
        net = self.stiffness.network
        mean_d = 2.0 * float(np.mean(net.radii[self.stiffness.grains]))
        return self.C * mean_d / float(np.mean(self.stiffness.kn))


def _voigt_vector(s):
    return np.array([s[0, 0], s[1, 1], s[2, 2], s[1, 2], s[2, 0], s[0, 1]])


def _floppy_penalty(k: StiffnessMatrix) -> sp.csr_matrix:
    """A stiffness on the rotation of each two-coordinated grain about the line through its two
    contact points (the only motion of the grain its contacts do not feel)."""
    n = k.grains.size
    if k.two_coordinated.size == 0:
        return sp.csr_matrix((6 * n + 6, 6 * n + 6))
    net = k.network
    slot = np.searchsorted(k.grains, k.two_coordinated)
    kbar = float(np.mean(k.kn))
    rows, cols, vals = [], [], []
    for g, a in zip(k.two_coordinated, slot):
        points = [k.lever_i[c] * net.normal[c] for c in np.flatnonzero(net.i == g)]
        points += [-k.lever_j[c] * net.normal[c] for c in np.flatnonzero(net.j == g)]
        p1, p2 = points
        axis = (p2 - p1) / np.linalg.norm(p2 - p1)
        lever = 0.5 * (np.linalg.norm(p1) + np.linalg.norm(p2))
        mode = np.concatenate([-np.cross(axis, p1), lever * axis])      # (u, lever * theta)
        mode /= np.linalg.norm(mode)
        scale = np.array([1, 1, 1, lever, lever, lever])
        block = kbar * np.outer(scale * mode, scale * mode)
        idx = 6 * a + np.arange(6)
        rows.append(np.repeat(idx, 6))
        cols.append(np.tile(idx, 6))
        vals.append(block.ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(6 * n + 6, 6 * n + 6))


def _diagnose_floppy(a: sp.csr_matrix, dof_grain: np.ndarray, factor_cls, label: str) -> FloppyModeError:
    """Name the grains that move in the (near-)zero modes of the scaled matrix ``a``.

    The modes are the lowest eigenvectors of ``a``, found by shift-invert Lanczos on
    a + 1e-9 I (a has a unit diagonal, so 1e-9 is far below any genuine stiffness of a network
    of Hertz contacts and far above round-off)."""
    shift = 1e-9
    try:
        shifted = factor_cls((a + shift * sp.eye(a.shape[0])).tocsc())
        op = spla.LinearOperator(a.shape, matvec=shifted.solve, dtype=float)
        w, v = spla.eigsh(op, k=min(6, a.shape[0] - 1), which="LM", tol=1e-8)
    except (np.linalg.LinAlgError, spla.ArpackError, spla.ArpackNoConvergence) as err:
        return FloppyModeError(f"{label} is singular (floppy modes); the mode analysis failed ({err})")
    modes = []
    for q in np.argsort(-w):
        if 1.0 / w[q] - shift > 1e-10:   # softest genuine mode of the 4000-grain pack: 3e-7
            break
        amp = np.bincount(np.maximum(dof_grain, 0), weights=v[:, q] ** 2 * (dof_grain >= 0))
        modes.append(np.flatnonzero(amp > 1e-6 * amp.max()).tolist())
    detail = "; ".join(f"mode {q + 1}: grains {m[:20]}{' ...' if len(m) > 20 else ''}" for q, m in enumerate(modes))
    return FloppyModeError(
        f"{label} is singular: {len(modes) or 'an unresolved number of'} floppy mode(s) beyond the global "
        f"translations and the two-contact rotations -- {detail or 'no mode isolated'}. Such clusters are "
        "held by too few contacts (a packing far from equilibrium?); remove them or equilibrate the packing.")


def _scaled_system(k: StiffnessMatrix, tie: int):
    """The matrix actually factorised: K plus the two-contact penalties, without the three
    translations of grain block ``tie`` (tied to the ground), Jacobi-scaled.  Returns
    (S K S, the scale s, the kept dofs); the strain dofs stay last.

    Jacobi scaling puts every dof in the units of its own stiffness (pivots ~ 1): it changes
    nothing in exact arithmetic and keeps a Cholesky of mixed m / rad / strain units accurate."""
    keep = np.setdiff1d(np.arange(k.n_dofs), 6 * tie + np.arange(3))
    kr = (k.matrix + _floppy_penalty(k)).tocsr()[keep][:, keep].tocsr()
    d = kr.diagonal()
    if np.any(d <= 0):
        bad = np.unique(k.dof_grain[keep][d <= 0])
        raise FloppyModeError(f"dofs with zero stiffness (e.g. all contacts of a grain sliding): grains {bad[:20].tolist()}")
    s = 1.0 / np.sqrt(d)
    return (sp.diags(s) @ kr @ sp.diags(s)).tocsr(), s, keep


def elastic_moduli(state, material: Material | None = None, *, solver: str = "auto", verify: bool = True,
                   ground: int | None = None, **stiffness_options) -> ElasticModuli:
    """The 6x6 elastic moduli of an equilibrated state (5.7), checked by stress-imposed solves (5.3).

    ``state``: a :class:`StiffnessMatrix`, or a Simulation/Packing (then ``stiffness_options``
    go to :func:`stiffness_matrix`).  ``solver``: ``"pardiso"`` (MKL through pypardiso),
    ``"cholmod"`` (SuiteSparse through cvxopt), ``"superlu"`` (SciPy), or ``"auto"``: the first
    of these installed.  ``verify``: also solve the stress-imposed problem (a second, independent
    factorisation) and report ``agreement``.  ``ground``: user index of the grain whose
    translations are removed (default: the first non-rattler).  z counts the contacts of the
    force-carrying network (rattlers' contacts excluded), so that z* = z / (1 - x0).
    """
    timings = {}
    if isinstance(state, StiffnessMatrix):
        k = state
    else:
        t0 = time.perf_counter()
        k = stiffness_matrix(state, material, **stiffness_options)
        timings["stiffness_matrix"] = time.perf_counter() - t0
    timings["assembly"] = k.assembly_seconds
    factor_cls = _solver_class(solver)
    n = k.grains.size
    g = 6 * n
    tie = 0 if ground is None else int(np.searchsorted(k.grains, ground))
    if tie >= n or k.grains[tie] != (k.grains[0] if ground is None else ground):
        raise ValueError(f"ground grain {ground} is a rattler or does not exist")
    ks, s, keep = _scaled_system(k, tie)
    ng = g - 3
    kt_s, l_s = ks[:ng, :ng].tocsc(), ks[ng:, :ng]
    k_s = ks[ng:, ng:].toarray()

    t0 = time.perf_counter()
    try:
        factor = factor_cls(kt_s)
    except np.linalg.LinAlgError:
        raise _diagnose_floppy(kt_s, k.dof_grain[keep][:ng], factor_cls, "K~") from None
    timings["factorisation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rhs = l_s.T.toarray()
    x = factor.solve(rhs)
    residual = float(np.linalg.norm(kt_s @ x - rhs) / np.linalg.norm(rhs))
    schur = k_s - l_s @ x
    timings["solves"] = time.perf_counter() - t0
    unscale = 1.0 / s[ng:]
    c = schur * np.outer(unscale, unscale) / k.volume
    c_stress, agreement = None, float("nan")
    if verify:
        t0 = time.perf_counter()
        try:
            full_factor = factor_cls(ks.tocsc())
        except np.linalg.LinAlgError:
            raise _diagnose_floppy(ks.tocsr(), k.dof_grain[keep], factor_cls, "K") from None
        rhs = np.zeros((ks.shape[0], 6))
        rhs[ng:, :] = np.diag(s[ng:] * k.volume)        # Omega * unit stress, scaled
        compliance = full_factor.solve(rhs)[ng:] * s[ng:, None]
        c_stress = np.linalg.inv(compliance)
        agreement = float(np.max(np.abs(c - c_stress)) / np.max(np.abs(c)))
        timings["stress_imposed"] = time.perf_counter() - t0
    net = k.network
    sim_n = net.n_grains
    phi = net.solid_fraction()
    x0 = k.rattlers.size / sim_n
    density = k.material.density * phi * (1.0 - x0)
    return ElasticModuli(
        C=c, C_stress=c_stress, agreement=agreement,
        symmetry_error=float(np.max(np.abs(c - c.T)) / np.max(np.abs(c))),
        stress=net.stress, solid_fraction=phi, rattler_fraction=x0,
        coordination=net.coordination(), coordination_nonrattler=2.0 * net.size / n,
        density=density, stiffness=k, solver=factor_cls.name, residual=residual, timings=timings)


# --------------------------------------------------------------------------- estimates
@dataclass
class VoigtEstimates:
    """Voigt (affine) estimates (5.18)-(5.27) from the contact list, and their ingredients."""

    C0: float
    D_tilde: float
    alpha_T: float
    A: np.ndarray        # A_alpha (5.21)
    B: np.ndarray        # B_alpha_beta (5.21)
    C11: float
    C22: float
    C33: float
    C12: float
    C13: float
    C23: float
    C44: float
    C55: float           # with the spin correction (5.25)
    C55_no_spin: float
    bulk: float          # B^V (5.27)
    Z13: float           # Z(1/3) (5.11)
    mean_kn: float       # <K_N> over the contact list
    mean_kn_estimate: float   # (5.10)

    def ti(self) -> TransverseIsotropy:
        c = np.zeros((6, 6))
        c[0, 0], c[1, 1], c[2, 2] = self.C11, self.C22, self.C33
        c[0, 1] = c[1, 0] = self.C12
        c[0, 2] = c[2, 0] = self.C13
        c[1, 2] = c[2, 1] = self.C23
        c[3, 3], c[4, 4], c[5, 5] = self.C44, self.C55, self.C55
        return transversely_isotropic(c)


def voigt_estimates(k: StiffnessMatrix) -> VoigtEstimates:
    """The closed forms (5.19)-(5.27) on the non-rattler network of ``k``, with z, Phi over all
    grains (N_c / Omega = 3 z Phi / (pi <D^3>), (5.8)).

    Notes on the printed formulas, re-derived here from (4.3), (5.9) and (5.14):
    * (5.10): <K_N> carries (3 pi)^{1/3} where the text prints pi^{1/3} (the thesis reports
      (5.10) within 1 % of the contact list, which only the derived factor achieves);
    * (5.27): B^V = C0 Z(1/3) / 9 (the first line prints C0 / 3; its second line agrees with / 9).

    For a ``contact_law="linear"`` matrix the linear-contact forms (5.32)-(5.33) are used:
    C0' = 3 z Phi <D^2> K_N^L / (pi <D^3>), A'_a = <n_a^2>, B'_ab = <n_a^2 n_b^2> (no force
    weights), B^V = C0' / 9; ``D_tilde`` is then <D^2>^(1/2) and ``mean_kn_estimate`` is K_N^L.
    """
    net = k.network
    material = k.material
    radii = net.radii
    dia = 2.0 * radii
    mean_d, mean_d3 = float(np.mean(dia)), float(np.mean(dia**3))
    z, phi = net.coordination(), net.solid_fraction()
    p = float(np.trace(net.stress) / 3.0)
    e_t = material.E_tilde
    alpha = material.kt_over_kn
    linear = k.contact_law == "linear"
    f = net.normal_force / np.mean(net.normal_force)
    f13 = np.ones(net.size) if linear else f ** (1.0 / 3.0)
    n2 = net.normal**2
    a = np.mean(f13[:, None] * n2, axis=0)
    b = np.einsum("c,ca,cb->ab", f13, n2, n2) / net.size
    dij = net.effective_diameter()
    d_tilde = float(np.mean(0.25 * (dia[net.i] + dia[net.j]) ** 2 * dij ** (1.0 / 3.0))) ** (3.0 / 7.0)
    c0 = (3.0 ** (4.0 / 3.0) / (2.0 * np.pi ** (2.0 / 3.0)) * (z * phi) ** (2.0 / 3.0) * d_tilde ** (7.0 / 3.0)
          / (mean_d3 ** (2.0 / 3.0) * mean_d ** (1.0 / 3.0)) * e_t ** (2.0 / 3.0) * p ** (1.0 / 3.0))
    diag = [c0 * ((1 - alpha) * b[q, q] + alpha * a[q]) for q in range(3)]
    z13 = float(np.mean(net.normal_force ** (1.0 / 3.0)) / np.mean(net.normal_force) ** (1.0 / 3.0))
    mean_kn_est = ((3.0 * np.pi) ** (1.0 / 3.0) * z13 / (2.0 * (z * phi) ** (1.0 / 3.0)) * mean_d3 ** (1.0 / 3.0)
                   * float(np.mean(dij ** (1.0 / 3.0))) / mean_d ** (1.0 / 3.0) * e_t ** (2.0 / 3.0) * p ** (1.0 / 3.0))
    bulk = c0 * z13 / 9.0   # (1/9) sum_ab C^V_ab = C0 <f^1/3> / 9: the second line of (5.27)
    if linear:
        kl = float(k.kn[0])
        d_tilde = float(np.sqrt(np.mean(dia**2)))
        c0 = 3.0 * z * phi / (np.pi * mean_d3) * d_tilde**2 * kl                       # (5.33)
        diag = [c0 * ((1 - alpha) * b[q, q] + alpha * a[q]) for q in range(3)]          # (5.32)
        bulk, mean_kn_est = c0 / 9.0, kl
    return VoigtEstimates(
        C0=c0, D_tilde=d_tilde, alpha_T=alpha, A=a, B=b, C11=diag[0], C22=diag[1], C33=diag[2],
        C12=c0 * (1 - alpha) * b[0, 1], C13=c0 * (1 - alpha) * b[0, 2], C23=c0 * (1 - alpha) * b[1, 2],
        C44=c0 * ((1 - alpha) * b[1, 2] + 0.25 * alpha * (a[1] + a[2])),
        C55=c0 * ((1 - alpha) * b[0, 1] + alpha * a[0] * a[1] / (a[0] + a[1])),
        C55_no_spin=c0 * ((1 - alpha) * b[0, 1] + 0.25 * alpha * (a[0] + a[1])),
        bulk=bulk, Z13=z13, mean_kn=float(np.mean(k.kn)), mean_kn_estimate=mean_kn_est)


@dataclass
class ReussEstimate:
    """Reuss estimate of the proportional-load compliance S_P (5.28)-(5.31).

    ``S_P_contacts`` sums the trial-force energy exactly over the contacts (an upper bound on
    the true S_P by the complementary-energy principle); ``S_P_formula`` is (5.30).  Both use the
    normalisation of (5.29), Delta W = Omega S_P delta^2 sigma_1^2 / 2 ((5.30) is written for
    sigma_1 -> P and is rescaled by (P / sigma_1)^2).
    """

    S_P_contacts: float
    S_P_formula: float
    Z53: float           # Z~(5/3) (5.31)


def reuss_estimate(k: StiffnessMatrix) -> ReussEstimate:
    """S_P^R of (5.30) and its exact contact sum on the network of ``k``."""
    net = k.network
    material = k.material
    fn, ft = net.normal_force, np.linalg.norm(net.tangential_force, axis=1)
    sigma1 = float(net.stress[0, 0])
    p = float(np.trace(net.stress) / 3.0)
    alpha = material.kt_over_kn
    kt = np.where(k.kt > 0, k.kt, np.inf)
    energy = float(np.sum(fn**2 / k.kn + ft**2 / kt))       # 2 Delta W^R / delta^2
    sp_contacts = energy / (net.volume * sigma1**2)
    rt = ft / fn
    z53 = float(np.mean(fn ** (5.0 / 3.0) * (1.0 + rt**2 / alpha)) / np.mean(fn) ** (5.0 / 3.0))
    dia = 2.0 * net.radii
    z, phi = net.coordination(), net.solid_fraction()
    dhat = float(np.mean(net.effective_diameter() ** (-1.0 / 3.0)))
    formula_p = (2.0 * (3.0 * np.pi / (z * phi)) ** (2.0 / 3.0) * np.mean(dia**3) ** (2.0 / 3.0) * dhat
                 / np.mean(dia) ** (5.0 / 3.0) * z53 / (material.E_tilde ** (2.0 / 3.0) * p ** (1.0 / 3.0)))
    return ReussEstimate(sp_contacts, float(formula_p * (p / sigma1) ** 2), z53)


# --------------------------------------------------------------------------- DEM probes
@dataclass
class ProbeResponse:
    """Stress response of the full DEM to an axial strain increment (fixed lateral lengths)."""

    strain: float                    # the strain applied, 1 - L / L0 (as requested to the time-step rule)
    stress_increment: np.ndarray     # sigma(probed) - sigma(reference), 3x3, Pa
    steps: int
    converged: bool


def probe_response(state, material: Material | None = None, strain: float = 1e-7, *, axis: int = 0,
                   friction: float | None = None, ramp: int = 1000, max_steps: int = 400_000, chunk: int = 2000,
                   tolerance: float = 1e-4) -> ProbeResponse:
    """Apply d eps = ``strain`` (compression > 0) to ``axis`` at a constant rate over ``ramp``
    steps, then relax the full DEM at fixed cell; return sigma(probed) - sigma(unprobed) at
    the same step.

    Both copies are exact clones of the state (saved and reloaded, so the unprobed one continues
    the original trajectory bit for bit) run in lockstep, so residual motion of the reference
    cancels in the difference; stops when it changes by less than ``tolerance`` (relative)
    over three chunks.  ``friction``: Coulomb coefficient during the probe (default: the
    material's); a huge value (e.g. 1e6) gives the response of the contact network without
    sliding, the hypothesis of the stiffness matrix (thesis Fig. 4.16, mu = infinity).
    """
    import tempfile
    from pathlib import Path

    from .simulation import Simulation

    sim = _as_simulation(state, material)
    if not (abs(strain) < 0.1 and strain != 0 and math.isfinite(strain)):
        raise ValueError(f"strain must be a small non-zero increment, got {strain!r}")
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis!r}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.h5"
        sim.save(path)
        runs = [Simulation.load(path, progress=False) for _ in range(2)]
    for r in runs:
        r._set_control(modes=["fixed"] * 3, strain_rate=[0.0] * 3)
        r._core.cell_rate = np.zeros(3)
        if friction is not None:
            r.friction = friction
    # The strain is applied at a constant rate over `ramp` steps, not as a jump: the
    # tangential springs integrate relative velocities (the affine part eps_dot o r included),
    # so a jump of the cell would move the grains without loading their tangential springs.
    rates = [0.0] * 3
    rates[axis] = -math.log1p(-strain) / (ramp * runs[1].dt)
    modes = ["fixed"] * 3
    modes[axis] = "strain_rate"
    runs[1]._set_control(modes=modes, strain_rate=rates)
    for r in runs:
        r.run(steps=ramp)
    runs[1]._set_control(modes=["fixed"] * 3, strain_rate=[0.0] * 3)
    runs[1]._core.cell_rate = np.zeros(3)
    applied = 1.0 - runs[1].cell[axis] / runs[0].cell[axis]    # exact, whatever the time-step updates
    history, steps, converged = [], ramp, False
    while steps < max_steps:
        for r in runs:
            r.run(steps=chunk)
        steps += chunk
        history.append(runs[1].stress() - runs[0].stress())
        if len(history) >= 4:
            ref = np.max(np.abs(history[-1]))
            if all(np.max(np.abs(history[-q] - history[-q - 1])) <= tolerance * ref for q in (1, 2, 3)):
                converged = True
                break
    if not converged:
        warnings.warn(f"probe_response: not converged after {steps} steps", RuntimeWarning, stacklevel=2)
    return ProbeResponse(float(applied), history[-1], steps, converged)


@dataclass
class QuasiElasticRange:
    """Full-DEM responses to growing axial strains beside the elastic predictions (4.19)."""

    strains: np.ndarray
    axial: np.ndarray            # d sigma_1 (DEM)
    lateral: np.ndarray          # d sigma_2 (DEM, mean of the two lateral axes)
    axial_elastic: np.ndarray    # C11 d eps
    lateral_elastic: np.ndarray  # C12 d eps
    tolerance: float
    axial_range: float           # largest strain up to which |error| <= tolerance on sigma_1
    lateral_range: float

    @property
    def axial_error(self):
        return self.axial / self.axial_elastic - 1.0

    @property
    def lateral_error(self):
        return self.lateral / self.lateral_elastic - 1.0


def quasi_elastic_range(state, material: Material | None = None, strains=None, *, tolerance: float = 0.05,
                        moduli: ElasticModuli | None = None, **probe_options) -> QuasiElasticRange:
    """The quasi-elastic range of Fig. 4.13: largest axial strain increment for which the DEM
    response agrees with d sigma_1 = C11 d eps, d sigma_2 = C12 d eps (4.19) within ``tolerance``."""
    sim = _as_simulation(state, material)
    strains = np.logspace(-7, -4, 7) if strains is None else np.sort(np.asarray(strains, float))
    moduli = elastic_moduli(sim, verify=False) if moduli is None else moduli
    ti = moduli.ti
    axial, lateral = [], []
    for e in strains:
        r = probe_response(sim, strain=float(e), **probe_options)
        axial.append(r.stress_increment[0, 0])
        lateral.append(0.5 * (r.stress_increment[1, 1] + r.stress_increment[2, 2]))
    axial, lateral = np.array(axial), np.array(lateral)
    pa, pl = ti.C11 * strains, ti.C12 * strains

    def reach(dem, pred):
        ok = np.abs(dem / pred - 1.0) <= tolerance
        bad = np.flatnonzero(~ok)
        last = (bad[0] - 1) if bad.size else strains.size - 1
        return float(strains[last]) if last >= 0 else 0.0

    return QuasiElasticRange(strains, axial, lateral, pa, pl, tolerance, reach(axial, pa), reach(lateral, pl))


def elastic_strain_integral(sigma1, c11, sigma_min: float | None = None, sigma_max: float | None = None,
                            points: int = 2001) -> float:
    """eps_1^el = int dsigma_1 / C11(sigma_1) (4.24), C11 interpolated as a piecewise power law
    (linear in log-log) between the recorded states."""
    s, c = np.asarray(sigma1, float), np.asarray(c11, float)
    if s.shape != c.shape or s.ndim != 1 or s.size < 2 or np.any(s <= 0) or np.any(c <= 0):
        raise ValueError("sigma1 and c11 must be matching 1-d arrays of >= 2 positive values")
    order = np.argsort(s)
    s, c = s[order], c[order]
    lo = s[0] if sigma_min is None else float(sigma_min)
    hi = s[-1] if sigma_max is None else float(sigma_max)
    if not (s[0] <= lo < hi <= s[-1]):
        raise ValueError(f"integration bounds must lie within the recorded stresses [{s[0]}, {s[-1]}]")
    grid = np.geomspace(lo, hi, points)
    inv = 1.0 / np.exp(np.interp(np.log(grid), np.log(s), np.log(c)))
    return float(scipy.integrate.trapezoid(inv, grid))

