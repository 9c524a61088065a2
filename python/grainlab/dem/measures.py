"""Internal-state measures of a packing (thesis sec. 4.3-4.4): density, coordination, forces,
fabric and force anisotropy, friction mobilisation.

All work on the force-carrying :class:`~grainlab.dem.network.ContactNetwork` (rattlers removed
where the thesis removes them) and are vectorised NumPy.  Axis 1 of the thesis is ``axis=0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import ContactNetwork, find_rattlers

__all__ = ["InternalState", "internal_state", "force_moments", "fabric_legendre", "fabric_histogram",
           "force_anisotropy", "k0_estimate", "mobilisation", "mobilisation_profile", "neighbour_anisotropy",
           "FORCE_PDF_BINS"]

FORCE_PDF_BINS = np.linspace(0.0, 5.0, 51)


def force_moments(network: ContactNetwork, alpha) -> np.ndarray:
    """Reduced moments Z(alpha) = <F_N^alpha> / <F_N>^alpha (4.9)."""
    f = network.normal_force
    if f.size == 0:
        raise ValueError("no contact: the moments of the force distribution are undefined")
    a = np.atleast_1d(np.asarray(alpha, float))
    return np.array([np.mean(f**x) / np.mean(f) ** x for x in a]).reshape(np.shape(alpha))


def fabric_legendre(normals: np.ndarray, axis: int = 0) -> dict:
    """c~2 (4.12), and the Legendre coefficients A2 (4.11) and A4 of (4.10) for the density of
    u = |n_axis| on [0, 1]: P(u) = 1 + A2 (3u^2 - 1) + A4 (35u^4 - 30u^2 + 3).

    The coefficients are the projections of the sample onto the Legendre polynomials (the L2
    fit): <u^2> = 1/3 + 4 A2 / 15, <u^4> = 1/5 + 8 A2 / 35 + 64 A4 / 315."""
    n = np.asarray(normals, float)
    if n.ndim != 2 or n.shape[1] != 3 or n.shape[0] == 0:
        raise ValueError(f"normals must be a non-empty (m, 3) array, got shape {n.shape}")
    u2 = n[:, axis] ** 2
    m2, m4 = float(np.mean(u2)), float(np.mean(u2**2))
    a2 = 15.0 / 4.0 * (m2 - 1.0 / 3.0)
    a4 = (m4 - 1.0 / 5.0 - 8.0 / 35.0 * a2) * 315.0 / 64.0
    return {"c2": m2 - 1.0 / 3.0, "A2": a2, "A4": a4}


def fabric_histogram(normals: np.ndarray, axis: int = 0, bins: int = 20) -> dict:
    """Fig. 4.7: the density of u = |n_axis| on [0, 1] (``bins`` equal bins) beside the
    Legendre representations (4.10) truncated after order 2 and order 4, at the bin centres."""
    n = np.asarray(normals, float)
    fab = fabric_legendre(n, axis)
    density, edges = np.histogram(np.abs(n[:, axis]), bins=bins, range=(0.0, 1.0), density=True)
    u = 0.5 * (edges[1:] + edges[:-1])
    order2 = 1.0 + fab["A2"] * (3.0 * u**2 - 1.0)
    return {"edges": edges, "density": density, "order2": order2,
            "order4": order2 + fab["A4"] * (35.0 * u**4 - 30.0 * u**2 + 3.0), **fab}


def _orientation_bins(u: np.ndarray, bins: int):
    """Equal bins of u = |n_axis| on [0, 1]: (edges, bin of each contact, count per bin)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.minimum(np.searchsorted(edges, u, side="right") - 1, bins - 1)
    return edges, which, np.bincount(which, minlength=bins)


def force_anisotropy(network: ContactNetwork, axis: int = 0, bins: int = 10, method: str = "bins") -> float:
    """f~2 (4.14): with F(u) the mean normal force of the contacts with |n_axis| = u, divided by
    <F_N>, f~2 = int_0^1 F(u) u^2 du - 1/3 (the sphere integral of an axisymmetric function,
    (1/4 pi) int dOmega = int_0^1 du).

    ``method="bins"``: F averaged over ``bins`` equal bins in u (a bin without contact is an
    error: use fewer bins).  ``"first_order"``: f~2 = <f n^2> - <n^2>, the first-order relation
    behind (4.16), defined for any set of directions (lattices included)."""
    u = np.abs(network.normal[:, axis])
    f = network.normal_force / np.mean(network.normal_force)
    if method == "first_order":
        return float(np.mean(f * u**2) - np.mean(u**2))
    if method != "bins":
        raise ValueError(f"method must be 'bins' or 'first_order', got {method!r}")
    edges, which, count = _orientation_bins(u, bins)
    if np.any(count == 0):
        raise ValueError(f"force_anisotropy: {int(np.sum(count == 0))} of {bins} orientation bins are empty; use fewer bins")
    mean_f = np.bincount(which, weights=f, minlength=bins) / count
    weight = (edges[1:] ** 3 - edges[:-1] ** 3) / 3.0          # int_bin u^2 du
    return float(np.sum(mean_f * weight) - 1.0 / 3.0)


def k0_estimate(c2: float, f2: float) -> float:
    """K0 from the anisotropies, (4.17) as it follows from (4.16):
    K0 = (2 - 3 (c~2 + f~2)) / (2 + 6 (c~2 + f~2)).

    The thesis prints the denominator as 2 + 3 (c~2 + f~2), which does not follow from (4.16):
    with <n2^2> = (1 - <n1^2>) / 2 and f2^(2) = (1 - f2^(1)) / 2 (normalisation (4.13) with
    p -> 1), sigma_1 ~ 1/3 + s and sigma_2 ~ 1/3 - s/2, s = c~2 + f~2, whose ratio is the form
    above (to first order 1 - 9 s / 2; the printed one gives 1 - 3 s).  With the first-order
    f~2 (``force_anisotropy(method="first_order")``) the form above is exact for the normal-force
    stress of contacts of equal length, which the tests check."""
    s = c2 + f2
    return (2.0 - 3.0 * s) / (2.0 + 6.0 * s)


def mobilisation(network: ContactNetwork, mu: float) -> np.ndarray:
    """||F_T|| / (mu F_N) per contact (Figs. 4.17-4.18); inf where mu = 0 and F_T != 0."""
    ft = np.linalg.norm(network.tangential_force, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ft / (mu * network.normal_force)
    return np.where(ft == 0.0, 0.0, r)


def mobilisation_profile(network: ContactNetwork, mu: float, axis: int = 0, bins: int = 10,
                         nearly: float = 0.95) -> dict:
    """Figs. 4.17-4.18: mean ||F_T|| / (mu F_N), and the fractions of sliding (at the Coulomb
    limit to round-off) and nearly sliding (> ``nearly``) contacts, in equal bins of |n_axis|
    (nan in an empty bin)."""
    if not mu > 0:
        raise ValueError(f"friction mobilisation needs mu > 0, got {mu!r}")
    r = mobilisation(network, mu)
    edges, which, count = _orientation_bins(np.abs(network.normal[:, axis]), bins)
    count = count.astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(which, weights=r, minlength=bins) / count
        sliding = np.bincount(which, weights=(r >= 1.0 - 1e-9), minlength=bins) / count
        near = np.bincount(which, weights=(r > nearly), minlength=bins) / count
    return {"edges": edges, "count": count, "mean": mean, "sliding": sliding, "nearly_sliding": near}


def neighbour_anisotropy(packing, gaps, axis: int = 0, rattlers: np.ndarray | None = None) -> dict:
    """c~2(h) and z(h) (Figs. 4.1, 4.9): the fabric and the coordination of the pairs closer
    than a gap h (surface to surface), for each h in ``gaps`` (contacts are h = 0).  Grains
    flagged in ``rattlers`` are left out of both."""
    gaps = np.atleast_1d(np.asarray(gaps, float))
    if np.any(gaps < 0):
        raise ValueError("gaps must be >= 0")
    i, j, overlap = packing.overlaps(margin=float(gaps.max()))
    keep = np.ones(packing.n, bool) if rattlers is None else ~np.asarray(rattlers, bool)
    sel = keep[i] & keep[j]
    i, j, overlap = i[sel], j[sel], overlap[sel]
    d = packing.positions[j] - packing.positions[i]
    d -= packing.cell * np.round(d / packing.cell)
    n = d / np.linalg.norm(d, axis=1)[:, None]
    c2, z = [], []
    for h in gaps:
        close = -overlap <= h if h > 0 else overlap > 0
        c2.append(float(np.mean(n[close, axis] ** 2) - 1.0 / 3.0) if close.any() else float("nan"))
        z.append(2.0 * float(np.sum(close)) / int(keep.sum()))
    return {"gap": gaps, "c2": np.array(c2), "z": np.array(z)}


@dataclass
class InternalState:
    """The state variables of Table 4.1 and sec. 4.3-4.4 for one configuration."""

    solid_fraction: float          # Phi
    void_ratio: float              # e = 1/Phi - 1 (4.23)
    coordination: float            # z = 2 Nc / N, Nc the force-carrying (non-rattler) contacts
    coordination_star: float       # z* = z / (1 - x0)
    rattler_fraction: float        # x0
    mean_normal_force: float       # <F_N>
    mean_normal_force_estimate: float   # (4.8)
    Z2: float
    Z13: float
    force_pdf: tuple               # (bin edges in f = F_N / <F_N>, density)
    K0: float                      # sigma_2 / sigma_1 (mean lateral)
    K0_normal: float               # the same ratio of the normal forces' part of the stress
    c2: float                      # (4.12)
    A2: float
    A4: float
    f2: float                      # (4.14), binned (nan if a bin is empty, e.g. a lattice)
    f2_first_order: float          # <f n1^2> - <n1^2>
    K0_estimate: float             # (4.17), from f2 (f2_first_order if f2 is nan)
    K0_estimate_first_order: float  # (4.17) with f2_first_order (no c2 x f2 product neglected)
    sliding_fraction: float        # contacts with ||F_T|| >= mu F_N (to round-off)
    nearly_sliding_fraction: float  # ||F_T|| / mu F_N > 0.95
    stress: np.ndarray


def internal_state(state, material=None, *, axis: int = 0, min_contacts: int = 2, bins: int = 10,
                   nearly: float = 0.95) -> InternalState:
    """All the measures of one Simulation or Packing (+ material); rattlers (fewer than
    ``min_contacts`` force-carrying contacts, recursively) are removed from z*, the force
    statistics and the fabric, as in the thesis."""
    from .network import _as_simulation, contact_network

    sim = _as_simulation(state, material)
    net = contact_network(sim)
    if net.size == 0:
        raise ValueError("the packing has no contact: its internal state is undefined")
    rattler = find_rattlers(net, min_contacts)
    x0 = float(np.mean(rattler))
    kept = net.subset(~rattler[net.i] & ~rattler[net.j])
    dia = 2.0 * net.radii
    phi = net.solid_fraction()
    z = kept.coordination()                      # force-carrying contacts: z* = z / (1 - x0)
    z_star = 2.0 * kept.size / max(1, int(np.sum(~rattler)))
    sigma = net.stress
    sigma_normal, _ = net.stress_parts()
    p = float(np.trace(sigma) / 3.0)
    fab = fabric_legendre(kept.normal, axis)
    try:
        f2 = force_anisotropy(kept, axis, bins)
    except ValueError:
        f2 = float("nan")
    f2_first = force_anisotropy(kept, axis, method="first_order")
    lateral = [a for a in range(3) if a != axis]

    def lateral_ratio(stress):              # K0: the mean lateral over the axial component
        return float(np.mean([stress[a, a] for a in lateral]) / stress[axis, axis])
    mu = sim.material.mu
    mob = mobilisation(kept, mu) if mu > 0 else np.zeros(kept.size)
    f = kept.normal_force / np.mean(kept.normal_force)
    density, edges = np.histogram(f, bins=FORCE_PDF_BINS, density=True)
    return InternalState(
        solid_fraction=phi, void_ratio=1.0 / phi - 1.0, coordination=z, coordination_star=z_star,
        rattler_fraction=x0, mean_normal_force=float(np.mean(kept.normal_force)),
        mean_normal_force_estimate=float(np.pi * np.mean(dia**3) * p / (z * phi * np.mean(dia))),
        Z2=float(force_moments(kept, 2.0)), Z13=float(force_moments(kept, 1.0 / 3.0)), force_pdf=(edges, density),
        K0=lateral_ratio(sigma), K0_normal=lateral_ratio(sigma_normal),
        c2=fab["c2"], A2=fab["A2"],
        A4=fab["A4"], f2=f2, f2_first_order=f2_first,
        K0_estimate=k0_estimate(fab["c2"], f2 if np.isfinite(f2) else f2_first),
        K0_estimate_first_order=k0_estimate(fab["c2"], f2_first),
        sliding_fraction=float(np.mean(mob >= 1.0 - 1e-9)) if mu > 0 else 0.0,
        nearly_sliding_fraction=float(np.mean(mob > nearly)) if mu > 0 else 0.0, stress=sigma)
