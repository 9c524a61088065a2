"""Figures of thesis chapter 4 from oedometer run summaries (:func:`grainlab.dem.report.collect`).

Every function takes ``curves``: state -> {"sigma1", "branch", <measure>: mean over samples,
<measure>_std: spread} for one program, and writes a PNG if ``path`` is given.  States keep the
thesis's colours across figures; loading is drawn solid, unloading dashed with open markers.
"""
from __future__ import annotations

import numpy as np

from .tomo import _pyplot

COLOURS = {"DHi": "tab:blue", "DHo": "tab:cyan", "DLi": "tab:red", "DLo": "tab:orange", "LLi": "tab:green",
           "LLo": "tab:olive"}


def _finish(fig, path):
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        _pyplot().close(fig)
    return fig


def _pieces(c):
    """The curve cut where the branch changes, in record order: [(record indices, unloading,
    cycle)].  Each piece after the first starts at the last record of the one before (an
    unloading at the peak it comes down from, a reloading where the unloading ended), so the
    pieces join; the repeated cycles of Figs. 4.24-4.25 are drawn as the path they are."""
    b = np.asarray(c["branch"])
    cycle = np.asarray(c.get("cycle", np.zeros(b.size)))
    cycle = cycle.astype(int) if cycle.size == b.size else np.zeros(b.size, int)
    down = b == "unloading"
    pieces, start = [], 0
    for k in range(1, b.size + 1):
        if k == b.size or down[k] != down[k - 1]:
            pieces.append((np.arange(start - 1 if pieces else start, k), bool(down[k - 1]), int(cycle[k - 1])))
            start = k
    return pieces


def plot_versus_stress(curves, quantity: str, ylabel: str, ax=None, estimate: str | None = None,
                       unloading: bool = True, logy: bool = False):
    """``quantity`` (e.g. "solid_fraction") versus sigma1 for each state; ``estimate``: one or
    two other measures drawn dotted / dash-dotted (e.g. the (4.17) predictions of K0)."""
    plt = _pyplot()
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 3.6))
    estimates = [] if estimate is None else [estimate] if isinstance(estimate, str) else list(estimate)
    for state, c in curves.items():
        colour = COLOURS.get(state)
        s = np.asarray(c["sigma1"]) / 1e3
        y = np.asarray(c[quantity])
        err = np.asarray(c.get(quantity + "_std", np.zeros_like(y)))
        labelled = False
        for idx, down, cycle in _pieces(c):
            if down and not unloading:
                continue
            # first loading solid; reloadings solid and thinner; unloadings dashed, open markers
            style = dict(ls="--", lw=1.0, mfc="white") if down else dict(ls="-", lw=1.2 if cycle == 0 else 0.8)
            ax.errorbar(s[idx], y[idx], yerr=err[idx], color=colour, marker="o", ms=4, capsize=2,
                        label=None if labelled else state, **style)
            labelled = True
            for est, (ls, marker) in zip(estimates, [(":", "x"), ("-.", "+")]):
                ax.plot(s[idx], np.asarray(c[est])[idx], color=colour, ls=ls, marker=marker, ms=4, lw=1.0)
    ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(r"$\sigma_1$ (kPa)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=2)
    return ax


def figure_panels(curves, panels, path=None, title: str | None = None, unloading: bool = True):
    """Side-by-side :func:`plot_versus_stress` panels: ``panels`` = [(quantity, ylabel, estimate)]."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    for ax, (q, label, est) in zip(axes[0], panels):
        plot_versus_stress(curves, q, label, ax, est, unloading=unloading)
    if title:
        fig.suptitle(title, fontsize=10)
    return _finish(fig, path)


K0_ESTIMATES = ("K0_estimate_first_order", "K0_estimate")


def plot_k0(curves, path=None, unloading: bool = False,
            title="Fig. 4.6: K0 (solid); (4.17) with first-order f2 (dotted), with binned (4.14) f2 (dash-dot)"):
    """Fig. 4.6: K0 with the (4.17) estimates, oedometrically (left) and isotropically (right)
    assembled states."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, suffix in zip(axes, "oi"):
        sub = {s: c for s, c in curves.items() if s.endswith(suffix)}
        if sub:
            plot_versus_stress(sub, "K0", r"$K_0$", ax, K0_ESTIMATES, unloading=unloading)
        ax.set_title(f"{'oedometrically' if suffix == 'o' else 'isotropically'} assembled", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return _finish(fig, path)


def plot_initial_arrays(initial, key_x: str, key_y: str, xlabel: str, ylabel: str, path=None, title=None,
                        centres: bool = False, logx: bool = False):
    """Curves of one record's arrays per state (e.g. z(h) of the initial states, Fig. 4.1)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for state, arrays in initial.items():
        x = np.asarray(arrays[key_x])
        if centres:
            x = 0.5 * (x[1:] + x[:-1])
        ax.plot(x, np.asarray(arrays[key_y]), color=COLOURS.get(state), marker="o", ms=3, label=state)
    if logx:
        ax.set_xscale("symlog", linthresh=1e-3)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=2)
    if title:
        ax.set_title(title, fontsize=9)
    return _finish(fig, path)


def plot_fabric_histogram(arrays, path=None, title="Fig. 4.7: |n1| histogram"):
    """Fig. 4.7: density of |n1| with the order-2 and order-4 Legendre representations (4.10)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    e = np.asarray(arrays["fabric_edges"])
    u = 0.5 * (e[1:] + e[:-1])
    ax.bar(u, arrays["fabric_density"], width=e[1] - e[0], color="0.8", edgecolor="0.4", label="DEM")
    ax.plot(u, arrays["fabric_order2"], "k-", label="order 2")
    ax.plot(u, arrays["fabric_order4"], "k--", label="order 4")
    ax.set_xlabel(r"$|n_1|$")
    ax.set_ylabel("density")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return _finish(fig, path)


def plot_mobilisation(arrays, path=None, title="Figs. 4.17-4.18: friction mobilisation"):
    """Figs. 4.17-4.18: mean ||F_T|| / mu F_N, and the sliding / nearly sliding fractions, vs |n1|."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    e = np.asarray(arrays["mobilisation_edges"])
    u = 0.5 * (e[1:] + e[:-1])
    axes[0].plot(u, arrays["mobilisation_mean"], "ko-")
    axes[0].set_ylabel(r"$\langle \|F_T\| / \mu F_N \rangle$")
    axes[1].plot(u, arrays["sliding"], "ko-", label="= 1")
    axes[1].plot(u, arrays["nearly_sliding"], "ks--", mfc="white", label="> 0.95")
    axes[1].set_ylabel("fraction of contacts")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel(r"$|n_1|$")
    fig.suptitle(title, fontsize=10)
    return _finish(fig, path)


def plot_k0_versus_ratio(curves, path=None, title="Fig. 4.14: K0 versus C12/C11"):
    """Fig. 4.14: K0 against C12/C11 over the recorded states (the line K0 = C12/C11 dashed)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    lo, hi = 1.0, 0.0
    for state, c in curves.items():
        x, y = np.asarray(c["C12_over_C11"]), np.asarray(c["K0"])
        ax.plot(x, y, "o", color=COLOURS.get(state), label=state, ms=4)
        finite = np.isfinite(x) & np.isfinite(y)
        if finite.any():
            lo, hi = min(lo, x[finite].min(), y[finite].min()), max(hi, x[finite].max(), y[finite].max())
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    ax.set_xlabel(r"$C_{12}/C_{11}$")
    ax.set_ylabel(r"$K_0$")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return _finish(fig, path)
