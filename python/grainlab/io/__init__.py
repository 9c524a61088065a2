"""Input/output: a lab's files in, results out.

* :mod:`.images` -- projections (TIFF / HDF5 / NumPy, raw with flat and dark fields or as line
  integrals), reconstructed volumes and label images in; volumes and labels out as TIFF;
* :mod:`.rtk` -- RTK's ThreeDCircularProjectionGeometry XML files in and out;
* :mod:`.hdf5` -- grainlab's HDF5 projection files (projections with their geometry);
* :mod:`.tables` -- per-grain tables as CSV and VTU point clouds (ParaView);
* :mod:`.mesh` -- DEM grains as VTU; :mod:`.dem_state` -- DEM states (exact restart);
* :mod:`.atomic` -- the atomic, refuse-to-overwrite writing every writer uses.
"""
from .hdf5 import geometry_from_group, geometry_to_group, load_projections, save_projections
from .images import DataFileError, read_images, read_labels, read_projections, read_volume, write_tiff
from .rtk import RTKDetectorLayout, RTKGeometryError, read_rtk_geometry, write_rtk_geometry
from .tables import read_table_csv, write_points_vtu, write_table_csv

__all__ = ["save_projections", "load_projections", "geometry_to_group", "geometry_from_group",
           "read_projections", "read_volume", "read_labels", "read_images", "write_tiff", "DataFileError",
           "read_rtk_geometry", "write_rtk_geometry", "RTKDetectorLayout", "RTKGeometryError",
           "write_table_csv", "read_table_csv", "write_points_vtu"]
