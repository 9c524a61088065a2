"""HDF5 storage of projections, volumes and geometries.

Layout of a projection file (all lengths in the user's unit, angles in degrees)::

    /projections              float array (n_angles, rows, cols) or (n_angles, cols)
    /geometry                 group, attrs: kind (class name), params (JSON of the ideal
                              geometry's constructor arguments, if any)
    /geometry/det_center ...  the sample-frame vectors of VectorGeometry (always present)
    /volume, /labels          optional: the projected volume [z, y, x] and labels,
                              attrs voxel_size and origin in (x, y, z) order

Writers never replace an existing file unless ``overwrite=True``, and check everything before
opening it for writing.
"""
from __future__ import annotations

import json

import h5py
import numpy as np

from ..tomo import geometry as geom
from ..tomo.volume import Volume
from .atomic import check_target

_IDEAL = {"Parallel2D": geom.Parallel2D, "Fan2D": geom.Fan2D, "Parallel3D": geom.Parallel3D,
          "ConeBeam3D": geom.ConeBeam3D}


def geometry_to_group(group: h5py.Group, geometry: geom.Geometry) -> None:
    vg = geometry.vectors()
    group.attrs["kind"] = type(geometry).__name__
    if type(geometry).__name__ in _IDEAL:
        params = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in geometry.__dict__.items()
                  if k != "ndim" and not k.startswith("_")}
        group.attrs["params"] = json.dumps(params)
    group.attrs["detector_shape"] = np.asarray(vg.detector_shape)
    for name in ("det_center", "det_u", "det_v", "source", "ray_direction"):
        value = getattr(vg, name)
        if value is not None:
            group.create_dataset(name, data=value)


def geometry_from_group(group: h5py.Group) -> geom.Geometry:
    kind = group.attrs["kind"]
    if kind in _IDEAL and "params" in group.attrs:
        return _IDEAL[kind](**json.loads(group.attrs["params"]))
    arrays = {name: group[name][()] for name in ("det_center", "det_u", "det_v", "source", "ray_direction")
              if name in group}
    return geom.VectorGeometry(detector_shape=tuple(group.attrs["detector_shape"]), **arrays)


def _check_target(path, overwrite: bool) -> None:
    check_target(path, overwrite)


def save_projections(path, projections, geometry: geom.Geometry, volume: Volume | None = None,
                     labels=None, overwrite: bool = False, **attrs) -> None:
    """Write projections with their geometry (and optionally the volume and labels)."""
    p = np.asarray(projections)
    if p.shape != geometry.projection_shape:
        raise ValueError(f"projections shape {p.shape} does not match the geometry's {geometry.projection_shape}")
    if labels is not None and (volume is None or np.shape(labels) != volume.shape):
        raise ValueError("labels need a volume of the same shape")
    _check_target(path, overwrite)
    with h5py.File(path, "w") as f:
        f.create_dataset("projections", data=p, compression="gzip")
        geometry_to_group(f.create_group("geometry"), geometry)
        if volume is not None:
            d = f.create_dataset("volume", data=volume.data, compression="gzip")
            d.attrs["voxel_size"] = volume.voxel_size
            d.attrs["origin"] = volume.origin
        if labels is not None:
            f.create_dataset("labels", data=np.asarray(labels), compression="gzip")
        for k, v in attrs.items():
            f.attrs[k] = v


def load_projections(path) -> dict:
    """Read a file written by :func:`save_projections`: dict with projections, geometry,
    and volume / labels / attrs when present."""
    with h5py.File(path, "r") as f:
        out = {"projections": f["projections"][()], "geometry": geometry_from_group(f["geometry"]),
               "attrs": dict(f.attrs)}
        if "volume" in f:
            d = f["volume"]
            out["volume"] = Volume(d[()], d.attrs["voxel_size"], d.attrs["origin"])
        if "labels" in f:
            out["labels"] = f["labels"][()]
    return out


def grains_to_group(group: h5py.Group, grains) -> None:
    """Store a :class:`grainlab.ddpc.GrainSet`: its voxels, boxes, centres and labels."""
    group.create_dataset("data", data=grains._data, compression="gzip", compression_opts=4, shuffle=True)
    for name, value in (("offsets", grains._offsets), ("shapes_zyx", grains._shapes_zyx),
                        ("first_centres", grains._first), ("centres", grains.centres), ("labels", grains.labels)):
        group.create_dataset(name, data=value)
    group.attrs["voxel_size"] = grains.voxel_size
    if grains.grid_shape is not None:
        group.attrs["grid_shape"] = np.asarray(grains.grid_shape)
        group.attrs["grid_origin"] = grains.grid_origin


def grains_from_group(group: h5py.Group):
    from ..ddpc.grains import GrainSet

    return GrainSet(group["data"][()], group["offsets"][()], group["shapes_zyx"][()], group["first_centres"][()],
                    group["centres"][()], group.attrs["voxel_size"], group["labels"][()],
                    grid_shape=group.attrs.get("grid_shape"), grid_origin=group.attrs.get("grid_origin"))
