"""Figures of the sec. 2.8 experiment (reconstruction, segmentation, accuracy)."""
from __future__ import annotations

import numpy as np

from .tomo import _pyplot


def plot_reconstruction(volume, labels=None, container=None, path=None, title: str = "reference state"):
    """Horizontal and vertical slices through a reconstruction (Fig. 2.18) and, if given, the
    segmentation on the same slices (Fig. 2.20; container in gray)."""
    plt = _pyplot()
    v = np.asarray(volume.data if hasattr(volume, "data") else volume)
    nz, ny, nx = v.shape
    rows = 1 if labels is None else 2
    fig, axes = plt.subplots(rows, 2, figsize=(7, 3.6 * rows), squeeze=False,
                             gridspec_kw={"width_ratios": [nx / nz, nx / ny]})
    # [z, y, x]: horizontal slice = fixed y, vertical slice = fixed z
    axes[0, 0].imshow(v[:, ny // 2, :], cmap="gray", origin="lower")
    axes[0, 0].set_title(f"{title}: horizontal slice")
    axes[0, 1].imshow(v[nz // 2, :, :], cmap="gray", origin="lower", aspect="equal")
    axes[0, 1].set_title("vertical slice")
    if labels is not None:
        lab = np.asarray(labels)
        cmap = plt.get_cmap("tab20")
        for k, sl in enumerate(((slice(None), ny // 2, slice(None)), (nz // 2, slice(None), slice(None)))):
            img = np.ma.masked_equal(lab[sl], 0)
            axes[1, k].imshow(np.zeros_like(lab[sl]), cmap="gray", vmin=0, vmax=1, origin="lower")
            if container is not None:
                axes[1, k].imshow(np.ma.masked_equal(np.asarray(container)[sl].astype(int), 0), cmap="Greys",
                                  vmin=0, vmax=2, origin="lower")
            axes[1, k].imshow(img % 20, cmap=cmap, vmin=0, vmax=19, origin="lower", interpolation="nearest")
        axes[1, 0].set_title("segmentation")
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=120)
    return fig


def plot_accuracy(results: dict, path=None):
    """Standard deviation over grains of the D-DPC error on scan 3 against the number of
    projections and the photon count (u in voxels, w in degrees)."""
    plt = _pyplot()
    study = results["studies"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    names = list(study)
    x = np.arange(len(names))
    for k, (ax, key, unit) in enumerate(zip(axes, ("u_vox", "w_deg"), ("voxel", "degree"))):
        for c, comp in enumerate("xyz"):
            vals = [study[n]["error"][key][c][1] for n in names]
            ax.bar(x + (c - 1) * 0.27, vals, width=0.27, label=comp)
        ax.set_xticks(x)
        ax.set_xticklabels([n.replace("projections_", "").replace("photons_", "I0=") for n in names], rotation=30)
        ax.set_yscale("log")
        ax.set_ylabel(f"std of the error [{unit}]")
        ax.set_title("translation" if k == 0 else "rotation")
        ax.legend()
    fig.suptitle("D-DPC on scan 3: number of projections (2, 4, 8) and photon count (4 projections)")
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=120)
    return fig
