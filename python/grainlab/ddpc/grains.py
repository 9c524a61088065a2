"""Grains of the reference state and their Lagrangian projection (thesis (2.9)-(2.14)).

A grain is the sub-volume of the reference reconstruction inside its label's bounding box
(attenuation kept on the label's voxels, zero elsewhere) plus its centre of mass x0.  Its
motion ``q_i = (u, w)`` -- translation u and rotation vector w (Rodrigues, (2.12)) about x0 --
is applied to the rays, never by resampling voxels; the projection of the assembly is the
sum over grains (2.10).  Kernel: ``cpp/include/grainlab/tomo/grain_projector.hpp``.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage, sparse

from .. import _core
from .._validation import float_array
from ..tomo.geometry import Geometry
from ..tomo.projector import check_method, check_subrays, check_detector_beyond, vector_geometry
from ..tomo.volume import Volume, box_corners
from .jacobian import BlockJacobian

__all__ = ["GrainSet"]


class GrainSet:
    """The grains of a reference state.

    Build with :meth:`from_labels`.  Points are ``(x, [y,] z)``; per-grain sub-volumes are
    ``[z, y, x]`` (``[z, x]`` in 2D) like every volume in grainlab.

    Attributes
    ----------
    labels : (n,) label value of each grain, ascending.
    centres : (n, d) centre of mass x0 (attenuation-weighted), the centre of rotation.
    lower, upper : (n, d) corners of each grain's bounding box in the reference state.
    size : (n,) longest bounding-box side d, the rotation scale of the solver (Fig. 2.12).
    voxel_size : (d,) voxel size.
    """

    def __init__(self, data, offsets, shapes_zyx, first_centres, centres, voxel_size, labels,
                 grid_shape=None, grid_origin=None):
        self._data = data
        self._offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        self._shapes_zyx = np.ascontiguousarray(shapes_zyx, dtype=np.int64)
        self._shapes_xyz = np.ascontiguousarray(self._shapes_zyx[:, ::-1])
        self._first = np.ascontiguousarray(first_centres, dtype=np.float64)
        self.centres = np.ascontiguousarray(centres, dtype=np.float64)
        self.voxel_size = np.asarray(voxel_size, dtype=np.float64)
        self.labels = np.asarray(labels)
        self.grid_shape = None if grid_shape is None else tuple(int(s) for s in grid_shape)
        self.grid_origin = None if grid_origin is None else np.asarray(grid_origin, dtype=np.float64)
        self._visibility: dict = {}         # rotation_visibility per smoothing (the voxels never change)

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_labels(cls, attenuation, labels, voxel_size=1.0, origin=None) -> "GrainSet":
        """Grains from a reference attenuation volume and a label image of the same shape.

        ``labels`` holds non-negative integers, 0 being background; every other value present
        is one grain (grains are ordered by label value).  ``voxel_size`` and ``origin`` follow
        :class:`grainlab.tomo.Volume` (origin = centre of voxel 0, default: grid centred on O).
        """
        mu = float_array("attenuation", attenuation, ndim=(2, 3))
        lab = np.asarray(labels)
        if lab.shape != mu.shape:
            raise ValueError(f"labels shape {lab.shape} differs from attenuation shape {mu.shape}")
        if not np.issubdtype(lab.dtype, np.integer):
            raise TypeError(f"labels must be an integer array, got dtype {lab.dtype}")
        if lab.min() < 0:
            raise ValueError("labels must be non-negative (0 = background)")
        grid = Volume(mu, voxel_size, origin)
        ids = np.unique(lab)
        ids = ids[ids > 0]
        if ids.size == 0:
            raise ValueError("labels contain no grain (every voxel is background 0)")
        slices = ndimage.find_objects(lab)
        subs, origins = [], []
        for lid in ids:
            sl = slices[int(lid) - 1]
            sub = np.where(lab[sl] == lid, mu[sl], 0).astype(mu.dtype)
            if not sub.sum(dtype=np.float64) > 0:
                raise ValueError(f"grain with label {lid} has no positive attenuation (empty grain)")
            subs.append(sub)
            origins.append(grid.origin + np.array([s.start for s in sl])[::-1] * grid.voxel_size)
        return cls._packed(subs, origins, grid.voxel_size, ids, grid_shape=mu.shape, grid_origin=grid.origin)

    @classmethod
    def _packed(cls, subs, origins, h, labels, grid_shape=None, grid_origin=None) -> GrainSet:
        """A GrainSet from per-grain boxes ``subs`` ([z, y, x] arrays, zero outside the grain)
        whose voxel 0 is centred at ``origins``: concatenated voxels, boxes and attenuation-
        weighted centres of mass."""
        centres = [o + np.array(ndimage.center_of_mass(sub.astype(np.float64)))[::-1] * h
                   for sub, o in zip(subs, origins)]
        offsets = np.concatenate([[0], np.cumsum([sub.size for sub in subs])])
        data = np.ascontiguousarray(np.concatenate([sub.ravel() for sub in subs]))
        return cls(data, offsets, np.array([sub.shape for sub in subs]).reshape(len(subs), -1), np.array(origins),
                   np.array(centres), h, labels, grid_shape=grid_shape, grid_origin=grid_origin)

    @classmethod
    def from_volumes(cls, volumes) -> GrainSet:
        """Grains given one by one, each as a :class:`grainlab.tomo.Volume` holding that grain's
        attenuation (zero outside it) on its own small grid -- e.g. grains voxelised in their
        own boxes by a synthetic scanner, without ever forming the whole sample.

        Every volume must share one voxel size and dtype, and its grid must be a shift of the
        others' by whole voxels (one common reference grid); each grain is cropped to its
        non-zero voxels.
        """
        volumes = list(volumes)
        if not volumes:
            raise ValueError("no grain volumes given")
        for k, v in enumerate(volumes):
            if not isinstance(v, Volume):
                raise TypeError(f"grain {k} is a {type(v).__name__}, not a grainlab.tomo.Volume")
        h = volumes[0].voxel_size
        d = volumes[0].ndim
        dtype = volumes[0].data.dtype
        o0 = volumes[0].origin
        subs, origins = [], []
        for k, v in enumerate(volumes):
            if v.ndim != d or v.data.dtype != dtype or not np.allclose(v.voxel_size, h, rtol=1e-12, atol=0):
                raise ValueError(f"grain {k} differs from grain 0 in dimension, dtype or voxel size")
            shift = (v.origin - o0) / h
            if not np.allclose(shift, np.rint(shift), rtol=0, atol=1e-6):
                raise ValueError(f"grain {k}'s grid is not a whole-voxel shift of grain 0's")
            if np.any(v.data < 0):
                raise ValueError(f"grain {k} has negative attenuation")
            nz = np.nonzero(v.data)
            if nz[0].size == 0:
                raise ValueError(f"grain {k} has no positive attenuation (empty grain)")
            lo = np.array([a.min() for a in nz])
            hi = np.array([a.max() + 1 for a in nz])
            subs.append(np.ascontiguousarray(v.data[tuple(slice(a, b) for a, b in zip(lo, hi))]))
            origins.append(v.origin + lo[::-1] * h)
        return cls._packed(subs, origins, h, np.arange(1, len(volumes) + 1))

    # -- properties ----------------------------------------------------------------------
    @property
    def n_grains(self) -> int:
        return self._shapes_zyx.shape[0]

    def __len__(self) -> int:
        return self.n_grains

    @property
    def ndim(self) -> int:
        return self._shapes_zyx.shape[1]

    @property
    def dtype(self) -> np.dtype:
        return self._data.dtype

    @property
    def n_dofs(self) -> int:
        """Motion parameters per grain: 6 in 3D (u, w), 3 in 2D (u_x, u_z, w)."""
        return 6 if self.ndim == 3 else 3

    @property
    def lower(self) -> np.ndarray:
        return self._first - 0.5 * self.voxel_size

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self._shapes_xyz * self.voxel_size

    @property
    def size(self) -> np.ndarray:
        return np.max(self._shapes_xyz * self.voxel_size, axis=1)

    def sub_volume(self, i: int) -> Volume:
        """Grain i's reference sub-volume (a view of its voxels) as a :class:`Volume`."""
        a, b = self._offsets[i], self._offsets[i + 1]
        return Volume(self._data[a:b].reshape(self._shapes_zyx[i]), self.voxel_size, self._first[i])

    def select(self, indices) -> "GrainSet":
        """A GrainSet of the grains at ``indices`` (positions, not label values), sharing
        nothing mutable with this one."""
        idx = np.atleast_1d(np.asarray(indices, dtype=np.int64))
        if idx.size == 0 or idx.min() < 0 or idx.max() >= self.n_grains:
            raise IndexError(f"grain indices must lie in [0, {self.n_grains}), got {indices!r}")
        chunks = [self._data[self._offsets[i]:self._offsets[i + 1]] for i in idx]
        offsets = np.concatenate([[0], np.cumsum([c.size for c in chunks])])
        return GrainSet(np.ascontiguousarray(np.concatenate(chunks)), offsets, self._shapes_zyx[idx],
                        self._first[idx], self.centres[idx], self.voxel_size, self.labels[idx],
                        grid_shape=self.grid_shape, grid_origin=self.grid_origin)

    def reference_volume(self) -> Volume:
        """The grains pasted back on the full reference grid (background 0)."""
        if self.grid_shape is None:
            raise ValueError("this GrainSet does not know its reference grid")
        out = np.zeros(self.grid_shape, dtype=self.dtype)
        for i in range(self.n_grains):
            start = np.rint((self._first[i] - self.grid_origin) / self.voxel_size).astype(int)[::-1]
            sl = tuple(slice(s, s + n) for s, n in zip(start, self._shapes_zyx[i]))
            out[sl] += self.sub_volume(i).data
        return Volume(out, self.voxel_size, self.grid_origin)

    def rotation_visibility(self, smoothing: float = 1.5) -> np.ndarray:
        """How much each grain's image changes when it turns, against when it moves: (n,), the
        largest of :meth:`rotation_axes`' visibilities.

        It is 0 for a grain whose attenuation is symmetric under every rotation about its centre
        (a homogeneous sphere) and of the order of the relative difference of its axes for an
        ellipsoid.  Measured on partial-volume grains of radius 3-9 voxels (random sub-voxel
        centres and orientations): homogeneous spheres 0.014 (radius 3) down to 0.0066 (radius
        9), spheroids with axes 2-4 % apart 0.016-0.018, a sphere with a linear attenuation
        gradient of 30 % across it 0.012-0.016, ellipsoids with axes 10-20 % apart 0.046-0.079.
        """
        return self.rotation_axes(smoothing)[0].max(axis=1)

    def rotation_axes(self, smoothing: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
        """Each grain's rotation directions and how visible a rotation about each is:
        ``(visibility (n, r), axes (n, r, r))`` with r = 3 rotation components in 3D (1 in
        2D), visibilities ascending and the matching unit rotation axes as the columns of
        ``axes[i]``.

        For grain i with attenuation f and centre x0, a translation t changes f by
        -t . grad f and a rotation w by -w . ((x - x0) x grad f) (in 2D the scalar cross
        product).  With rotations scaled by the grain size d as the solver scales them
        (Fig. 2.12), T = sum grad f grad f^T and R = sum (r x grad f)(r x grad f)^T / d^2 with
        the cross term C give the rotation information left once translations are accounted
        for, the Schur complement S = R - C^T T^-1 C; its eigenvectors are the axes and the
        visibilities sqrt(lambda_k(S) / lambda_min(T)): the translation, as a fraction of d,
        that changes the image as much as a rotation of one radian about that axis.  A
        spheroid has one axis of visibility ~0 (its symmetry axis), a sphere three.  A model
        error equivalent to a translation of delta voxels turns into a rotation error of about
        delta / (visibility d) radians about that axis.  The gradients are taken on the grain
        smoothed by a Gaussian of ``smoothing`` voxels, which takes the one-voxel staircase of
        its voxelised edge out of the gradient's direction.
        """
        if not (np.isfinite(smoothing) and smoothing >= 0):
            raise ValueError(f"smoothing must be a non-negative number of voxels, got {smoothing!r}")
        key = float(smoothing)
        if key not in self._visibility:
            self._visibility[key] = self._rotation_axes(key)
        vis, axes = self._visibility[key]
        return vis.copy(), axes.copy()

    def _rotation_axes(self, smoothing: float):
        d = self.ndim
        r_dofs = 3 if d == 3 else 1
        vis = np.empty((self.n_grains, r_dofs))
        axes = np.empty((self.n_grains, r_dofs, r_dofs))
        pad = int(np.ceil(3 * smoothing)) + 1
        h = self.voxel_size[::-1]                                       # array axes (z, [y,] x)
        for i in range(self.n_grains):
            a, b = self._offsets[i], self._offsets[i + 1]
            f = np.pad(self._data[a:b].reshape(self._shapes_zyx[i]).astype(np.float64), pad)
            if smoothing > 0:
                f = ndimage.gaussian_filter(f, smoothing)
            grad = np.stack(np.gradient(f, *h)[::-1], axis=-1).reshape(-1, d)      # (x, [y,] z)
            pos = np.stack(np.indices(f.shape)[::-1], axis=-1).reshape(-1, d) * self.voxel_size
            w = f.ravel()
            r = pos - (pos * w[:, None]).sum(axis=0) / w.sum()
            size = float(np.max((np.array(f.shape[::-1]) - 2 * pad) * self.voxel_size))
            if d == 3:
                turn = np.cross(r, grad) / size
            else:
                turn = (r[:, 0] * grad[:, 1] - r[:, 1] * grad[:, 0])[:, None] / size
            t_info = grad.T @ grad
            cross = grad.T @ turn
            schur = turn.T @ turn - cross.T @ np.linalg.solve(t_info, cross)
            ev, vec = np.linalg.eigh(0.5 * (schur + schur.T))
            vis[i] = np.sqrt(np.clip(ev, 0.0, None) / float(np.linalg.eigvalsh(t_info).min()))
            axes[i] = vec
        return vis, axes

    # -- motion --------------------------------------------------------------------------
    def _motion(self, q) -> np.ndarray:
        if q is None:
            return np.zeros((self.n_grains, self.n_dofs))
        q = np.asarray(q)
        if q.shape != (self.n_grains, self.n_dofs):
            names = "(u_x, u_y, u_z, w_x, w_y, w_z)" if self.ndim == 3 else "(u_x, u_z, w)"
            raise ValueError(f"q must have shape ({self.n_grains}, {self.n_dofs}) = {names} per grain, got {q.shape}")
        if not np.issubdtype(q.dtype, np.floating) and not np.issubdtype(q.dtype, np.integer):
            raise TypeError(f"q must be numeric, got dtype {q.dtype}")
        q = np.ascontiguousarray(q, dtype=np.float64)
        if not np.all(np.isfinite(q)):
            raise ValueError("q contains NaN or inf")
        return q

    def moved_corners(self, q=None) -> np.ndarray:
        """Corners of the moved bounding boxes, shape (n, 2^d, d): x = Omega (X - x0) + u + x0."""
        q = self._motion(q)
        d = self.ndim
        corners = box_corners(self.lower, self.upper)
        rot = rotation_tensors(q[:, d:], d)
        return np.einsum("nij,ncj->nci", rot, corners - self.centres[:, None, :]) + (self.centres + q[:, :d])[:, None, :]

    def _prepare(self, geometry: Geometry, q):
        vg = vector_geometry(geometry, self.ndim)
        q = self._motion(q)
        c = self.moved_corners(q).reshape(-1, self.ndim)
        check_detector_beyond(vg, c.min(axis=0), c.max(axis=0), "moved grains")
        return vg, q

    def project(self, geometry: Geometry, q=None, method: str = "jacobs", subrays: int = 1) -> np.ndarray:
        """Projection of the grains moved by ``q`` (shape (n, 6) or (n, 3) in 2D; lengths in
        the voxel-size unit, rotations in radians), eqs. (2.10)-(2.14).  ``q=None`` is the
        reference state.  ``subrays`` as in :func:`grainlab.tomo.project` (sum over grains per
        sub-ray, then mean intensity).  ``method="joseph"`` projects the grains' voxels as an
        interpolated image (continuous in q) instead of piecewise-constant cells (the thesis's
        chord model)."""
        method = check_method(method, self.ndim, self.voxel_size)
        subrays = check_subrays(subrays)
        vg, q = self._prepare(geometry, q)
        out, _ = _core.tomo.project_grains(self._data, self._offsets, self._shapes_xyz, self._first, self.centres,
                                           list(self.voxel_size), q, vg, method, subrays)
        return out

    def footprints(self, geometry: Geometry, q=None, method: str = "jacobs") -> np.ndarray:
        """Pixels each moved grain can touch: int64 array (n_grains, n_angles, 4) holding the
        rectangle ``[row0, row1) x [col0, col1)`` (rows are 0..1 in 2D).  Every pixel whose ray
        meets the moved bounding box is inside (Fig. 2.8); the solver's Jacobian block of grain
        i lives there (2.34).  With ``method="joseph"`` the box is widened by half a voxel, the
        reach of the interpolation."""
        method = check_method(method, self.ndim, self.voxel_size)
        vg, q = self._prepare(geometry, q)
        return _core.tomo.grain_footprints(self._shapes_xyz, self._first, self.centres, list(self.voxel_size), q, vg,
                                           method)

    def block_jacobian(self, geometry: Geometry, q=None, subrays: int = 1, secant_step=None,
                       method: str = "jacobs") -> BlockJacobian:
        """Analytic Jacobian dP/dq of :meth:`project` (same ``subrays``), eq. (2.34), as a
        :class:`~grainlab.ddpc.jacobian.BlockJacobian`: grain i's columns stored on its
        footprint rectangles only, with the products J v, J^T r and the Fisher blocks computed
        in C++.  Column ``i * n_dofs + k`` is the derivative with respect to component k of
        grain i's motion (u in length units, w in radians); rows are ``projection.ravel()``.

        Computed in the same traversal as the projection: the attenuation jump at every crossed
        voxel face times the derivative of that face's crossing parameter, chained through the
        ray transform (2.11); see ``cpp/include/grainlab/tomo/grain_jacobian.hpp`` (also for the
        one-sided derivative used on rays through voxel edges, Fig. 2.13).  With the integrated
        beam each sub-ray's derivative is weighted by its share of the pixel intensity.

        ``secant_step`` (a length, scalar or one per grain) selects the thesis's pixel-level
        central finite differences instead: translations stepped by it, rotations by it / d, so
        every dof moves the grain's voxels by about that length.  A step of the order of a voxel
        gives the chord model's derivative smoothed over the step, free of the 1 / d'_c spikes
        of rays nearly parallel to voxel faces (views at 0 and 90 degrees).  A step of 0 gives
        that grain the analytic derivative.

        ``method`` is the projection model differentiated: any chord walk (``"jacobs"``,
        ``"siddon"``, ``"naive"`` give the same paths; the derivative follows Jacobs' walk) or
        ``"joseph"``, whose analytic derivative is bounded (sums of the interpolant's gradient
        along the ray) and needs no secant.
        """
        method = check_method(method, self.ndim, self.voxel_size)
        subrays = check_subrays(subrays)
        vg, q = self._prepare(geometry, q)
        steps = None
        if secant_step is not None:
            steps = np.ascontiguousarray(np.broadcast_to(np.asarray(secant_step, dtype=np.float64), (self.n_grains,)))
            if not np.all(np.isfinite(steps)) or np.any(steps < 0):
                raise ValueError("secant_step must be finite and >= 0 (0: analytic for that grain)")
        fp, offsets, values = _core.tomo.grain_jacobian(self._data, self._offsets, self._shapes_xyz, self._first,
                                                        self.centres, list(self.voxel_size), q, vg, subrays, steps,
                                                        method)
        return BlockJacobian(fp, offsets, values, vg.projection_shape, self.n_dofs)

    def jacobian(self, geometry: Geometry, q=None, subrays: int = 1, secant_step=None,
                 method: str = "jacobs") -> sparse.csc_matrix:
        """:meth:`block_jacobian` as a ``scipy.sparse`` CSC matrix of shape
        ``(n_pixels, n_grains * n_dofs)``."""
        return self.block_jacobian(geometry, q, subrays, secant_step, method).tocsc()

    def __repr__(self) -> str:
        return f"GrainSet(n_grains={self.n_grains}, ndim={self.ndim}, dtype={self.dtype}, voxel_size={self.voxel_size.tolist()})"


def rotation_tensors(w, ndim: int = 3) -> np.ndarray:
    """Rotation tensors from rotation vectors (Rodrigues (2.12)), vectorised over grains.

    3D: ``w`` (n, 3) -> (n, 3, 3).  2D: ``w`` (n,) or (n, 1), rotation about e_y acting on
    (x, z) as [[cos, sin], [-sin, cos]] -> (n, 2, 2).
    """
    w = np.asarray(w, dtype=np.float64)
    if ndim == 2:
        t = w.reshape(-1)
        c, s = np.cos(t), np.sin(t)
        return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)
    w = w.reshape(-1, 3)
    t = np.linalg.norm(w, axis=1)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1 - t**2 / 6 + t**4 / 120, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t**2 / 24 + t**4 / 720, (1 - np.cos(ts)) / ts**2)
    k = np.zeros((w.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2] = -w[:, 2], w[:, 1]
    k[:, 1, 0], k[:, 1, 2] = w[:, 2], -w[:, 0]
    k[:, 2, 0], k[:, 2, 1] = -w[:, 1], w[:, 0]
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)
