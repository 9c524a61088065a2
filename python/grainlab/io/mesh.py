"""Mesh exports through meshio: grains as VTU point clouds for ParaView (Glyph by radius)."""
from __future__ import annotations

import meshio
import numpy as np

__all__ = ["write_grains_vtu"]


def write_grains_vtu(path, positions, radii, **point_data) -> None:
    """Write spheres as VTK vertices with a ``radius`` field and any (N,) or (N, 3) fields."""
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[0]
    if positions.shape != (n, 3):
        raise ValueError(f"positions must have shape (N, 3), got {positions.shape}")
    data = {"radius": np.asarray(radii, dtype=np.float64)}
    for name, value in point_data.items():
        value = np.asarray(value, dtype=np.float64)
        if value.shape[0] != n:
            raise ValueError(f"point field {name!r} has {value.shape[0]} rows for {n} grains")
        data[name] = value
    if data["radius"].shape != (n,):
        raise ValueError("radii must have one value per grain")
    meshio.write(path, meshio.Mesh(positions, [("vertex", np.arange(n).reshape(-1, 1))], point_data=data),
                 file_format="vtu")
