"""Peer forward projectors for side-by-side benchmarks of the grainlab projector.

* :func:`rtk_cone_forward` / :class:`RTKConeProjector` -- RTK's CPU Joseph forward projector
  (``rtk.JosephForwardProjectionImageFilter``, PyPI ``itk-rtk``) driven by a
  ``rtk.ThreeDCircularProjectionGeometry`` built from a grainlab :class:`ConeBeam3D`.
* :func:`skimage_radon` / :class:`SkimageRadonProjector` -- ``skimage.transform.radon`` driven
  by a grainlab :class:`Parallel2D`.

Both return projections in grainlab's conventions (see ``grainlab/tomo/geometry.py``): the
line integral of the volume in physical length units, shape ``(n_angles, rows, cols)`` (3D)
or ``(n_angles, n_det)`` (2D).  The mappings are verified against analytic phantoms by
``benchmarks/check_peers.py``.

Mapping grainlab -> RTK (cone beam)
-----------------------------------
RTK (docs/Geometry.md of RTKConsortium/RTK) works in a *rotated frame* ``r = M_R X`` where
``X`` are the fixed (volume) coordinates and, for a pure gantry rotation,
``M_R = Ry(-g)`` with ``Ry(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]``
(the same form as grainlab's ``R_theta``).  In that frame the source sits at
``(0, 0, SID)``, the flat detector at ``z = SID - SDD`` (the beam runs towards ``-z``) and the
detector's physical coordinates ``(a, b)`` are ``(r_x - ProjectionOffsetX, r_y - ProjectionOffsetY)``.

grainlab: lab ``L = R_theta X``, source ``(0, 0, -so)``, beam towards ``+z``, detector at
``z = sd - so``, column axis ``+e_x``, row axis ``+e_y``.  The two frames are related by a
half turn about ``e_y``: ``r = Ry(180 deg) L = (-L_x, L_y, -L_z)``.  Hence, with the RTK
volume equal to the grainlab volume (same physical coordinates, identity direction):

* ``SID = source_origin``, ``SDD = source_detector`` (no source offsets);
* ``Ry(-g) = Ry(180) R_theta``  =>  ``GantryAngle g = 180 - theta`` (degrees, mod 360);
* detector: ``a = -u`` (columns mirrored), ``b = +v`` (rows unchanged), where
  ``(u, v)`` are grainlab's detector coordinates (offsets included);
* the RTK projection stack is an ITK image of size ``(cols, rows, n_angles)`` with direction
  ``diag(-1, 1, 1)``, spacing ``(pixel_x, pixel_y, 1)`` and origin
  ``((cols-1)/2 px - offset_x, -(rows-1)/2 py + offset_y, 0)``, so that ITK index
  ``(j, i, k)`` is exactly grainlab pixel ``(k, i, j)`` and the numpy view of the output is
  already ``(n_angles, rows, cols)`` in grainlab order (no flip or copy needed);
  ``ProjectionOffsetX = ProjectionOffsetY = 0``.
* volume: ``itk.image_view_from_array(volume[z, y, x])`` (ITK index order ``(x, y, z)``),
  spacing ``(h_x, h_y, h_z)``, origin = grainlab ``origin`` (both are the centre of voxel
  ``[0, 0, 0]``), identity direction.

Threads: the itk-rtk wheels use ITK's TBB threader.  ``threads`` sets
``MultiThreaderBase.SetGlobalDefaultNumberOfThreads`` before the filter is created, the filter's
``GetMultiThreader().SetMaximumNumberOfThreads`` and ``SetNumberOfWorkUnits`` (ITK splits the
projection stack along the angle axis).  The first ITK/RTK template use in a process loads the
wrapping (~15-20 s); warm up before timing.  The volume is passed to ITK as a view (no copy)
when it is already C-contiguous float32, so in-place changes to it are seen by the next run().

Caveat: RTK's Joseph projector clips rays to the box spanned by the *centres* of the first and
last voxels (not the voxel faces), so anything in the outermost half voxel of the volume is
under-weighted; keep phantoms away from the volume border when comparing.

Mapping grainlab -> skimage (2D parallel beam)
----------------------------------------------
``skimage.transform.radon(image, theta)`` rotates about pixel ``(shape[0]//2, shape[1]//2)``
(row, col) and returns a sinogram ``(N, n_angles)`` whose detector pixel ``k`` is at
``(k - N//2)`` pixels from the axis, with ``s = X cos(phi) - Y sin(phi)`` for a point at
column offset ``X`` and row offset ``Y`` (pixels) from the axis pixel.  grainlab's detector
coordinate is ``u = x cos(theta) + z sin(theta)`` (first row of ``R_theta`` on ``(x, z)``), and
the image is ``[z, x]`` (row = z, col = x), so:

* ``phi = -theta`` (degrees), no mirror of the image or the detector;
* output multiplied by the pixel size (skimage sums samples with unit step);
* restrictions (checked, ``ValueError`` otherwise): square pixels of size ``h`` equal to the
  detector ``pixel_size``; the rotation axis (physical 0) must fall on a pixel centre, i.e.
  ``-origin/h`` integer in both axes (the default centred origin therefore needs odd sizes;
  for even sizes use e.g. ``origin = -(n//2) h``); the detector must be matched to skimage's
  sampling, i.e. ``offset/h - (n_det-1)/2`` an integer.  The image is zero-padded as needed so
  that the axis lands on skimage's centre pixel; detector pixels outside skimage's output are
  zero (their rays miss the padded image).  No interpolation is done anywhere.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "rtk_gantry_angles",
    "rtk_geometry",
    "RTKConeProjector",
    "rtk_cone_forward",
    "set_itk_threads",
    "SkimageRadonProjector",
    "skimage_radon",
]


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _voxel_sizes(voxel_size, ndim: int) -> np.ndarray:
    h = np.atleast_1d(np.asarray(voxel_size, dtype=np.float64))
    if h.size == 1:
        h = np.repeat(h, ndim)
    if h.shape != (ndim,) or not np.all(np.isfinite(h)) or np.any(h <= 0):
        raise ValueError(f"voxel_size must be a positive scalar or {ndim} values in (x, ...) order, got {voxel_size!r}")
    return h


def _origin(origin, shape_phys: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Physical (x, y[, z]) centre of voxel 0; default centres the volume."""
    if origin is None:
        return -(shape_phys - 1) / 2.0 * h
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != h.shape:
        raise ValueError(f"origin must have {h.size} values in physical order, got {origin!r}")
    return o


def set_itk_threads(threads: int | None) -> None:
    """Set ITK's global default number of threads (affects filters created afterwards)."""
    import itk

    if threads is not None:
        itk.MultiThreaderBase.SetGlobalDefaultNumberOfThreads(int(threads))


# --------------------------------------------------------------------------------------------
# RTK cone beam
# --------------------------------------------------------------------------------------------
def rtk_gantry_angles(theta_deg) -> np.ndarray:
    """RTK GantryAngle (degrees, in [0, 360)) for grainlab stage angles theta: 180 - theta."""
    return np.mod(180.0 - np.asarray(theta_deg, dtype=np.float64), 360.0)


def rtk_geometry(geometry):
    """``rtk.ThreeDCircularProjectionGeometry`` equivalent to a grainlab ConeBeam3D.

    Detector offsets are *not* put in ProjectionOffsetX/Y but in the origin of the projection
    image (see :func:`_rtk_projection_image`); both are equivalent for RTK.
    """
    from itk import RTK as rtk

    g = rtk.ThreeDCircularProjectionGeometry.New()
    sid, sdd = float(geometry.source_origin), float(geometry.source_detector)
    for gantry in rtk_gantry_angles(geometry.angles):
        g.AddProjection(sid, sdd, float(gantry), 0.0, 0.0)
    return g


def _rtk_projection_image(geometry, dtype=np.float32):
    """Zero projection stack in RTK/ITK form whose numpy view is grainlab's (n, rows, cols)."""
    import itk

    rows, cols = geometry.detector_shape
    px, py = geometry.pixel_size
    ox, oy = geometry.offset
    arr = np.zeros((len(geometry.angles), rows, cols), dtype=dtype)
    img = itk.image_view_from_array(arr)
    img.SetSpacing([float(px), float(py), 1.0])
    img.SetOrigin([(cols - 1) / 2.0 * px - ox, -(rows - 1) / 2.0 * py + oy, 0.0])
    direction = np.diag([-1.0, 1.0, 1.0])
    img.SetDirection(itk.matrix_from_array(direction))
    return img, arr


class RTKConeProjector:
    """RTK CPU Joseph forward projection of one volume for one ConeBeam3D, set up once.

    ``run()`` executes only the projection (the pipeline is re-executed each call; inputs are
    not copied); ``result()`` converts the output to a numpy array ``(n_angles, rows, cols)``
    float32 in grainlab's conventions.  ``setup_seconds`` records the time spent in the
    constructor (numpy -> ITK conversion, geometry, filter creation).

    Parameters
    ----------
    volume : array [z, y, x] (converted to C-contiguous float32 once)
    voxel_size : scalar or (h_x, h_y, h_z)
    origin : physical (x, y, z) of the centre of voxel [0, 0, 0]; None centres the volume
    geometry : grainlab ConeBeam3D
    threads : ITK threads (None: ITK's default); sets the global default, the filter's
        multithreader maximum and (unless ``work_units`` is given) the number of work units.
    work_units : number of pieces the projection stack is split into (ITK splits along the
        angle axis); default ``threads``.

    Note: the first use of an ITK/RTK template in a process loads the ITK Python wrapping,
    which takes ~20 s and lands in ``setup_seconds`` of the first instance; later instances
    take milliseconds.  Warm up before timing.
    """

    def __init__(self, volume, voxel_size, origin, geometry, threads=None, work_units=None):
        import time

        import itk
        from itk import RTK as rtk

        t0 = time.perf_counter()
        vol = np.ascontiguousarray(volume, dtype=np.float32)
        if vol.ndim != 3:
            raise ValueError(f"volume must be 3-D [z, y, x], got shape {vol.shape}")
        for name in ("source_origin", "source_detector", "pixel_size", "detector_shape", "angles", "offset"):
            if not hasattr(geometry, name):
                raise TypeError(f"geometry must be a grainlab ConeBeam3D (missing {name!r})")
        h = _voxel_sizes(voxel_size, 3)
        o = _origin(origin, np.array(vol.shape[::-1], dtype=np.float64), h)
        set_itk_threads(threads)

        self._vol_arr = vol  # keep the buffer alive: the ITK image is a view
        self._vol = itk.image_view_from_array(vol)
        self._vol.SetSpacing([float(v) for v in h])
        self._vol.SetOrigin([float(v) for v in o])
        self._vol.SetDirection(itk.matrix_from_array(np.eye(3)))

        self._proj, self._proj_arr = _rtk_projection_image(geometry)
        self.rtk_geometry = rtk_geometry(geometry)

        ImageType = itk.Image[itk.F, 3]
        f = rtk.JosephForwardProjectionImageFilter[ImageType, ImageType].New()
        f.SetInput(0, self._proj)
        f.SetInput(1, self._vol)
        f.SetGeometry(self.rtk_geometry)
        # Out of place: the zero input stack must stay zero between runs (RTK adds the
        # projection to its input); this costs one copy of the (small) projection stack.
        f.InPlaceOff()
        if threads is not None:
            f.GetMultiThreader().SetMaximumNumberOfThreads(int(threads))
        wu = work_units if work_units is not None else threads
        if wu is not None:
            f.SetNumberOfWorkUnits(int(wu))
            f.GetMultiThreader().SetNumberOfWorkUnits(int(wu))
        self.filter = f
        self.threads = threads
        self.shape = (len(geometry.angles),) + tuple(geometry.detector_shape)
        self.setup_seconds = time.perf_counter() - t0

    def run(self):
        """Execute the projection only (forces re-execution); returns the ITK output image."""
        self.filter.Modified()
        self.filter.Update()
        return self.filter.GetOutput()

    def result(self, copy: bool = True) -> np.ndarray:
        """Last output as numpy (n_angles, rows, cols) float32 in grainlab order."""
        import itk

        out = itk.array_view_from_image(self.filter.GetOutput())
        if out.shape != self.shape:
            raise RuntimeError(f"RTK output has shape {out.shape}, expected {self.shape}")
        return np.array(out, dtype=np.float32, copy=True) if copy else out

    def __call__(self) -> np.ndarray:
        self.run()
        return self.result()


def rtk_cone_forward(volume, voxel_size, origin=None, geometry=None, threads=None) -> np.ndarray:
    """RTK CPU Joseph cone-beam forward projection in grainlab conventions.

    Returns ``(n_angles, rows, cols)`` float32 line integrals (physical length units).
    See :class:`RTKConeProjector` for the parameters and a set-up-once/run-many interface.
    """
    if geometry is None:
        raise TypeError("rtk_cone_forward needs a ConeBeam3D geometry")
    return RTKConeProjector(volume, voxel_size, origin, geometry, threads=threads)()


# --------------------------------------------------------------------------------------------
# scikit-image 2D parallel beam
# --------------------------------------------------------------------------------------------
def _near_int(x: float, what: str, tol: float = 1e-6) -> int:
    k = int(round(x))
    if abs(x - k) > tol:
        raise ValueError(what)
    return k


class SkimageRadonProjector:
    """``skimage.transform.radon`` for a grainlab Parallel2D, set up once.

    ``run()`` only calls ``radon`` on the prepared (padded) image; ``result()`` maps its
    sinogram to grainlab's ``(n_angles, n_det)`` (transpose, detector window, times ``h``).

    Parameters
    ----------
    image_zx : array [z, x]
    voxel_size : pixel size ``h`` (square pixels only; must equal ``geometry.pixel_size``)
    geometry : grainlab Parallel2D
    origin : physical (x, z) of the centre of pixel [0, 0]; None centres the image
    circle : passed to radon.  False (default) handles any support; True is faster but
        assumes the image is zero outside the circle inscribed in the (axis-centred, square)
        padded image, and skimage warns otherwise.
    """

    def __init__(self, image_zx, voxel_size, geometry, origin=None, circle: bool = False):
        img = np.asarray(image_zx, dtype=np.float64)
        if img.ndim != 2:
            raise ValueError(f"image_zx must be 2-D [z, x], got shape {img.shape}")
        for name in ("pixel_size", "n_det", "angles", "offset"):
            if not hasattr(geometry, name):
                raise TypeError(f"geometry must be a grainlab Parallel2D (missing {name!r})")
        hh = _voxel_sizes(voxel_size, 2)
        if not np.isclose(hh[0], hh[1], rtol=1e-9, atol=0):
            raise ValueError("skimage radon needs square pixels")
        h = float(hh[0])
        if not np.isclose(geometry.pixel_size, h, rtol=1e-9, atol=0):
            raise ValueError(f"skimage radon samples the detector with the image pixel size: geometry.pixel_size "
                             f"({geometry.pixel_size}) must equal voxel_size ({h})")
        nz, nx = img.shape
        o = _origin(origin, np.array([nx, nz], dtype=np.float64), hh)  # (x, z)
        # axis pixel (row = z index, col = x index)
        ax_col = _near_int(-o[0] / h, "the rotation axis (x = 0) must fall on a pixel centre: -origin_x/h must be "
                                      "an integer (use an odd size with the centred origin, or origin_x = -(nx//2) h)")
        ax_row = _near_int(-o[1] / h, "the rotation axis (z = 0) must fall on a pixel centre: -origin_z/h must be "
                                      "an integer (use an odd size with the centred origin, or origin_z = -(nz//2) h)")

        # Pad so that the axis pixel is (shape[0]//2, shape[1]//2) (and square for circle=True).
        def pad_for(a, n, half=None):
            if half is None and a == n // 2 and 0 <= a < n:
                return (0, 0)
            if half is None:
                half = max(a, n - 1 - a)
            before = half - a
            after = 2 * half + 1 - n - before
            return (before, after)

        if circle:
            half = max(ax_row, nz - 1 - ax_row, ax_col, nx - 1 - ax_col)
            square_ok = nz == nx and ax_row == ax_col == nz // 2
            pads = ((0, 0), (0, 0)) if square_ok else (pad_for(ax_row, nz, half), pad_for(ax_col, nx, half))
        else:
            pads = (pad_for(ax_row, nz), pad_for(ax_col, nx))
        if min(p for pair in pads for p in pair) < 0:
            raise ValueError("rotation axis outside the padded image range (origin far outside the image?)")
        self.image = np.pad(img, pads) if any(p for pair in pads for p in pair) else np.ascontiguousarray(img)
        self.pads = pads
        if circle:
            n_out = min(self.image.shape)
        else:
            n_out = int(np.ceil(np.sqrt(2) * max(self.image.shape)))
        self.n_out = n_out
        # grainlab pixel j is at u_j = (j - (n_det-1)/2) h + offset = (k - n_out//2) h
        k0 = _near_int(geometry.offset / h - (geometry.n_det - 1) / 2.0 + n_out // 2,
                       "detector not matched to skimage's sampling: offset/h - (n_det-1)/2 must be an integer")
        self.k0 = k0
        self.n_det = int(geometry.n_det)
        self.h = h
        self.theta = -np.asarray(geometry.angles, dtype=np.float64)
        self.circle = bool(circle)
        self._sino = None

    def run(self) -> np.ndarray:
        """Call skimage radon only; returns its raw sinogram (N, n_angles)."""
        from skimage.transform import radon

        self._sino = radon(self.image, theta=self.theta, circle=self.circle, preserve_range=True)
        return self._sino

    def result(self) -> np.ndarray:
        """Last sinogram in grainlab order: (n_angles, n_det) float64, line integrals."""
        s = self._sino
        if s is None:
            raise RuntimeError("call run() first")
        if s.shape[0] != self.n_out:
            raise RuntimeError(f"skimage returned {s.shape[0]} detector pixels, expected {self.n_out}")
        out = np.zeros((s.shape[1], self.n_det), dtype=np.float64)
        lo, hi = max(self.k0, 0), min(self.k0 + self.n_det, s.shape[0])
        if hi > lo:
            out[:, lo - self.k0:hi - self.k0] = s[lo:hi].T
        out *= self.h
        return out

    def __call__(self) -> np.ndarray:
        self.run()
        return self.result()


def skimage_radon(image_zx, voxel_size, geometry, origin=None, circle: bool = False) -> np.ndarray:
    """``skimage.transform.radon`` in grainlab's Parallel2D conventions.

    Returns ``(n_angles, n_det)`` float64 line integrals.  Restrictions (matched detector,
    axis on a pixel centre) and the mapping are described in the module docstring and in
    :class:`SkimageRadonProjector`.
    """
    return SkimageRadonProjector(image_zx, voxel_size, geometry, origin=origin, circle=circle)()


# --------------------------------------------------------------------------------------------
# RTK SART (CPU)
# --------------------------------------------------------------------------------------------
class RTKSart:
    """RTK's CPU SART / OS-SART (``rtk.SARTConeBeamReconstructionFilter``, Joseph forward and
    back projectors) on grainlab data, set up once.

    Parameters: ``projections`` (n_angles, rows, cols) in grainlab order, a grainlab
    ``ConeBeam3D``, the grid (``shape`` [z, y, x], ``voxel_size``, ``origin`` = centre of voxel
    0 or None to centre it), ``iterations`` (passes), ``projections_per_subset`` (1 = SART per
    view; n_angles / S = OS-SART with S subsets), ``relaxation`` (lambda), ``positivity``.
    ``run()`` reconstructs; ``result()`` is the volume as numpy [z, y, x] float32.
    """

    def __init__(self, projections, geometry, shape, voxel_size, origin=None, iterations: int = 10,
                 projections_per_subset: int = 1, relaxation: float = 1.0, positivity: bool = True,
                 threads=None):
        import time

        import itk
        from itk import RTK as rtk

        t0 = time.perf_counter()
        set_itk_threads(threads)
        proj, arr = _rtk_projection_image(geometry)
        p = np.ascontiguousarray(projections, dtype=np.float32)
        if p.shape != arr.shape:
            raise ValueError(f"projections {p.shape} do not match the geometry {arr.shape}")
        arr[...] = p
        self._proj, self._proj_arr = proj, arr
        h = _voxel_sizes(voxel_size, 3)
        o = _origin(origin, np.array(tuple(shape)[::-1], dtype=np.float64), h)
        self._vol_arr = np.zeros(tuple(shape), dtype=np.float32)
        vol = itk.image_view_from_array(self._vol_arr)
        vol.SetSpacing([float(v) for v in h])
        vol.SetOrigin([float(v) for v in o])
        vol.SetDirection(itk.matrix_from_array(np.eye(3)))
        self._vol = vol
        self.rtk_geometry = rtk_geometry(geometry)
        ImageType = itk.Image[itk.F, 3]
        f = rtk.SARTConeBeamReconstructionFilter[ImageType, ImageType].New()
        f.SetInput(0, vol)
        f.SetInput(1, proj)
        f.SetGeometry(self.rtk_geometry)
        f.SetNumberOfIterations(int(iterations))
        f.SetNumberOfProjectionsPerSubset(int(projections_per_subset))
        f.SetLambda(float(relaxation))
        f.SetEnforcePositivity(bool(positivity))
        # the flipped-u projection image (grainlab's column order) reads as a displaced detector
        # to RTK's short-scan/offset weighting; the detector is centred, so no weighting is due
        f.SetDisableDisplacedDetectorFilter(True)
        # Joseph projectors (RTK's enum: 0 = Joseph for both)
        f.SetForwardProjectionFilter(0)
        f.SetBackProjectionFilter(0)
        self.filter = f
        self.setup_seconds = time.perf_counter() - t0

    def run(self):
        self.filter.Modified()
        self.filter.Update()
        return self.filter.GetOutput()

    def result(self) -> np.ndarray:
        import itk
        return np.array(itk.array_view_from_image(self.filter.GetOutput()), dtype=np.float32, copy=True)
