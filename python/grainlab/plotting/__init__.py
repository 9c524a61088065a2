"""Figures (matplotlib only lives here)."""
from .tomo import plot_geometry, plot_projections

__all__ = ["plot_projections", "plot_geometry"]
