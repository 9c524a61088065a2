"""D-DPC: discrete digital projection correlation (thesis ch. 2-3).

Grains and their Lagrangian projection (2.9)-(2.14) with its analytic Jacobian (2.34), and
the Levenberg-Marquardt correlation of grain motions (2.1), (2.42).
"""
from . import noise
from .correlate import STATUS, CorrelationResult, correlate
from .grains import GrainSet

__all__ = ["GrainSet", "correlate", "CorrelationResult", "STATUS", "noise"]
