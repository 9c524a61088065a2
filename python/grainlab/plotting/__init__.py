"""Figures (matplotlib only lives here)."""
from .ddpc import plot_motions, plot_summary
from .tomo import plot_geometry, plot_projections
from .experiment import plot_accuracy, plot_reconstruction

__all__ = ["plot_projections", "plot_geometry", "plot_motions", "plot_summary", "plot_reconstruction", "plot_accuracy"]
