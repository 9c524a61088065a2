"""Plots of geometries and projections."""
from __future__ import annotations

import numpy as np


def _pyplot():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_projections(projections, angles=None, path=None, max_panels: int = 6, title: str = "projections"):
    """A row of projection images (3D) or a sinogram (2D); saved to ``path`` if given."""
    plt = _pyplot()
    p = np.asarray(projections)
    if p.ndim == 2:
        fig, ax = plt.subplots(figsize=(5, 4))
        im = ax.imshow(p, aspect="auto", cmap="gray_r", origin="lower")
        ax.set_xlabel("detector column")
        ax.set_ylabel("angle index")
        fig.colorbar(im, ax=ax, label="log(I0/I)")
    else:
        idx = np.linspace(0, p.shape[0] - 1, min(max_panels, p.shape[0])).astype(int)
        fig, axes = plt.subplots(1, len(idx), figsize=(2.6 * len(idx), 2.8), squeeze=False)
        vmax = float(p.max()) or 1.0
        for ax, a in zip(axes[0], idx):
            ax.imshow(p[a], cmap="gray_r", origin="lower", vmin=0, vmax=vmax)
            ax.set_title(f"θ = {angles[a]:.1f}°" if angles is not None else f"#{a}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_geometry(geometry, volume=None, ax=None, every: int = 1, rays: int = 5):
    """Top view (Oxz plane, sample frame) of sources/detectors and a few rays per angle."""
    plt = _pyplot()
    vg = geometry.vectors()
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5))
    xz = [0, 2] if vg.ndim == 3 else [0, 1]
    o, d, _ = vg.rays(1)
    cols = vg.detector_shape[-1]
    pick = np.linspace(0, cols - 1, min(rays, cols)).astype(int)
    for a in range(0, vg.n_angles, every):
        oo = o[a, vg.detector_shape[0] // 2] if vg.ndim == 3 else o[a]
        dd = d[a, vg.detector_shape[0] // 2] if vg.ndim == 3 else d[a]
        det = vg.pixel_positions(1)[a, vg.detector_shape[0] // 2] if vg.ndim == 3 else vg.pixel_positions(1)[a]
        ax.plot(det[:, 0, xz[0]], det[:, 0, xz[1]], "k-", lw=2)
        for j in pick:
            start = oo[j, 0] if vg.is_cone else det[j, 0] - 2 * np.abs(det).max() * dd[j, 0]
            end = det[j, 0]
            ax.plot([start[xz[0]], end[xz[0]]], [start[xz[1]], end[xz[1]]], "-", lw=0.6, alpha=0.6)
    if volume is not None:
        lo, hi = volume.lower, volume.upper
        i, k = (0, 2) if volume.ndim == 3 else (0, 1)
        ax.add_patch(plt.Rectangle((lo[i], lo[k]), hi[i] - lo[i], hi[k] - lo[k], fill=False, ec="r", lw=1.5))
    ax.set_aspect("equal")
    ax.set_xlabel("x (sample frame)")
    ax.set_ylabel("z (sample frame)")
    return ax
