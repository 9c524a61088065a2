"""Figures (matplotlib only lives here)."""
from .ddpc import plot_motions
from .tomo import plot_geometry, plot_projections

__all__ = ["plot_projections", "plot_geometry", "plot_motions"]
