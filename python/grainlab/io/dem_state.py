"""HDF5 storage of a DEM simulation's full state (exact restart).

Layout (SI units)::

    /grains/reduced_positions, velocities, spins, forces, torques, radii   (N, 3) / (N,)
    /cell/length, rate                       (3,)
    /measures/contact_stress, kinetic_stress, affine_viscous_stress (3, 3); voigt_modulus, affine_viscosity (3,)
    /contacts/i, j, tangential_force, history_normal, tangential_stiffness, reference,
              reference_length               the Verlet list and its history (attr builds)
    attrs: format, time, steps, time_step, material (JSON), settings (JSON), control (JSON)

Reduced positions are stored rather than x = L s so that a restart is bit for bit.  Files are
written to a temporary name and then renamed over the target: an interrupted or failed write
never damages a checkpoint that is already there.
"""
from __future__ import annotations

import json
import os

import h5py
import numpy as np

FORMAT = "grainlab.dem.state/1"

__all__ = ["write_state", "read_state", "write_state_group", "read_state_group", "write_json_atomic", "FORMAT"]


def write_state(path, state: dict, overwrite: bool = False) -> None:
    """Write ``state`` (groups of arrays plus JSON-able attrs) atomically to ``path``."""
    path = os.fspath(path)
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    tmp = f"{path}.tmp-{os.getpid()}"
    try:
        with h5py.File(tmp, "w") as f:
            write_state_group(f, state)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_state_group(group: h5py.Group, state: dict) -> None:
    """Write ``state`` into an open HDF5 group (a file root or a record inside a larger file)."""
    group.attrs["format"] = FORMAT
    for key, value in state["attrs"].items():
        group.attrs[key] = json.dumps(value) if isinstance(value, (dict, list)) else value
    for group_name, arrays in state["groups"].items():
        g = group.create_group(group_name)
        for name, value in arrays.items():
            if np.ndim(value) == 0 and not isinstance(value, np.ndarray):
                g.attrs[name] = value
            else:
                g.create_dataset(name, data=np.asarray(value))


def read_state(path, group: str = "/") -> dict:
    """Read a state written by :func:`write_state` (JSON attrs decoded), from the file's root or
    from ``group`` inside it (e.g. a record of an oedometer run)."""
    with h5py.File(path, "r") as f:
        if group not in f:
            raise KeyError(f"{path} has no group {group!r}")
        return read_state_group(f[group], where=f"{path}:{group}")


def read_state_group(g: h5py.Group, where: str = "") -> dict:
    if g.attrs.get("format") != FORMAT:
        raise ValueError(f"{where or g.name} is not a grainlab DEM state (format {g.attrs.get('format')!r})")
    attrs = {}
    for key, value in g.attrs.items():
        if isinstance(value, str) and value[:1] in "{[":
            value = json.loads(value)
        attrs[key] = value
    groups = {}
    for group_name, sub in g.items():
        if not isinstance(sub, h5py.Group):
            continue
        arrays = {name: d[()] for name, d in sub.items() if isinstance(d, h5py.Dataset)}
        arrays.update({name: v for name, v in sub.attrs.items()})
        groups[group_name] = arrays
    return {"attrs": attrs, "groups": groups}


def write_json_atomic(path, obj) -> None:
    """Write ``obj`` as JSON to a temporary name and rename it over ``path`` (the progress and
    index files of resumable runs: an interrupted write never leaves a truncated file)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, default=float)
    os.replace(tmp, path)
