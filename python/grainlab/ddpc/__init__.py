"""D-DPC: discrete digital projection correlation (thesis ch. 2-3).

So far: grains and their Lagrangian projection (2.9)-(2.14).
"""
from .grains import GrainSet

__all__ = ["GrainSet"]
