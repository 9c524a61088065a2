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
