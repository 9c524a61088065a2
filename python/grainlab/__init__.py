"""grainlab: grain-scale mechanics of granular materials.

* :mod:`grainlab.tomo` -- geometries, volumes, the forward projector and its adjoint,
  analytic phantoms (thesis ch. 2-3).
* :mod:`grainlab.ddpc` -- grains and their Lagrangian projection (D-DPC, thesis ch. 2).
* :mod:`grainlab.dem` -- Hertz-Mindlin spheres in a periodic cell (DEM, thesis ch. 4).
"""
from importlib.metadata import PackageNotFoundError, version as _version

from . import _core

try:
    __version__ = _version("grainlab")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"


def has_openmp() -> bool:
    """Whether the compiled core was built with OpenMP."""
    return bool(_core.has_openmp())


def get_num_threads() -> int:
    """Number of threads the kernels will use (1 without OpenMP)."""
    return int(_core.get_max_threads())


def set_num_threads(n: int) -> None:
    """Set the number of OpenMP threads of the kernels (no effect without OpenMP)."""
    if int(n) != n or n < 1:
        raise ValueError(f"number of threads must be a positive integer, got {n!r}")
    _core.set_num_threads(int(n))


from . import tomo, ddpc, dem  # noqa: E402  (the subpackages use the helpers above)

__all__ = ["tomo", "ddpc", "dem", "has_openmp", "get_num_threads", "set_num_threads", "__version__"]
