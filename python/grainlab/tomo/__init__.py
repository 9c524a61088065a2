"""Tomography: geometries, volumes, forward projection and its exact adjoint (thesis 2.3-2.4)."""
from .geometry import ConeBeam3D, Fan2D, Geometry, Parallel2D, Parallel3D, VectorGeometry, stage_rotation
from .volume import Volume
from .projector import GeometryWarning, METHODS, backproject, naive_chord, project

__all__ = [
    "ConeBeam3D", "Fan2D", "Geometry", "Parallel2D", "Parallel3D", "VectorGeometry", "stage_rotation",
    "Volume", "project", "backproject", "naive_chord", "GeometryWarning", "METHODS",
]
