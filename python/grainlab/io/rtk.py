"""RTK's ``ThreeDCircularProjectionGeometry`` XML files, read into and written from grainlab.

RTK (the Reconstruction Toolkit, RTKConsortium/RTK, ``documentation/docs/Geometry.md``)
describes each projection with nine parameters.  This module maps them to and from
grainlab's :class:`~grainlab.tomo.geometry.VectorGeometry`; the tests check both directions
against RTK itself (its XML reader and writer, its vectors and its Joseph projector).

Frames
------
RTK's *fixed* frame ``(x, y, z)`` is grainlab's *sample* frame: an RTK volume image with
identity direction and origin ``o`` has voxel ``[k, j, i]`` at ``o + (i hx, j hy, k hz)``,
exactly grainlab's ``Volume(data, (hx, hy, hz), origin=o)``.  No axis is swapped or mirrored.

Per projection, with ``SID`` (SourceToIsocenterDistance), ``SDD`` (SourceToDetectorDistance),
the angles ``theta`` (GantryAngle), ``phi`` (OutOfPlaneAngle), ``psi`` (InPlaneAngle), in
degrees, the source offsets ``(sx, sy)`` and the projection offsets ``(px, py)``:

* ``M_R = Rz(-psi) Rx(-phi) Ry(-theta)`` with ``Ry(a) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``,
  ``Rx(a) = [[1, 0, 0], [0, c, -s], [0, s, c]]``, ``Rz(a) = [[c, -s, 0], [s, c, 0], [0, 0, 1]]``;
  the rotated frame is ``r = M_R X``.
* cone beam (``SDD != 0``): the source is at ``r = (sx, sy, SID)`` and the detector point of
  physical coordinates ``(u, v)`` at ``r = (px + u, py + v, SID - SDD)``;
* parallel beam (``SDD == 0``): the rays run along ``-r_z`` and the detector point ``(u, v)``
  is at ``r = (px + u, py + v, -SID)``.  RTK's rays are then segments from ``r_z = -SID`` to
  ``r_z = +SID`` (the source offsets play no part); grainlab's are whole lines, so the two agree
  for volumes within ``|r_z| < SID``.
* the projection matrix (stored for information in each ``<Projection>``, checked on reading)
  is ``M_P = T2(sx - px, sy - py) K T3(-sx, -sy, 0) M_R`` with
  ``K = [[-SDD, 0, 0, 0], [0, -SDD, 0, 0], [0, 0, 1, -SID]]`` (cone beam) or
  ``M_P = [[1, 0, 0, -px], [0, 1, 0, -py], [0, 0, 0, 1]] M_R`` (parallel beam).

Detector pixels
---------------
RTK keeps the pixel grid in the projection images, not in the XML file.  A projection stack is
an ITK image of size ``(cols, rows, n)`` whose numpy view is ``(n, rows, cols)``; with the
identity direction that RTK's applications use, ITK index ``(j, i)`` of a projection, i.e.
pixel ``(row i, col j)``, has detector coordinates ``u = u0 + j su``, ``v = v0 + i sv`` where
``(u0, v0)`` is the image origin and ``(su, sv)`` its spacing.  :func:`read_rtk_geometry` takes
them as ``detector_shape = (rows, cols)``, ``pixel_size`` and ``detector_origin``; the default
origin is RTK's centred one, ``u0 = -(cols - 1)/2 su``, ``v0 = -(rows - 1)/2 sv``.  The result
has ``det_u = M_R^T (su, 0, 0)``, ``det_v = M_R^T (0, sv, 0)`` and ``det_center`` at the centre
of the pixel grid.

Handedness: in RTK ``det_u x det_v`` points towards the source, in grainlab's ideal geometries
away from it.  A VectorGeometry accepts either, so reading needs no flip.  Writing a geometry
whose ``det_u x det_v`` points away from the source (every ``ConeBeam3D`` and ``Parallel3D``)
describes the detector with its rows reversed (``det_v -> -det_v``, same centre) and returns
``RTKDetectorLayout(flip_rows=True)``: ``layout.to_rtk(projections)`` is then the stack RTK
expects with that file, and ``layout.from_rtk`` brings RTK's stacks back.  A ``ConeBeam3D`` at
stage angle ``t`` is written as GantryAngle ``180 - t`` with InPlaneAngle 180 (the row flip and
the half turn together mirror the columns, as in ``benchmarks/peers.py``).

File format
-----------
:func:`read_rtk_geometry` reads what RTK's ``ThreeDCircularProjectionGeometryXMLFileReader``
reads, the same way: root ``<RTKThreeDCircularGeometry version="2" or "3">``; element names
compared without case; a value holds from where it is given (at the top level or inside a
``<Projection>``) until it is given again, in document order, and RTK's defaults (0) hold
before that for the optional values (offsets, angles, SourceToDetectorDistance; a missing
SourceToDetectorDistance therefore means a parallel beam, which is what RTK's writer does);
``<Angle>`` is the old name of ``<GantryAngle>``; ``Collimation*`` values (a beam mask used by
RTK's collimation filters, not by its projectors) are ignored.  Refused, with
:class:`RTKGeometryError`: malformed XML, another root element or version, no
``<Projection>``, no SourceToIsocenterDistance, a value that is not a finite number, a
``<Matrix>`` that is not 12 finite numbers or disagrees with the parameters beyond round-off (RTK
checks this too, with an absolute 1e-3; here ``1e-9 max|M_P|``, the same for a clinical
geometry in mm and independent of the unit), a cylindrical detector
(``RadiusCylindricalDetector != 0``), parallel and divergent projections in one file, and a
singular projection (the source on the detector).

:func:`write_rtk_geometry` writes RTK's format (version 3, as RTK's writer does): the values that
are the same for all projections once at the top level (the optional ones left out when they are
all 0), the GantryAngle and the other values in each ``<Projection>``, and the projection matrix.
Angles are in degrees in [0, 360).  Geometries RTK cannot describe are refused with
:class:`RTKGeometryError` naming the angle: detector rows not perpendicular to the columns, pixel
sizes that change with the angle, parallel rays oblique to the detector, a source whose side of
the detector changes with the angle (no one row order fits).  Values are rounded to 12 digits
after the leading digit of the geometry's length scale, and angles to 1e-10 degree (a 2e-12 rad
change), so that ideal geometries give clean files; the text is read back and compared with the
geometry before it replaces anything.
"""
from __future__ import annotations

import math
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from scipy.special import cosdg, sindg

from ..tomo.geometry import Geometry, VectorGeometry

__all__ = ["read_rtk_geometry", "write_rtk_geometry", "RTKDetectorLayout", "RTKGeometryError"]

_ROOT = "RTKThreeDCircularGeometry"
_VERSIONS = (2, 3)
_WRITE_VERSION = 3

# parameter key -> XML element name (RTK's writer order); lower-case names for reading
_NAMES = {
    "sid": "SourceToIsocenterDistance",
    "sdd": "SourceToDetectorDistance",
    "sx": "SourceOffsetX",
    "sy": "SourceOffsetY",
    "px": "ProjectionOffsetX",
    "py": "ProjectionOffsetY",
    "inplane": "InPlaneAngle",
    "outofplane": "OutOfPlaneAngle",
    "gantry": "GantryAngle",
}
_KEYS = ("sid", "sdd", "gantry", "outofplane", "inplane", "sx", "sy", "px", "py")
_READ_TAGS = {name.lower(): key for key, name in _NAMES.items()}
_READ_TAGS["angle"] = "gantry"  # RTK's reader: the old name of GantryAngle

#: matrices in a file may differ from the ones computed from its parameters by this much,
#: relative to the largest entry: RTK writes 15 significant digits (5e-15 relative), so
#: round-off stays 5 orders of magnitude below; RTK's own check (1e-3 absolute) is the same
#: for entries ~1e6 (SID ~ SDD ~ 1000 mm).
_MATRIX_RTOL = 1e-9
#: writing: pixel sizes must agree across angles, and det_u . det_v vanish, to this relative
#: tolerance (RTK's AddProjection(source, detector, row, column) accepts 1e-6 non-orthogonality);
#: the frame written is the nearest orthonormal one, which moves a pixel k pixels from the centre
#: by at most ~1e-6 k pixels.
_WRITE_RTOL = 1e-6
#: the file written must give back the geometry to this, relative to its length scale
_CHECK_RTOL = 1e-9
_ANGLE_DECIMALS = 10
_LENGTH_DIGITS = 12


class RTKGeometryError(ValueError):
    """An RTK geometry file (or a geometry to write as one) that grainlab cannot take."""


# ------------------------------------------------------------------------------------------------
# detector layout
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RTKDetectorLayout:
    """The projection images that go with an RTK geometry file.

    ``size = (cols, rows)``, ``spacing = (su, sv)`` and ``origin = (u0, v0)`` are the ITK
    size, spacing and origin of each projection (identity direction); ``flip_rows`` says that
    RTK's row ``i`` is grainlab's row ``rows - 1 - i``.
    """

    size: tuple
    spacing: tuple
    origin: tuple
    flip_rows: bool

    def _check(self, projections) -> np.ndarray:
        p = np.asarray(projections)
        cols, rows = self.size
        if p.ndim != 3 or p.shape[1:] != (rows, cols):
            raise ValueError(f"projections must have shape (n, {rows}, {cols}) (n, rows, cols), got {p.shape}")
        return p

    def to_rtk(self, projections) -> np.ndarray:
        """grainlab's (n, rows, cols) stack in RTK's row order (a C-contiguous copy when rows
        are flipped, else the array as is)."""
        p = self._check(projections)
        return np.ascontiguousarray(p[:, ::-1, :]) if self.flip_rows else p

    def from_rtk(self, projections) -> np.ndarray:
        """RTK's (n, rows, cols) stack (e.g. ``itk.array_from_image``) in grainlab's row order."""
        return self.to_rtk(projections)


# ------------------------------------------------------------------------------------------------
# RTK's matrices
# ------------------------------------------------------------------------------------------------
def _rotation(gantry, outofplane, inplane) -> np.ndarray:
    """M_R = Rz(-inplane) Rx(-outofplane) Ry(-gantry), angles in degrees, shape (n, 3, 3)."""
    g, o, i = (np.asarray(a, dtype=np.float64) for a in (gantry, outofplane, inplane))
    ca, sa = cosdg(-g), sindg(-g)
    cb, sb = cosdg(-o), sindg(-o)
    cc, sc = cosdg(-i), sindg(-i)
    m = np.empty(g.shape + (3, 3))
    m[..., 0, 0] = cc * ca - sc * sb * sa
    m[..., 0, 1] = -sc * cb
    m[..., 0, 2] = cc * sa + sc * sb * ca
    m[..., 1, 0] = sc * ca + cc * sb * sa
    m[..., 1, 1] = cc * cb
    m[..., 1, 2] = sc * sa - cc * sb * ca
    m[..., 2, 0] = -cb * sa
    m[..., 2, 1] = sb
    m[..., 2, 2] = cb * ca
    return m + 0.0


def _zxy_angles(m: np.ndarray):
    """(gantry, outofplane, inplane) in degrees with M_R(...) = m, for rotations m (n, 3, 3).

    With ``m = Rz(c) Rx(b) Ry(a)``: row 2 is ``(-cos b sin a, sin b, cos b cos a)``, and
    ``m00 - m12 = (1 + sin b) cos(a + c)``, ``m02 + m10 = (1 + sin b) sin(a + c)``,
    ``m00 + m12 = (1 - sin b) cos(a - c)``, ``m02 - m10 = (1 - sin b) sin(a - c)``.  ``a`` from
    row 2 and ``c`` from whichever of ``a + c``, ``a - c`` is well conditioned reproduce ``m`` to
    round-off even near the gimbal lock (``b`` near +-90 degrees), where only that sum or
    difference matters.
    """
    b = np.arctan2(m[:, 2, 1], np.hypot(m[:, 2, 0], m[:, 2, 2]))
    a = np.arctan2(-m[:, 2, 0], m[:, 2, 2])
    plus = np.arctan2(m[:, 0, 2] + m[:, 1, 0], m[:, 0, 0] - m[:, 1, 2])
    minus = np.arctan2(m[:, 0, 2] - m[:, 1, 0], m[:, 0, 0] + m[:, 1, 2])
    c = np.where(m[:, 2, 1] >= 0, plus - a, a - minus)
    return -np.degrees(a), -np.degrees(b), -np.degrees(c)


def _projection_matrices(p: dict) -> np.ndarray:
    """RTK's 3x4 projection matrices (n, 3, 4) from the parameter arrays of ``p``."""
    rot = _rotation(p["gantry"], p["outofplane"], p["inplane"])
    n = rot.shape[0]
    r4 = np.zeros((n, 4, 4))
    r4[:, :3, :3] = rot
    r4[:, 3, 3] = 1.0
    out = np.empty((n, 3, 4))
    for k in range(n):
        sid, sdd = p["sid"][k], p["sdd"][k]
        sx, sy, px, py = p["sx"][k], p["sy"][k], p["px"][k], p["py"][k]
        t2 = np.array([[1.0, 0.0, sx - px], [0.0, 1.0, sy - py], [0.0, 0.0, 1.0]])
        if sdd == 0.0:
            mag = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
        else:
            mag = np.array([[-sdd, 0, 0, 0], [0, -sdd, 0, 0], [0, 0, 1.0, -sid]])
        t3 = np.eye(4)
        t3[0, 3], t3[1, 3] = -sx, -sy
        out[k] = t2 @ mag @ t3 @ r4[k]
    return out


def _build(p: dict, detector_shape, su: float, sv: float, u0: float, v0: float) -> VectorGeometry:
    """VectorGeometry of the parameter arrays ``p`` (all projections of one kind)."""
    rows, cols = detector_shape
    rot = _rotation(p["gantry"], p["outofplane"], p["inplane"])
    rt = np.swapaxes(rot, 1, 2)
    uc = u0 + 0.5 * (cols - 1) * su
    vc = v0 + 0.5 * (rows - 1) * sv
    det_u = su * rot[:, 0, :]
    det_v = sv * rot[:, 1, :]
    parallel = bool(p["sdd"][0] == 0.0)
    z_det = -p["sid"] if parallel else p["sid"] - p["sdd"]
    det_r = np.stack([p["px"] + uc, p["py"] + vc, z_det], axis=1)
    det_center = np.einsum("aij,aj->ai", rt, det_r)
    if parallel:
        return VectorGeometry(det_center=det_center, det_u=det_u, det_v=det_v,
                              detector_shape=(rows, cols), ray_direction=-rot[:, 2, :])
    src_r = np.stack([p["sx"], p["sy"], p["sid"]], axis=1)
    return VectorGeometry(det_center=det_center, det_u=det_u, det_v=det_v, detector_shape=(rows, cols),
                          source=np.einsum("aij,aj->ai", rt, src_r))


# ------------------------------------------------------------------------------------------------
# reading
# ------------------------------------------------------------------------------------------------
def _where(path, k) -> str:
    return f"{path}" if k is None else f"{path}, projection {k}"


def _number(elem, path, k) -> float:
    text = (elem.text or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise RTKGeometryError(f"{_where(path, k)}: <{elem.tag}> is not a number: {text!r}") from None
    if not math.isfinite(value):
        raise RTKGeometryError(f"{_where(path, k)}: <{elem.tag}> is not finite: {text!r}")
    return value


def _matrix(elem, path, k) -> np.ndarray:
    words = (elem.text or "").split()
    try:
        values = [float(w) for w in words]
    except ValueError:
        raise RTKGeometryError(f"{_where(path, k)}: <Matrix> holds something that is not a number") from None
    if len(values) != 12:
        raise RTKGeometryError(f"{_where(path, k)}: <Matrix> must hold 12 numbers (3 x 4), got {len(values)}")
    m = np.array(values).reshape(3, 4)
    if not np.all(np.isfinite(m)):
        raise RTKGeometryError(f"{_where(path, k)}: <Matrix> holds a value that is not finite")
    return m


def _radius(elem, path, k) -> None:
    if _number(elem, path, k) != 0.0:
        raise RTKGeometryError(f"{_where(path, k)}: RadiusCylindricalDetector = {elem.text.strip()}: "
                               "cylindrical detectors are not supported (only flat panels)")


def _parse(path):
    """Per-projection parameter arrays and the file's matrices (None where absent)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise RTKGeometryError(f"{path}: not a well-formed XML file ({e})") from e
    return _parse_root(root, path)


def _parse_root(root, path):
    if root.tag != _ROOT:
        raise RTKGeometryError(f"{path}: root element <{root.tag}> is not RTK's <{_ROOT}>: "
                               "not an RTK ThreeDCircularProjectionGeometry file")
    version = root.get("version")
    lead = re.match(r"\s*[+-]?\d+", version or "")  # RTK reads it with std::stoi
    v = int(lead[0]) if lead else None
    if v not in _VERSIONS:
        raise RTKGeometryError(f"{path}: <{_ROOT}> version {version!r} is not one RTK reads "
                               f"({' or '.join(str(x) for x in _VERSIONS)})")
    # RTK's defaults: everything 0.  SID has none here: with SID = 0 RTK's source sits at the
    # isocentre (cone beam) or its parallel rays have zero length.
    state = {key: 0.0 for key in _KEYS}
    state["sid"] = None
    rows, matrices = [], []
    for child in root:
        tag = child.tag.lower() if isinstance(child.tag, str) else ""
        if tag == "projection":
            k = len(rows)
            matrix = None
            for e in child:
                t = e.tag.lower() if isinstance(e.tag, str) else ""
                if t == "matrix":
                    matrix = _matrix(e, path, k)
                elif t in _READ_TAGS:
                    state[_READ_TAGS[t]] = _number(e, path, k)
                elif t == "radiuscylindricaldetector":
                    _radius(e, path, k)
            if state["sid"] is None:
                raise RTKGeometryError(f"{_where(path, k)}: no SourceToIsocenterDistance given")
            rows.append(dict(state))
            matrices.append(matrix)
        elif tag in _READ_TAGS:
            state[_READ_TAGS[tag]] = _number(child, path, None)
        elif tag == "radiuscylindricaldetector":
            _radius(child, path, None)
    if not rows:
        raise RTKGeometryError(f"{path}: no <Projection> in the file")
    p = {key: np.array([r[key] for r in rows], dtype=np.float64) for key in _KEYS}
    return p, matrices


def _check_kinds(p, path) -> None:
    parallel = p["sdd"] == 0.0
    if np.any(parallel != parallel[0]):
        k = int(np.flatnonzero(parallel != parallel[0])[0])
        kinds = ("divergent", "parallel")
        raise RTKGeometryError(f"{_where(path, k)}: a {kinds[int(parallel[k])]} projection in a file whose first "
                               f"projection is {kinds[int(parallel[0])]} (RTK refuses this too)")


def _check_matrices(p, matrices, path) -> None:
    with np.errstate(over="ignore", invalid="ignore"):
        computed = _projection_matrices(p)
    bad = ~np.all(np.isfinite(computed), axis=(1, 2))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise RTKGeometryError(f"{_where(path, k)}: the parameters overflow (their projection matrix is not finite)")
    for k, m in enumerate(matrices):
        if m is None:
            continue
        scale = np.max(np.abs(computed[k]))
        err = np.max(np.abs(m - computed[k]))
        if not err <= _MATRIX_RTOL * scale:
            raise RTKGeometryError(f"{_where(path, k)}: <Matrix> disagrees with the parameters (largest "
                                   f"difference {err:.3g}, matrix scale {scale:.3g}); a file edited by hand "
                                   "must change both")


def _detector_args(detector_shape, pixel_size, detector_origin):
    try:
        shape = tuple(int(s) for s in detector_shape)
        ok = len(shape) == 2 and all(s >= 1 and s == d for s, d in zip(shape, detector_shape))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"detector_shape must be (rows, cols) of positive integers, got {detector_shape!r}")
    ps = np.atleast_1d(np.asarray(pixel_size, dtype=np.float64))
    if ps.size == 1:
        ps = np.repeat(ps, 2)
    if ps.shape != (2,) or not np.all(np.isfinite(ps)) or np.any(ps == 0):
        raise ValueError(f"pixel_size must be a non-zero finite scalar or (su, sv), got {pixel_size!r}")
    su, sv = (float(x) for x in ps)
    rows, cols = shape
    if detector_origin is None:
        u0, v0 = -0.5 * (cols - 1) * su, -0.5 * (rows - 1) * sv
    else:
        o = np.asarray(detector_origin, dtype=np.float64).reshape(-1)
        if o.shape != (2,) or not np.all(np.isfinite(o)):
            raise ValueError(f"detector_origin must be (u0, v0), finite, got {detector_origin!r}")
        u0, v0 = float(o[0]), float(o[1])
    return shape, su, sv, u0, v0


def read_rtk_geometry(path, detector_shape, pixel_size, detector_origin=None) -> VectorGeometry:
    """grainlab geometry of an RTK ``ThreeDCircularProjectionGeometry`` XML file.

    Parameters
    ----------
    path : the XML file (as written by RTK's ``ThreeDCircularProjectionGeometryXMLFileWriter``,
        ``rtksimulatedgeometry`` and the other ``rtk*geometry`` applications, or
        :func:`write_rtk_geometry`).
    detector_shape : ``(rows, cols)`` of the projection images (RTK's ITK size is
        ``(cols, rows)``).
    pixel_size : ``su`` or ``(su, sv)``, the projection images' spacing (times the diagonal of
        their direction matrix, if it is not the identity).
    detector_origin : ``(u0, v0)``, the detector coordinates of pixel (row 0, col 0), i.e. the
        images' ITK origin; default centred, ``(-(cols-1)/2 su, -(rows-1)/2 sv)``.

    Returns
    -------
    VectorGeometry whose pixel ``(i, j)`` is the image's ITK index ``(j, i)``, in RTK's fixed
    frame (= grainlab's sample frame), so ``project(volume, geometry)`` is comparable with RTK's
    projection of the same volume image (identity direction, origin = ``volume.origin``).

    Raises
    ------
    RTKGeometryError for every problem with the file (see the module docstring), naming the
    file and, where it applies, the projection (0-based, in file order).
    """
    shape, su, sv, u0, v0 = _detector_args(detector_shape, pixel_size, detector_origin)
    p, matrices = _parse(path)
    parallel = p["sdd"] == 0.0
    _check_kinds(p, path)
    _check_matrices(p, matrices, path)
    if not parallel[0]:
        # the source lies at distance |SDD| from the detector plane (same test as VectorGeometry)
        near = np.abs(p["sdd"]) < 1e-12 * abs(su)
        if np.any(near):
            k = int(np.flatnonzero(near)[0])
            raise RTKGeometryError(f"{_where(path, k)}: singular geometry: the source lies on the detector "
                                   f"(SourceToDetectorDistance = {p['sdd'][k]!r})")
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            return _build(p, shape, su, sv, u0, v0)
        except ValueError as e:
            raise RTKGeometryError(f"{path}: {e}") from e


# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return repr(float(x) + 0.0)


def _round_length(x: np.ndarray, scale: float) -> np.ndarray:
    decimals = _LENGTH_DIGITS - int(math.floor(math.log10(scale)))
    return np.array([round(float(v), decimals) + 0.0 for v in x])


def _round_angle(x: np.ndarray) -> np.ndarray:
    out = np.array([round(float(v), _ANGLE_DECIMALS) % 360.0 + 0.0 for v in x])
    out[out >= 360.0] = 0.0
    return out


def _first_bad(bad: np.ndarray) -> int:
    return int(np.flatnonzero(bad)[0])


def _parameters(vg: VectorGeometry, u0: float, v0: float, parallel_sid):
    """RTK parameters (rounded), the flip and the detector pixel sizes of a 3D VectorGeometry."""
    rows, cols = vg.detector_shape
    lu = np.linalg.norm(vg.det_u, axis=1)
    lv = np.linalg.norm(vg.det_v, axis=1)
    for name, ln in (("column pitch |det_u|", lu), ("row pitch |det_v|", lv)):
        bad = np.abs(ln - ln[0]) > _WRITE_RTOL * ln[0]
        if np.any(bad):
            k = _first_bad(bad)
            raise RTKGeometryError(f"the {name} varies with the angle ({ln[0]!r} at angle 0, {ln[k]!r} at angle "
                                   f"{k}): RTK keeps one pixel size for all projections")
    su, sv = float(np.mean(lu)), float(np.mean(lv))
    a = vg.det_u / lu[:, None]
    b = vg.det_v / lv[:, None]
    cos = np.einsum("ad,ad->a", a, b)
    bad = np.abs(cos) > _WRITE_RTOL
    if np.any(bad):
        k = _first_bad(bad)
        raise RTKGeometryError(f"det_u and det_v are not orthogonal at angle {k} (cosine {cos[k]:.3g}): RTK's "
                               "detector rows and columns are perpendicular")
    # nearest orthonormal pair (symmetric: the bisector of a and b is kept)
    m = a + b
    m /= np.linalg.norm(m, axis=1)[:, None]
    w = a - b
    w /= np.linalg.norm(w, axis=1)[:, None]
    eu = (m + w) / np.sqrt(2.0)
    ev = (m - w) / np.sqrt(2.0)
    n = np.cross(eu, ev)
    if vg.is_cone:
        side = np.einsum("ad,ad->a", n, vg.source - vg.det_center)
    else:
        side = -np.einsum("ad,ad->a", n, vg.ray_direction)
    towards = side > 0
    if np.any(towards != towards[0]):
        k = _first_bad(towards != towards[0])
        raise RTKGeometryError(f"det_u x det_v points towards the source at some angles and away from it at "
                               f"others (angle 0 and angle {k}): no one row order fits RTK at all angles")
    if not vg.is_cone:
        sine = np.linalg.norm(np.cross(n, vg.ray_direction), axis=1)
        bad = sine > _WRITE_RTOL
        if np.any(bad):
            k = _first_bad(bad)
            raise RTKGeometryError(f"the rays are not perpendicular to the detector at angle {k} (sine of the angle "
                                   f"{sine[k]:.3g}): RTK's parallel rays are")
    # what RTK will describe, in the geometry's own row order
    ideal = VectorGeometry(det_center=vg.det_center, det_u=su * eu, det_v=sv * ev, detector_shape=vg.detector_shape,
                           source=vg.source, ray_direction=None if vg.is_cone else -np.sign(side)[:, None] * n)
    flip = not bool(towards[0])
    if flip:
        ev, n = -ev, -n
    rot = np.stack([eu, ev, n], axis=1)  # rows: the rotated frame's axes in the fixed frame = M_R
    gantry, outofplane, inplane = _zxy_angles(rot)
    if np.max(np.abs(_rotation(gantry, outofplane, inplane) - rot)) > 1e-12:  # pragma: no cover
        raise RTKGeometryError("internal error: the Euler angles do not reproduce the detector frame")
    uc = u0 + 0.5 * (cols - 1) * su
    vc = v0 + 0.5 * (rows - 1) * sv
    c_r = np.einsum("aij,aj->ai", rot, vg.det_center)
    nang = vg.n_angles
    extent = max(cols * abs(su), rows * abs(sv), abs(u0), abs(v0))
    if vg.is_cone:
        s_r = np.einsum("aij,aj->ai", rot, vg.source)
        sx, sy, sid = s_r[:, 0], s_r[:, 1], s_r[:, 2]
        sdd = sid - c_r[:, 2]
        scale = max(float(np.max(np.abs(vg.source))), float(np.max(np.abs(vg.det_center))), extent)
        sid_scale = scale
    else:
        sx = sy = np.zeros(nang)
        reach = float(np.max(np.linalg.norm(vg.det_center, axis=1)))
        if parallel_sid is None:
            parallel_sid = 100.0 * (math.hypot(cols * su, rows * sv) + reach)
        elif not (isinstance(parallel_sid, (int, float, np.floating, np.integer)) and math.isfinite(parallel_sid)
                  and parallel_sid > 0):
            raise ValueError(f"parallel_sid must be a positive finite length, got {parallel_sid!r}")
        sid = np.full(nang, float(parallel_sid))
        sdd = np.zeros(nang)
        scale = max(reach, extent)          # the detector's positions across the rays
        sid_scale = float(parallel_sid)     # where the rays end: no bearing on the pixels
    px, py = c_r[:, 0] - uc, c_r[:, 1] - vc
    p = {"sx": sx, "sy": sy, "px": px, "py": py, "sdd": sdd}
    p = {k: _round_length(v, scale) for k, v in p.items()}
    p["sid"] = _round_length(sid, sid_scale)
    if vg.is_cone and np.any(p["sdd"] == 0.0):
        k = _first_bad(p["sdd"] == 0.0)
        raise RTKGeometryError(f"the source lies on the detector plane at angle {k} (to round-off)")
    p.update(gantry=_round_angle(gantry), outofplane=_round_angle(outofplane), inplane=_round_angle(inplane))
    return p, flip, su, sv, scale, ideal


def _xml(p: dict, matrices: np.ndarray) -> str:
    ind = "  "
    lines = ['<?xml version="1.0"?>', "<!DOCTYPE RTKGEOMETRY>", f'<{_ROOT} version="{_WRITE_VERSION}">']
    optional = ("sx", "sy", "px", "py", "inplane", "outofplane")
    is_global = {}
    for key in ("sid", "sdd") + optional:
        v = p[key]
        is_global[key] = bool(np.all(v == v[0]))
        if is_global[key] and (key in ("sid", "sdd") or v[0] != 0.0):
            lines.append(f"{ind}<{_NAMES[key]}>{_fmt(v[0])}</{_NAMES[key]}>")
    for k in range(matrices.shape[0]):
        lines.append(f"{ind}<Projection>")
        lines.append(f"{ind * 2}<GantryAngle>{_fmt(p['gantry'][k])}</GantryAngle>")
        for key in ("sid", "sdd") + optional:
            if not is_global[key]:
                lines.append(f"{ind * 2}<{_NAMES[key]}>{_fmt(p[key][k])}</{_NAMES[key]}>")
        lines.append(f"{ind * 2}<Matrix>")
        for row in matrices[k]:
            lines.append(ind * 3 + " ".join(f"{_fmt(x):>24}" for x in row))
        lines.append(f"{ind * 2}</Matrix>")
        lines.append(f"{ind}</Projection>")
    lines.append(f"</{_ROOT}>")
    return "\n".join(lines) + "\n"


def _same_geometry(a: VectorGeometry, b: VectorGeometry, scale: float) -> str | None:
    """None if a and b describe the same rays and pixels to _CHECK_RTOL, else what differs."""
    tol = _CHECK_RTOL * scale
    pitch = max(float(np.max(np.abs(a.det_u))), float(np.max(np.abs(a.det_v))))
    checks = [("det_u", a.det_u, b.det_u, _CHECK_RTOL * pitch), ("det_v", a.det_v, b.det_v, _CHECK_RTOL * pitch)]
    if a.is_cone:
        checks += [("source", a.source, b.source, tol), ("det_center", a.det_center, b.det_center, tol)]
    else:
        d = a.ray_direction
        perp = lambda c: c - np.einsum("ad,ad->a", c, d)[:, None] * d  # noqa: E731
        checks += [("ray_direction", a.ray_direction, b.ray_direction, _CHECK_RTOL),
                   ("det_center (across the rays)", perp(a.det_center), perp(b.det_center), tol)]
    for name, x, y, t in checks:
        err = np.max(np.abs(x - y), axis=1)
        if np.any(err > t):
            k = _first_bad(err > t)
            return f"{name} at angle {k} differs by {err[k]:.3g}"
    return None


def write_rtk_geometry(path, geometry, detector_origin=None, overwrite=False, *,
                       parallel_sid=None) -> RTKDetectorLayout:
    """Write a 3D grainlab geometry as an RTK ``ThreeDCircularProjectionGeometry`` XML file.

    Parameters
    ----------
    path : the file to write; an existing file is replaced only with ``overwrite=True`` (the
        file is written to a temporary file in the same folder, synced and renamed over it).
    geometry : any 3D grainlab geometry (``ConeBeam3D``, ``Parallel3D``, ``VectorGeometry``).
        Its detector rows and columns must be perpendicular, its pixel sizes the same at all
        angles and (parallel beam) its rays normal to the detector, to 1e-6 relative, as RTK's
        model requires; the file describes the nearest such geometry (orthonormalised detector
        axes, mean pixel sizes), which moves no pixel by more than ~1e-6 of its distance from
        the detector centre.
    detector_origin : ``(u0, v0)``, the ITK origin to give the projection images; default
        centred.  The projection offsets are set so that the pixels land where the geometry
        has them.
    parallel_sid : parallel beam only: the SourceToIsocenterDistance, half the length of RTK's
        rays, which run from ``r_z = -SID`` to ``r_z = +SID`` across the isocentre; default 100
        times (the detector diagonal + the largest distance of a detector centre from the
        isocentre), enough for any volume the detector can see.

    Returns
    -------
    RTKDetectorLayout: the size, spacing and origin of RTK's projection images for this file and
    whether their rows run opposite to grainlab's (``layout.to_rtk`` / ``layout.from_rtk``).

    Raises
    ------
    FileExistsError without ``overwrite``; RTKGeometryError when the geometry has no RTK form
    (naming the angle).
    """
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry must be a grainlab.tomo geometry, got {type(geometry).__name__}")
    vg = geometry.vectors()
    if vg.ndim != 3:
        raise RTKGeometryError(f"RTK geometry files describe 3D geometries; got a {vg.ndim}D one")
    path = os.fspath(path)
    if os.path.exists(path) and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    rows, cols = vg.detector_shape
    lu = float(np.linalg.norm(vg.det_u[0]))
    lv = float(np.linalg.norm(vg.det_v[0]))
    _, _, _, u0, v0 = _detector_args((rows, cols), (lu, lv), detector_origin)
    p, flip, su, sv, scale, ideal = _parameters(vg, u0, v0, parallel_sid)
    if detector_origin is None:
        u0, v0 = -0.5 * (cols - 1) * su, -0.5 * (rows - 1) * sv
    matrices = _projection_matrices(p)
    text = _xml(p, matrices)

    # check: the text, read back as read_rtk_geometry reads it, gives the geometry (rows flipped back)
    back_p, back_m = _parse_root(ET.fromstring(text), path)
    _check_kinds(back_p, path)
    _check_matrices(back_p, back_m, path)
    back = _build(back_p, (rows, cols), su, sv, u0, v0)
    if flip:
        back = VectorGeometry(det_center=back.det_center, det_u=back.det_u, det_v=-back.det_v,
                              detector_shape=back.detector_shape, source=back.source,
                              ray_direction=back.ray_direction)
    why = _same_geometry(ideal, back, scale)
    if why is not None:  # pragma: no cover - a failure of the decomposition, not of the input
        raise RTKGeometryError(f"the RTK parameters do not reproduce the geometry: {why}")

    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # fails if path appeared meanwhile: never replaces a file
            except FileExistsError:
                raise FileExistsError(f"{path} exists; pass overwrite=True to replace it") from None
            except OSError:  # no hard links on this file system
                if os.path.exists(path):
                    raise FileExistsError(f"{path} exists; pass overwrite=True to replace it") from None
                os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return RTKDetectorLayout(size=(cols, rows), spacing=(su, sv), origin=(u0, v0), flip_rows=flip)
