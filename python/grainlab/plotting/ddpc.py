"""D-DPC figures."""
from __future__ import annotations

import numpy as np

from .tomo import _pyplot


def plot_motions(q_true, q_measured, path=None):
    """Measured against true motion components (translations; rotations in degrees)."""
    plt = _pyplot()
    q_true, q_measured = np.asarray(q_true), np.asarray(q_measured)
    nt = 3 if q_true.shape[1] == 6 else 2
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, sl, unit, conv in ((axes[0], slice(0, nt), "length unit", 1.0),
                               (axes[1], slice(nt, None), "degrees", 180 / np.pi)):
        t, m = q_true[:, sl].ravel() * conv, q_measured[:, sl].ravel() * conv
        lim = max(np.abs(t).max(), np.abs(m).max()) * 1.1 or 1.0
        ax.plot([-lim, lim], [-lim, lim], "k-", lw=0.8)
        ax.plot(t, m, "o", ms=4)
        ax.set_xlabel(f"true ({unit})")
        ax.set_ylabel(f"D-DPC ({unit})")
        ax.set_title("translations" if sl.start == 0 else "rotations")
        ax.set_aspect("equal")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_summary(table: dict, title: str = "D-DPC", unit: str = "length unit of the geometry"):
    """One state's D-DPC result at a glance, from :func:`grainlab.ddpc.pipeline.grain_table`:
    the displacement field seen from above (x-z plane: arrows of (u_x, u_z), colour u_y), then
    each grain's translation and rotation components with their predicted 2-sigma bars.
    Grains whose solve did not converge are drawn as crosses; translation-only grains (no
    visible rotation) have no rotation points."""
    plt = _pyplot()
    three_d = "u_y" in table
    status = np.asarray(table["status"])
    ok = np.isin(status, ("converged", "translation only"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    ax = axes[0]
    x, z = np.asarray(table["x"]), np.asarray(table["z"])
    ux, uz = np.asarray(table["u_x"]), np.asarray(table["u_z"])
    colour = np.asarray(table["u_y"]) if three_d else np.zeros_like(ux)
    ax.scatter(x[~ok], z[~ok], marker="x", c="k", s=30, label="not converged / not observable")
    q = ax.quiver(x, z, ux, uz, colour, cmap="coolwarm", angles="xy", scale_units="xy",
                  scale=max(float(np.nanmax(np.hypot(ux, uz))), 1e-300) / (0.08 * max(np.ptp(x), np.ptp(z), 1e-300)))
    if three_d:
        fig.colorbar(q, ax=ax, label=f"u_y [{unit}]")
    ax.set_xlabel(f"x [{unit}]")
    ax.set_ylabel(f"z [{unit}]")
    ax.set_title("displacements (x-z plane, arrows not to scale)", fontsize=9)
    ax.set_aspect("equal")
    idx = np.arange(len(status))
    comps = [("u_x", "x"), ("u_y", "y"), ("u_z", "z")] if three_d else [("u_x", "x"), ("u_z", "z")]
    ax = axes[1]
    for k, (name, a) in enumerate(comps):
        ax.errorbar(idx + 0.15 * (k - 1), table[name], yerr=2 * np.nan_to_num(np.asarray(table[f"std_{name}"])),
                    fmt="o", ms=3, capsize=2, label=f"u_{a}")
    ax.set_xlabel("grain (table row)")
    ax.set_ylabel(f"translation [{unit}]")
    ax.set_title("translations, 2 sigma bars", fontsize=9)
    ax.legend(fontsize=8)
    ax = axes[2]
    rot = [("w_x_deg", "x"), ("w_y_deg", "y"), ("w_z_deg", "z")] if three_d else [("w_deg", "y")]
    for k, (name, a) in enumerate(rot):
        ax.errorbar(idx + 0.15 * (k - 1), table[name], yerr=2 * np.nan_to_num(np.asarray(table["std_" + name])),
                    fmt="o", ms=3, capsize=2, label=f"w_{a}")
    ax.set_xlabel("grain (table row)")
    ax.set_ylabel("rotation [deg]")
    n_t = int(np.sum(status == "translation only"))
    ax.set_title("rotations, 2 sigma bars" + (f" ({n_t} translation-only grains left out)" if n_t else ""),
                 fontsize=9)
    ax.legend(fontsize=8)
    counts = {s: int(np.sum(status == s)) for s in dict.fromkeys(status)}
    fig.suptitle(f"{title} -- " + ", ".join(f"{v} {k}" for k, v in counts.items()), fontsize=10)
    fig.tight_layout()
    return fig
