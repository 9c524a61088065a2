"""Input/output: HDF5 for volumes, projections and geometries (meshio export comes with DEM)."""
from .hdf5 import geometry_from_group, geometry_to_group, load_projections, save_projections

__all__ = ["save_projections", "load_projections", "geometry_to_group", "geometry_from_group"]
