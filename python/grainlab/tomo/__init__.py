"""Tomography: geometries, volumes, forward projection and its exact adjoint (thesis 2.3-2.4),
the synthetic scanner, SART reconstruction and grain segmentation (sec. 2.8)."""
from .geometry import ConeBeam3D, Fan2D, Geometry, Parallel2D, Parallel3D, VectorGeometry, stage_rotation
from .volume import Volume
from .projector import GeometryWarning, METHODS, backproject, naive_chord, project
from .reconstruction import SartResult, air_offset, discrepancy_target, noise_sigma, relative_noise, sart, snr
from .segmentation import Segmentation, SegmentationWarning, quality, segment
from . import scanner

__all__ = [
    "ConeBeam3D", "Fan2D", "Geometry", "Parallel2D", "Parallel3D", "VectorGeometry", "stage_rotation",
    "Volume", "project", "backproject", "naive_chord", "GeometryWarning", "METHODS",
    "sart", "SartResult", "snr", "noise_sigma", "relative_noise", "discrepancy_target", "air_offset",
    "segment", "Segmentation", "SegmentationWarning", "quality", "scanner",
]
