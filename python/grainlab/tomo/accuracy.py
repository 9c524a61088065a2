"""Accuracy studies of the projection model against closed forms (thesis sec. 3.3).

:func:`ellipse_discretisation_error` is the experiment of Figs. 3.5, 3.6 and 3.8: the
relative error (3.22) between the exact parallel-beam projection of an ellipse, (3.21), and
the projection of its voxel discretisation (sharp, or smooth = partial volume by k x k
binning; homogeneous, or the linear attenuation (3.23)).
"""
from __future__ import annotations

import numpy as np

from .geometry import Parallel2D
from .phantoms import (ellipse_image, ellipse_projection, linear_ellipse_image, linear_ellipse_projection,
                       relative_error, thesis_linear_attenuation)
from .projector import project
from .volume import Volume

__all__ = ["ellipse_discretisation_error"]


def ellipse_discretisation_error(a_over_l: float, b_over_a: float = 0.5, smooth: bool = False,
                                 heterogeneous: bool = False, n_angles: int = 120, supersample: int = 10,
                                 method: str = "jacobs", center=(0.0, 0.0)) -> float:
    """epsilon (3.22) for an ellipse of semi-axes a (along x) and b = b_over_a * a (along z),
    in units of the voxel size l = 1, projected in parallel beam over ``n_angles`` angles evenly
    spaced in [0, 180) onto unit pixels.

    ``smooth`` averages each voxel over a ``supersample`` x ``supersample`` sub-grid (the
    thesis's 10 x 10 binning); ``heterogeneous`` uses the linear attenuation (3.23).
    """
    a = float(a_over_l)
    b = b_over_a * a
    n = int(np.ceil(2 * a + 4))
    shape = (n, n)
    geo = Parallel2D(1.0, int(np.ceil(n * np.sqrt(2))) + 2, np.arange(n_angles) * 180.0 / n_angles)
    k = supersample if smooth else 1
    if heterogeneous:
        grad, mu0 = thesis_linear_attenuation(a)
        img = linear_ellipse_image(shape, 1.0, a, b, grad, mu0, center=center, supersample=k)
        exact = linear_ellipse_projection(geo, a, b, grad, mu0, center=center)
    else:
        img = ellipse_image(shape, 1.0, a, b, center=center, supersample=k)
        exact = ellipse_projection(geo, a, b, center=center)
    return relative_error(exact, project(Volume(img, 1.0), geo, method=method))
