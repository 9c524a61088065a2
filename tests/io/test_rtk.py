"""grainlab.io.rtk: RTK's ThreeDCircularProjectionGeometry XML files, checked against RTK itself.

Truth comes from RTK: the committed fixture (tests/data/rtk, made by make_rtk_fixture.py with
itk-rtk) holds XML files written by RTK's own writer, RTK's vectors for every projection and RTK's
Joseph projections of a phantom; the live tests (skipped without itk-rtk) ask RTK's reader, its
geometry object and its projector directly.  Round trips are checked against the geometry that
was written.

Joseph yardstick: grainlab's and RTK's Joseph projectors are the same model where the fixture's
rays run (far from diagonals, phantom inside the volume, cubic voxels: see make_rtk_fixture.py), so
on a geometry that needs no mapping beyond plain gantry angles ("aligned") they agree to float32
round-off.  A geometry with every RTK parameter in use must agree as well as that, measured in the
same test: a mapping error of 1e-4 pixel already gives 2e-5 relative L2 there, 300 times the
allowance.
"""
from __future__ import annotations

import os
import re
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grainlab.io.rtk import RTKDetectorLayout, RTKGeometryError, read_rtk_geometry, write_rtk_geometry
from grainlab.tomo.geometry import ConeBeam3D, Parallel2D, Parallel3D, VectorGeometry
from grainlab.tomo.projector import project
from grainlab.tomo.volume import Volume

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "data", "rtk")
KINDS = ("cone_tilted", "cone_aligned", "parallel_tilted", "parallel_aligned")
EPS32 = float(np.finfo(np.float32).eps)
# Geometry agreement.  RTK writes 15 significant digits (relative 5e-15) and both sides evaluate
# a few rotations and sums in float64 (relative ~1e-15 each): vectors agree to ~1e-14 of the
# geometry's length scale (measured: 5e-15).  1e-9 leaves a wide margin and still catches any
# mapping error (a sign, an axis, a missing offset change vectors by O(1)).
GEOM_RTOL = 1e-9
# Joseph agreement: both projectors sum ~30-60 float32 samples per ray, so their difference is
# float32 round-off, ~eps32 relative (measured: 7e-8 L2, 1.4e-7 max on the aligned fixture).
# Allowed: 1.5x the aligned agreement plus 2 eps32 (L2) / 4 eps32 (max) for the round-off of
# the other geometry's different sums.
L2_ROUNDOFF, MAX_ROUNDOFF = 2 * EPS32, 4 * EPS32

# itk's SWIG wrappers warn (DeprecationWarning) as each of their modules loads, which the
# repository's filterwarnings=error would turn into errors inside the loader.
LIVE = pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning")


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fx():
    with np.load(os.path.join(DATA, "rtk_fixture.npz")) as d:
        return {k: d[k] for k in d.files}


def _detector(fx):
    return tuple(int(s) for s in fx["detector_shape"]), tuple(fx["pixel_size"]), tuple(fx["detector_origin"])


def _read_fixture(fx, kind, path=None):
    shape, pixel, origin = _detector(fx)
    return read_rtk_geometry(path or os.path.join(DATA, f"{kind}.xml"), shape, pixel, origin)


def _volume(fx) -> Volume:
    return Volume(fx["volume"], float(fx["voxel_size"]), fx["volume_origin"])


def _rtk_pixels(pcfs, shape, spacing, origin):
    """Pixel centres (n, rows, cols, 3) from RTK's ProjectionCoordinatesToFixedSystem matrices,
    pixel (row i, col j) being ITK index (j, i) of an image with this spacing and origin."""
    rows, cols = shape
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    uv1 = np.stack([origin[0] + jj * spacing[0], origin[1] + ii * spacing[1], 0 * jj, 1 + 0 * jj], -1)
    return np.einsum("aij,rcj->arci", pcfs, uv1.astype(float))[..., :3]


def _errors(a, ref):
    d = np.asarray(a, np.float64) - np.asarray(ref, np.float64)
    return np.linalg.norm(d) / np.linalg.norm(ref), np.max(np.abs(d)) / np.max(np.abs(ref))


def _unflip(vg: VectorGeometry) -> VectorGeometry:
    """The geometry with its rows reversed (what RTK describes when layout.flip_rows)."""
    return VectorGeometry(det_center=vg.det_center, det_u=vg.det_u, det_v=-vg.det_v, detector_shape=vg.detector_shape,
                          source=vg.source, ray_direction=vg.ray_direction)


def _assert_same(a: VectorGeometry, b: VectorGeometry, scale: float, rtol: float = GEOM_RTOL):
    """Same rays and pixels: for parallel beams the detector may slide along the rays."""
    assert a.detector_shape == b.detector_shape and a.is_cone == b.is_cone
    pitch = np.max(np.abs(a.det_u))
    np.testing.assert_allclose(b.det_u, a.det_u, rtol=0, atol=rtol * pitch)
    np.testing.assert_allclose(b.det_v, a.det_v, rtol=0, atol=rtol * pitch)
    if a.is_cone:
        np.testing.assert_allclose(b.source, a.source, rtol=0, atol=rtol * scale)
        np.testing.assert_allclose(b.det_center, a.det_center, rtol=0, atol=rtol * scale)
    else:
        d = a.ray_direction
        np.testing.assert_allclose(b.ray_direction, d, rtol=0, atol=rtol)
        perp = [c - np.einsum("ad,ad->a", c, d)[:, None] * d for c in (a.det_center, b.det_center)]
        np.testing.assert_allclose(perp[1], perp[0], rtol=0, atol=rtol * scale)


def _variant(tmp_path, kind, edit, name="variant.xml"):
    with open(os.path.join(DATA, f"{kind}.xml")) as f:
        text = f.read()
    new = edit(text)
    assert new != text, "the edit changed nothing"
    path = tmp_path / name
    path.write_text(new)
    return path


def _nth(pattern, text, k, repl):
    """Replace the k-th (0-based) match of pattern in text by repl(match)."""
    matches = list(re.finditer(pattern, text, flags=re.S))
    m = matches[k]
    return text[:m.start()] + repl(m) + text[m.end():]


def _random_vector_geometry(rng, n=7, flip=False, cone=True, shape=(9, 11)) -> VectorGeometry:
    """Tilted detectors in every orientation, off-centre sources, pixel pitches (0.3, 0.2)."""
    q = Rotation.random(n, random_state=rng).as_matrix()
    eu, ev, en = q[:, :, 0], q[:, :, 1], q[:, :, 2]
    center = rng.uniform(-5, 5, (n, 3))
    side = -1.0 if flip else 1.0  # det_u x det_v = en points towards the source unless flipped
    if cone:
        source = center + side * rng.uniform(40, 60, (n, 1)) * en + rng.uniform(-3, 3, (n, 1)) * eu
        return VectorGeometry(det_center=center, det_u=0.3 * eu, det_v=0.2 * ev, detector_shape=shape, source=source)
    return VectorGeometry(det_center=center, det_u=0.3 * eu, det_v=0.2 * ev, detector_shape=shape,
                          ray_direction=-side * en)


# ------------------------------------------------------------------------------------------------
# 1. the fixture written by RTK
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_read_gives_rtk_vectors(fx, kind):
    vg = _read_fixture(fx, kind)
    shape, pixel, origin = _detector(fx)
    pcfs = fx[f"{kind}/pcfs"]
    rtk_pix = _rtk_pixels(pcfs, shape, pixel, origin)
    scale = np.max(np.abs(rtk_pix))
    assert vg.n_angles == 6 and vg.detector_shape == shape
    np.testing.assert_allclose(vg.pixel_positions()[..., 0, :], rtk_pix, rtol=0, atol=GEOM_RTOL * scale)
    # pixel steps: RTK's detector axes times the projection images' spacing
    np.testing.assert_allclose(vg.det_u, pcfs[:, :3, 0] * pixel[0], rtol=0, atol=GEOM_RTOL * pixel[0])
    np.testing.assert_allclose(vg.det_v, pcfs[:, :3, 1] * pixel[1], rtol=0, atol=GEOM_RTOL * pixel[1])
    if kind.startswith("cone"):
        assert vg.is_cone
        np.testing.assert_allclose(vg.source, fx[f"{kind}/source"], rtol=0, atol=GEOM_RTOL * scale)
    else:
        # RTK's parallel rays run from the pixel along -(third row of its rotation matrix)
        assert not vg.is_cone
        np.testing.assert_allclose(vg.ray_direction, -fx[f"{kind}/rotation"][:, 2, :], rtol=0, atol=GEOM_RTOL)


def test_fixture_is_what_it_claims(fx):
    """The premises of the Joseph comparison (see make_rtk_fixture.py) hold for the stored data."""
    for kind in KINDS:
        assert fx[f"{kind}/max_ratio"] < 0.88  # grainlab blends sweeps only above 0.9
        assert fx[f"{kind}/projections"].shape == (6,) + _detector(fx)[0]
    vol = fx["volume"]
    assert not np.any(vol[:2]) and not np.any(vol[-2:]) and not np.any(vol[:, :2]) and not np.any(vol[:, :, -2:])
    tilted = _xml_values(os.path.join(DATA, "cone_tilted.xml"))
    for name in ("SourceToIsocenterDistance", "SourceToDetectorDistance", "SourceOffsetX", "SourceOffsetY",
                 "ProjectionOffsetX", "ProjectionOffsetY", "OutOfPlaneAngle", "InPlaneAngle"):
        assert len(set(tilted[name])) == 6, name  # distinct for every projection
    par = _xml_values(os.path.join(DATA, "parallel_tilted.xml"))
    assert "SourceToDetectorDistance" not in par  # RTK leaves SDD = 0 out: parallel by default


def _xml_values(path):
    import xml.etree.ElementTree as ET

    out = {}
    for e in ET.parse(path).getroot().iter():
        if e.tag not in ("Matrix", "Projection", "RTKThreeDCircularGeometry"):
            out.setdefault(e.tag, []).append(float(e.text))
    return out


@pytest.mark.parametrize("beam", ["cone", "parallel"])
def test_joseph_agrees_with_rtk_as_on_aligned_geometry(fx, beam):
    vol = _volume(fx)
    err = {}
    for kind in (f"{beam}_aligned", f"{beam}_tilted"):
        vg = _read_fixture(fx, kind)
        err[kind] = _errors(project(vol, vg, method="joseph"), fx[f"{kind}/projections"])
    (al2, amax), (tl2, tmax) = err[f"{beam}_aligned"], err[f"{beam}_tilted"]
    assert al2 < 1e-3  # the yardstick itself: a wrong volume or detector mapping gives O(1)
    assert tl2 <= 1.5 * al2 + L2_ROUNDOFF, err
    assert tmax <= 1.5 * amax + MAX_ROUNDOFF, err


# ------------------------------------------------------------------------------------------------
# reading: what RTK writes and reads, and what it refuses
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("edit", [
    pytest.param(lambda t: t.replace('version="3"', 'version="2"'), id="version-2"),
    pytest.param(lambda t: re.sub(r"\s*<Matrix>.*?</Matrix>", "", t, flags=re.S), id="no-matrices"),
    pytest.param(lambda t: re.sub(r"<(/?)(\w+)>", lambda m: m[0] if m[2] == "RTKThreeDCircularGeometry"
                                  else f"<{m[1]}{m[2].lower()}>", t), id="lower-case-tags"),
    pytest.param(lambda t: t.replace("GantryAngle>", "Angle>"), id="old-Angle-tag"),
    pytest.param(lambda t: t.replace('version="3">', 'version="3">\n  <RadiusCylindricalDetector>0'
                                     '</RadiusCylindricalDetector>\n  <CollimationUInf>4</CollimationUInf>'),
                 id="flat-radius-and-collimation"),
])
def test_equivalent_spellings_read_the_same(fx, tmp_path, edit):
    for kind in ("cone_tilted", "parallel_aligned"):
        ref = _read_fixture(fx, kind)
        got = _read_fixture(fx, kind, _variant(tmp_path, kind, edit, f"{kind}.xml"))
        for name in ("det_center", "det_u", "det_v", "source", "ray_direction"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))


def test_global_and_per_projection_values_are_the_same(fx, tmp_path):
    # cone_aligned stores SID and SDD once; put them into every projection instead
    def push_down(t):
        head, first, tail = t.partition("<Projection>")
        top = re.findall(r"<(Source\w+)>[^<]*</\1>", head)
        assert top == ["SourceToIsocenterDistance", "SourceToDetectorDistance"]
        elems = [m[0] for m in re.finditer(r"<(Source\w+)>[^<]*</\1>", head)]
        head = re.sub(r"\s*<(Source\w+)>[^<]*</\1>", "", head)
        return (head + first + tail).replace("<Projection>", "<Projection>\n    " + "\n    ".join(elems))

    ref = _read_fixture(fx, "cone_aligned")
    got = _read_fixture(fx, "cone_aligned", _variant(tmp_path, "cone_aligned", push_down))
    np.testing.assert_array_equal(got.source, ref.source)
    np.testing.assert_array_equal(got.det_center, ref.det_center)


def test_values_carry_over_to_later_projections_as_in_rtk(fx, tmp_path):
    # RTK's reader keeps a value until it is given again: projection 1 without its own SID gets
    # projection 0's.  (Checked against RTK's reader in test_live_rtk_reader_semantics.)
    def drop_sid_and_matrix(t):
        t = _nth(r"\s*<SourceToIsocenterDistance>[^<]*</SourceToIsocenterDistance>", t, 1, lambda m: "")
        return _nth(r"\s*<Matrix>.*?</Matrix>", t, 1, lambda m: "")

    def copy_sid(t):
        sid0 = re.findall(r"<SourceToIsocenterDistance>([^<]*)<", t)[0]
        t = _nth(r"<SourceToIsocenterDistance>[^<]*<", t, 1, lambda m: f"<SourceToIsocenterDistance>{sid0}<")
        return _nth(r"\s*<Matrix>.*?</Matrix>", t, 1, lambda m: "")

    a = _read_fixture(fx, "cone_tilted", _variant(tmp_path, "cone_tilted", drop_sid_and_matrix, "a.xml"))
    b = _read_fixture(fx, "cone_tilted", _variant(tmp_path, "cone_tilted", copy_sid, "b.xml"))
    np.testing.assert_array_equal(a.source, b.source)
    assert not np.allclose(a.source[1], _read_fixture(fx, "cone_tilted").source[1])


def test_default_detector_origin_is_centred(fx):
    shape, pixel, _ = _detector(fx)
    rows, cols = shape
    vg = read_rtk_geometry(os.path.join(DATA, "cone_tilted.xml"), shape, pixel)
    pcfs = fx["cone_tilted/pcfs"]
    centred = (-(cols - 1) / 2 * pixel[0], -(rows - 1) / 2 * pixel[1])
    rtk_pix = _rtk_pixels(pcfs, shape, pixel, centred)
    np.testing.assert_allclose(vg.pixel_positions()[..., 0, :], rtk_pix, rtol=0, atol=GEOM_RTOL * 300)
    # a scalar pixel size is both pitches
    sq = read_rtk_geometry(os.path.join(DATA, "cone_tilted.xml"), shape, 1.5)
    np.testing.assert_allclose(np.linalg.norm(sq.det_v, axis=1), 1.5, rtol=1e-14)


def _check_refused(path, match, projection=None):
    with pytest.raises(RTKGeometryError, match=match) as info:
        read_rtk_geometry(path, (4, 5), 1.0)
    msg = str(info.value)
    assert str(path) in msg
    if projection is not None:
        assert f"projection {projection}" in msg
    return msg


@pytest.mark.parametrize("kind,edit,match,projection", [
    ("cone_tilted", lambda t: t.replace("RTKThreeDCircularGeometry", "OtherGeometry"), "not RTK's", None),
    ("cone_tilted", lambda t: t[: len(t) // 2], "well-formed", None),
    ("cone_tilted", lambda t: t.replace('version="3"', 'version="4"'), "version", None),
    ("cone_tilted", lambda t: t.replace(' version="3"', ""), "version", None),
    ("cone_tilted", lambda t: re.sub(r"\s*<SourceToIsocenterDistance>[^<]*</SourceToIsocenterDistance>", "", t),
     "no SourceToIsocenterDistance", 0),
    ("cone_aligned", lambda t: re.sub(r"\s*<SourceToIsocenterDistance>[^<]*</SourceToIsocenterDistance>", "", t),
     "no SourceToIsocenterDistance", 0),
    ("cone_tilted", lambda t: re.sub(r"<Projection>.*</Projection>", "", t, flags=re.S), "no <Projection>", None),
    ("cone_tilted", lambda t: t.replace('version="3">', 'version="3">\n<RadiusCylindricalDetector>1536'
                                        '</RadiusCylindricalDetector>'), "cylindrical detectors are not supported",
     None),
    ("cone_tilted", lambda t: _nth(r"<OutOfPlaneAngle>[^<]*<", t, 3, lambda m: "<OutOfPlaneAngle>nan<"),
     "OutOfPlaneAngle.*not finite", 3),
    ("cone_tilted", lambda t: _nth(r"<SourceOffsetX>[^<]*<", t, 2, lambda m: "<SourceOffsetX>-inf<"),
     "SourceOffsetX.*not finite", 2),
    ("cone_tilted", lambda t: _nth(r"<SourceOffsetY>[^<]*<", t, 4, lambda m: "<SourceOffsetY>1.2.3<"),
     "SourceOffsetY.*not a number", 4),
    # a parameter changed without the matrix: by 1e-5 degree (entries ~2e4 change by ~3e-3: RTK
    # refuses this too), and a 1e-7 projection offset (RTK's absolute 1e-3 lets it pass)
    ("cone_tilted", lambda t: _nth(r"<GantryAngle>([^<]*)<", t, 2,
                                   lambda m: f"<GantryAngle>{float(m[1]) + 1e-5!r}<"), "Matrix> disagrees", 2),
    ("parallel_tilted", lambda t: _nth(r"<ProjectionOffsetY>([^<]*)<", t, 5,
                                       lambda m: f"<ProjectionOffsetY>{float(m[1]) + 1e-7!r}<"), "disagrees", 5),
    ("cone_tilted", lambda t: _nth(r"<Matrix>(.*?)</Matrix>", t, 1, lambda m: "<Matrix> 1 2 3 </Matrix>"),
     "12 numbers", 1),
    ("cone_tilted", lambda t: _nth(r"<SourceToDetectorDistance>[^<]*<", t, 3,
                                   lambda m: "<SourceToDetectorDistance>0<"), "parallel projection", 3),
    # a source on the detector (SDD = 1e-300 is not 0, so not a parallel beam); no matrix to disagree
    ("cone_tilted", lambda t: _nth(r"<Matrix>.*?</Matrix>", _nth(r"<SourceToDetectorDistance>[^<]*<", t, 4,
                                   lambda m: "<SourceToDetectorDistance>1e-300<"), 4, lambda m: ""),
     "source lies on the detector", 4),
])
def test_bad_files_are_refused_by_name(tmp_path, kind, edit, match, projection):
    _check_refused(_variant(tmp_path, kind, edit), match, projection)


def test_bad_arguments(tmp_path):
    path = os.path.join(DATA, "cone_tilted.xml")
    for shape in [(0, 3), (3,), (2.5, 3)]:
        with pytest.raises(ValueError, match="detector_shape"):
            read_rtk_geometry(path, shape, 1.0)
    for pixel in [0.0, np.nan, (1.0, 2.0, 3.0)]:
        with pytest.raises(ValueError, match="pixel_size"):
            read_rtk_geometry(path, (3, 4), pixel)
    with pytest.raises(ValueError, match="detector_origin"):
        read_rtk_geometry(path, (3, 4), 1.0, (0.0, np.inf))
    with pytest.raises(FileNotFoundError):
        read_rtk_geometry(tmp_path / "none.xml", (3, 4), 1.0)


# ------------------------------------------------------------------------------------------------
# 3. writing: round trips, the matrices' meaning, refusals
# ------------------------------------------------------------------------------------------------
def _round_trip(tmp_path, geometry, name="g.xml", **kw):
    path = tmp_path / name
    layout = write_rtk_geometry(path, geometry, **kw)
    assert isinstance(layout, RTKDetectorLayout)
    rows, cols = geometry.vectors().detector_shape
    assert layout.size == (cols, rows)
    back = read_rtk_geometry(path, (rows, cols), layout.spacing, layout.origin)
    return path, layout, (_unflip(back) if layout.flip_rows else back)


def test_round_trip_cone_beam(tmp_path):
    g = ConeBeam3D(1385.46, 1567.04, 0.127, (24, 20), np.linspace(0, 360, 13)[:-1] + 7.5, offset=(0.3, -0.2))
    path, layout, back = _round_trip(tmp_path, g)
    assert layout.flip_rows  # grainlab's det_u x det_v points away from the source
    assert layout.spacing == pytest.approx((0.127, 0.127), rel=1e-15)
    assert layout.origin == pytest.approx((-9.5 * 0.127, -11.5 * 0.127), rel=1e-15)
    _assert_same(g.vectors(), back, 1567.04)
    text = path.read_text()
    assert text.startswith('<?xml version="1.0"?>\n<!DOCTYPE RTKGEOMETRY>\n<RTKThreeDCircularGeometry version="3">')
    # the values shared by all projections are stored once, the gantry angle in each projection
    assert text.count("<SourceToIsocenterDistance>") == 1 and text.count("<GantryAngle>") == 12
    assert text.count("<Matrix>") == 12


def test_round_trip_parallel_beam(tmp_path):
    g = Parallel3D((0.65, 0.7), (10, 16), np.linspace(0, 180, 9), offset=(1.3, -0.4))
    path, layout, back = _round_trip(tmp_path, g)
    assert layout.flip_rows
    _assert_same(g.vectors(), back, 20.0)
    # RTK's rays run between r_z = -SID and +SID: the default covers far more than the detector sees
    sid = _xml_values(path)["SourceToIsocenterDistance"]
    assert len(sid) == 1 and sid[0] > 100 * np.hypot(16 * 0.65, 10 * 0.7)
    _, _, back = _round_trip(tmp_path, g, "g2.xml", parallel_sid=500.0)
    assert _xml_values(tmp_path / "g2.xml")["SourceToIsocenterDistance"] == [500.0]
    _assert_same(g.vectors(), back, 20.0)
    with pytest.raises(ValueError, match="parallel_sid"):
        write_rtk_geometry(tmp_path / "g3.xml", g, parallel_sid=-1.0)


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("cone", [True, False])
def test_round_trip_tilted_vector_geometry(tmp_path, rng, cone, flip):
    g = _random_vector_geometry(rng, flip=flip, cone=cone)
    path, layout, back = _round_trip(tmp_path, g, detector_origin=(-1.7, 0.45))
    assert layout.flip_rows == flip and layout.origin == (-1.7, 0.45)
    _assert_same(g, back, 60.0)


def test_nearly_orthogonal_detectors_are_written_as_the_nearest_orthogonal_one(tmp_path, rng):
    g = _random_vector_geometry(rng, n=5)
    dv = g.det_v.copy()
    dv[2] = np.cos(1e-8) * g.det_v[2] + np.sin(1e-8) * (0.2 / 0.3) * g.det_u[2]  # 1e-8 rad off at angle 2
    dv *= 1 + 1e-8 * np.arange(5)[:, None]                                      # pitches off by up to 4e-8
    g2 = VectorGeometry(det_center=g.det_center, det_u=g.det_u, det_v=dv, detector_shape=g.detector_shape,
                        source=g.source)
    _, _, back = _round_trip(tmp_path, g2)
    # each axis moves by at most half the 1e-8 rad, each pitch by the 4e-8 spread: pixels 5 rows
    # from the centre move by < 5 * 0.2 * 5e-8
    np.testing.assert_allclose(back.pixel_positions(), g2.pixel_positions(), rtol=0, atol=5 * 0.2 * 5e-8)
    _assert_same(g, back, 60.0, rtol=1e-7)


def test_written_matrices_project_points_where_the_geometry_does(tmp_path, rng):
    """The file's <Matrix> maps a point X to the detector coordinates of the ray through X; the
    pixel found there is the one grainlab's geometry puts the ray through (rows flipped)."""
    import xml.etree.ElementTree as ET

    for cone in (True, False):
        g = _random_vector_geometry(rng, cone=cone, flip=True, shape=(9, 11))
        path = tmp_path / f"m{cone}.xml"
        layout = write_rtk_geometry(path, g, detector_origin=(0.4, -2.0))
        mats = [np.array(e.text.split(), float).reshape(3, 4) for e in ET.parse(path).getroot().iter("Matrix")]
        assert len(mats) == g.n_angles
        x = rng.uniform(-3, 3, (20, 3))
        rows, cols = g.detector_shape
        for k, m in enumerate(mats):
            n = np.cross(g.det_u[k], g.det_v[k])
            if cone:
                s = g.source[k]
                t = np.dot(g.det_center[k] - s, n) / ((x - s) @ n)
                hit = s + t[:, None] * (x - s)
            else:
                d = g.ray_direction[k]
                hit = x + (np.dot(g.det_center[k], n) - x @ n)[:, None] / np.dot(d, n) * d
            rel = hit - g.det_center[k]
            col = rel @ g.det_u[k] / np.dot(g.det_u[k], g.det_u[k]) + (cols - 1) / 2
            row = rel @ g.det_v[k] / np.dot(g.det_v[k], g.det_v[k]) + (rows - 1) / 2
            h = np.c_[x, np.ones(len(x))] @ m.T
            u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
            j = (u - layout.origin[0]) / layout.spacing[0]
            i = (v - layout.origin[1]) / layout.spacing[1]
            np.testing.assert_allclose(j, col, rtol=0, atol=1e-9 * cols)
            np.testing.assert_allclose(rows - 1 - i, row, rtol=0, atol=1e-9 * rows)


def test_layout_flips_rows(rng):
    p = rng.normal(size=(3, 4, 5))
    flipped = RTKDetectorLayout(size=(5, 4), spacing=(1.0, 1.0), origin=(0.0, 0.0), flip_rows=True)
    same = RTKDetectorLayout(size=(5, 4), spacing=(1.0, 1.0), origin=(0.0, 0.0), flip_rows=False)
    np.testing.assert_array_equal(flipped.to_rtk(p), p[:, ::-1, :])
    assert flipped.to_rtk(p).flags.c_contiguous
    np.testing.assert_array_equal(flipped.from_rtk(flipped.to_rtk(p)), p)
    assert same.to_rtk(p) is p and same.from_rtk(p) is p
    with pytest.raises(ValueError, match="shape"):
        flipped.to_rtk(p[:, :, :4])


def test_never_overwrites_without_overwrite_true(tmp_path):
    g = ConeBeam3D(100.0, 200.0, 0.5, (6, 8), [0.0, 90.0])
    path = tmp_path / "g.xml"
    path.write_text("keep me")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        write_rtk_geometry(path, g)
    assert path.read_text() == "keep me"
    write_rtk_geometry(path, g, overwrite=True)
    assert path.read_text().startswith("<?xml")
    assert sorted(os.listdir(tmp_path)) == ["g.xml"]  # no temporary file left behind


def test_bad_geometries_are_refused_before_writing(tmp_path, rng):
    g = _random_vector_geometry(rng, n=5)
    path = tmp_path / "bad.xml"

    skew = g.det_v.copy()  # det_v turned by 0.01 rad towards det_u at angle 3, its length kept
    skew[3] = np.cos(0.01) * g.det_v[3] + np.sin(0.01) * (0.2 / 0.3) * g.det_u[3]
    bad = VectorGeometry(det_center=g.det_center, det_u=g.det_u, det_v=skew, detector_shape=g.detector_shape,
                         source=g.source)
    with pytest.raises(RTKGeometryError, match="not orthogonal at angle 3"):
        write_rtk_geometry(path, bad)

    wide = g.det_u.copy()
    wide[2] *= 1.001  # the column pitch changes at angle 2
    bad = VectorGeometry(det_center=g.det_center, det_u=wide, det_v=g.det_v, detector_shape=g.detector_shape,
                         source=g.source)
    with pytest.raises(RTKGeometryError, match="varies with the angle.*angle 2"):
        write_rtk_geometry(path, bad)

    src = g.source.copy()
    n4 = np.cross(g.det_u[4], g.det_v[4])
    src[4] = g.det_center[4] - 50 * n4 / np.linalg.norm(n4)  # this one source behind the detector
    bad = VectorGeometry(det_center=g.det_center, det_u=g.det_u, det_v=g.det_v, detector_shape=g.detector_shape,
                         source=src)
    with pytest.raises(RTKGeometryError, match="angle 0 and angle 4"):
        write_rtk_geometry(path, bad)

    par = _random_vector_geometry(rng, n=5, cone=False)
    d = par.ray_direction.copy()
    d[1] += 0.01 * par.det_u[1]  # oblique rays at angle 1
    bad = VectorGeometry(det_center=par.det_center, det_u=par.det_u, det_v=par.det_v,
                         detector_shape=par.detector_shape, ray_direction=d)
    with pytest.raises(RTKGeometryError, match="not perpendicular to the detector at angle 1"):
        write_rtk_geometry(path, bad)

    with pytest.raises(RTKGeometryError, match="3D"):
        write_rtk_geometry(path, Parallel2D(1.0, 8, [0.0, 30.0]))
    with pytest.raises(TypeError):
        write_rtk_geometry(path, "geometry")
    assert not path.exists() and os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------------------------
# 2. live: RTK's reader, writer, geometry object and projector (itk-rtk)
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def itk_rtk():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        itk = pytest.importorskip("itk", reason="itk-rtk is not installed (pip install itk-rtk): the live RTK "
                                                "tests need RTK's own reader, writer and projector",
                                  exc_type=ImportError)
        try:
            from itk import RTK as rtk
        except ImportError as e:  # itk without the RTK module
            pytest.skip(f"itk has no RTK module ({e}): pip install itk-rtk")
        # load every wrapping used below while the loader's warnings are silenced
        image = itk.Image[itk.F, 3]
        rtk.JosephForwardProjectionImageFilter[image, image].New()
        rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
        rtk.ThreeDCircularProjectionGeometryXMLFileWriter.New()
        geo = rtk.ThreeDCircularProjectionGeometry.New()
        geo.AddProjection(itk.Point[itk.D, 3]([0.0, 0.0, 1.0]), itk.Point[itk.D, 3]([0.0, 0.0, -1.0]),
                          itk.Vector[itk.D, 3]([1.0, 0.0, 0.0]), itk.Vector[itk.D, 3]([0.0, 1.0, 0.0]))
        itk.array_from_matrix(geo.GetMatrix(0))
        itk.image_from_array(np.zeros((2, 2, 2), np.float32))
    return itk, rtk


def _rtk_write(itk_rtk, geo, path):
    _, rtk = itk_rtk
    w = rtk.ThreeDCircularProjectionGeometryXMLFileWriter.New()
    w.SetFilename(str(path))
    w.SetObject(geo)
    w.WriteFile()


def _rtk_read(itk_rtk, path):
    _, rtk = itk_rtk
    r = rtk.ThreeDCircularProjectionGeometryXMLFileReader.New()
    r.SetFilename(str(path))
    r.GenerateOutputInformation()
    return r.GetOutputObject()


def _rtk_vectors(itk_rtk, geo):
    itk, _ = itk_rtk
    n = len(geo.GetGantryAngles())
    source = np.array([[geo.GetSourcePosition(k)[i] for i in range(3)] for k in range(n)])
    pcfs = np.array([itk.array_from_matrix(geo.GetProjectionCoordinatesToFixedSystemMatrix(k)) for k in range(n)])
    rot = np.array([itk.array_from_matrix(geo.GetRotationMatrix(k))[:3, :3] for k in range(n)])
    mats = np.array([itk.array_from_matrix(geo.GetMatrix(k)) for k in range(n)])
    return source, pcfs, rot, mats


def _rtk_project(itk_rtk, geo, vol: Volume, layout: RTKDetectorLayout, n):
    itk, rtk = itk_rtk
    image = itk.Image[itk.F, 3]
    cols, rows = layout.size
    proj = itk.image_from_array(np.zeros((n, rows, cols), np.float32))
    proj.SetSpacing([float(layout.spacing[0]), float(layout.spacing[1]), 1.0])
    proj.SetOrigin([float(layout.origin[0]), float(layout.origin[1]), 0.0])
    v = itk.image_from_array(np.ascontiguousarray(vol.data, dtype=np.float32))
    v.SetSpacing([float(h) for h in vol.voxel_size])
    v.SetOrigin([float(o) for o in vol.origin])
    f = rtk.JosephForwardProjectionImageFilter[image, image].New()
    f.SetInput(0, proj)
    f.SetInput(1, v)
    f.SetGeometry(geo)
    f.Update()
    return np.array(itk.array_from_image(f.GetOutput()), dtype=np.float32)


def _random_rtk_parameters(rng, n, parallel):
    """(sid, sdd, gantry, px, py, outofplane, inplane, sx, sy): any angles, large tilts."""
    out = []
    for _ in range(n):
        sid = rng.uniform(50, 1500)
        sdd = 0.0 if parallel else sid * rng.uniform(1.05, 3.0) * rng.choice([1.0, 1.0, -1.0])
        out.append((sid, sdd, rng.uniform(-400, 400), rng.uniform(-50, 50), rng.uniform(-50, 50),
                    rng.uniform(-80, 80), rng.uniform(-400, 400), rng.uniform(-20, 20), rng.uniform(-20, 20)))
    return out


@LIVE
@pytest.mark.parametrize("parallel", [False, True])
def test_live_rtk_written_files_read_as_rtk_sees_them(itk_rtk, tmp_path, rng, parallel):
    _, rtk = itk_rtk
    shape, spacing, origin = (13, 17), (0.37, 0.29), (-2.5, 1.75)
    for trial in range(4):
        geo = rtk.ThreeDCircularProjectionGeometry.New()
        for par in _random_rtk_parameters(rng, 9, parallel):
            geo.AddProjection(*[float(p) for p in par])
        path = tmp_path / f"rtk{trial}.xml"
        _rtk_write(itk_rtk, geo, path)
        vg = read_rtk_geometry(path, shape, spacing, origin)
        source, pcfs, rot, _ = _rtk_vectors(itk_rtk, geo)
        pix = _rtk_pixels(pcfs, shape, spacing, origin)
        scale = np.max(np.abs(pix))
        np.testing.assert_allclose(vg.pixel_positions()[..., 0, :], pix, rtol=0, atol=GEOM_RTOL * scale)
        np.testing.assert_allclose(vg.det_u, pcfs[:, :3, 0] * spacing[0], rtol=0, atol=GEOM_RTOL)
        np.testing.assert_allclose(vg.det_v, pcfs[:, :3, 1] * spacing[1], rtol=0, atol=GEOM_RTOL)
        if parallel:
            np.testing.assert_allclose(vg.ray_direction, -rot[:, 2, :], rtol=0, atol=GEOM_RTOL)
        else:
            np.testing.assert_allclose(vg.source, source, rtol=0, atol=GEOM_RTOL * scale)


@LIVE
def test_live_rtk_reader_semantics(itk_rtk, tmp_path, fx):
    """Values carried over between projections, <Angle>, version 2: our reader reads what RTK's does."""
    def edit(t):
        t = t.replace('version="3"', 'version="2"').replace("GantryAngle>", "Angle>")
        # projection 1 loses its SID and SDD: RTK keeps projection 0's; its matrix (RTK compares
        # every projection's) is rebuilt below from those values
        for name in ("SourceToIsocenterDistance", "SourceToDetectorDistance"):
            t = _nth(rf"\s*<{name}>[^<]*</{name}>", t, 1, lambda m: "")
        return t

    path = _variant(tmp_path, "cone_tilted", edit)
    text = path.read_text()
    p = _xml_values(path)
    itk, rtk = itk_rtk
    ref = rtk.ThreeDCircularProjectionGeometry.New()
    sid, sdd = p["SourceToIsocenterDistance"], p["SourceToDetectorDistance"]
    sid.insert(1, sid[0])
    sdd.insert(1, sdd[0])
    for k in range(6):
        ref.AddProjection(sid[k], sdd[k], p["Angle"][k], p["ProjectionOffsetX"][k], p["ProjectionOffsetY"][k],
                          p["OutOfPlaneAngle"][k], p["InPlaneAngle"][k], p["SourceOffsetX"][k], p["SourceOffsetY"][k])
    m1 = itk.array_from_matrix(ref.GetMatrix(1))
    text = _nth(r"<Matrix>.*?</Matrix>", text, 1,
                lambda m: "<Matrix>\n" + "\n".join(" ".join(repr(float(x)) for x in row) for row in m1) + "\n</Matrix>")
    path.write_text(text)
    geo = _rtk_read(itk_rtk, path)
    assert list(geo.GetSourceToIsocenterDistances())[:2] == [sid[0], sid[0]]
    shape, spacing, origin = _detector(fx)
    vg = read_rtk_geometry(path, shape, spacing, origin)
    source, pcfs, _, _ = _rtk_vectors(itk_rtk, geo)
    pix = _rtk_pixels(pcfs, shape, spacing, origin)
    np.testing.assert_allclose(vg.source, source, rtol=0, atol=GEOM_RTOL * 300)
    np.testing.assert_allclose(vg.pixel_positions()[..., 0, :], pix, rtol=0, atol=GEOM_RTOL * 300)


@LIVE
@pytest.mark.parametrize("case", ["cone_vector", "cone_vector_flip", "parallel_vector", "parallel_vector_flip",
                                  "cone_beam", "parallel_beam"])
def test_live_our_files_read_by_rtk(itk_rtk, tmp_path, rng, case):
    itk, rtk = itk_rtk
    if case == "cone_beam":
        g = ConeBeam3D(1385.46, 1567.04, 0.127, (24, 20), np.linspace(0, 360, 10)[:-1] + 3.0, offset=(0.3, -0.2))
    elif case == "parallel_beam":
        g = Parallel3D((0.65, 0.7), (10, 16), np.linspace(0, 180, 9), offset=(1.3, -0.4))
    else:
        g = _random_vector_geometry(rng, n=8, cone=case.startswith("cone"), flip=case.endswith("flip"))
    vg = g.vectors()
    path = tmp_path / "ours.xml"
    layout = write_rtk_geometry(path, g, detector_origin=(0.35, -1.1))
    geo = _rtk_read(itk_rtk, path)  # RTK's reader checks our matrices against its own (1e-3 absolute)
    source, pcfs, rot, mats = _rtk_vectors(itk_rtk, geo)

    # RTK builds the same matrices from the parameters in the file
    p = _xml_values(path)
    n = vg.n_angles
    val = {name: (v * n if len(v) == 1 else v) for name, v in p.items()}
    ref = rtk.ThreeDCircularProjectionGeometry.New()
    for k in range(n):
        get = lambda name: val.get(name, [0.0] * n)[k]  # noqa: E731
        ref.AddProjection(get("SourceToIsocenterDistance"), get("SourceToDetectorDistance"), get("GantryAngle"),
                          get("ProjectionOffsetX"), get("ProjectionOffsetY"), get("OutOfPlaneAngle"),
                          get("InPlaneAngle"), get("SourceOffsetX"), get("SourceOffsetY"))
    ref_mats = np.array([itk.array_from_matrix(ref.GetMatrix(k)) for k in range(n)])
    file_mats = np.array([np.array(e.split(), float).reshape(3, 4)
                          for e in re.findall(r"<Matrix>(.*?)</Matrix>", path.read_text(), flags=re.S)])
    for m in (mats, file_mats):
        np.testing.assert_allclose(m, ref_mats, rtol=0, atol=1e-12 * np.max(np.abs(ref_mats)))

    # RTK's own decomposition of the same detector (AddProjection(source, detector, row, column))
    # gives the same matrices: the row flip and the Euler angles agree with RTK's
    if vg.is_cone:
        target = _unflip(vg) if layout.flip_rows else vg
        rows, cols = vg.detector_shape
        eu = target.det_u / np.linalg.norm(target.det_u, axis=1)[:, None]
        ev = target.det_v / np.linalg.norm(target.det_v, axis=1)[:, None]
        corner = target.det_center - ((cols - 1) / 2 * layout.spacing[0] + layout.origin[0]) * eu \
            - ((rows - 1) / 2 * layout.spacing[1] + layout.origin[1]) * ev  # detector point (u, v) = (0, 0)
        alt = rtk.ThreeDCircularProjectionGeometry.New()
        for k in range(n):
            pt = lambda a: itk.Point[itk.D, 3]([float(x) for x in a])  # noqa: E731
            vec = lambda a: itk.Vector[itk.D, 3]([float(x) for x in a])  # noqa: E731
            assert alt.AddProjection(pt(target.source[k]), pt(corner[k]), vec(eu[k]), vec(ev[k]))
        alt_mats = np.array([itk.array_from_matrix(alt.GetMatrix(k)) for k in range(n)])
        np.testing.assert_allclose(alt_mats, ref_mats, rtol=0, atol=1e-9 * np.max(np.abs(ref_mats)))

    # and RTK's vectors are grainlab's geometry (rows as the layout says)
    rows, cols = vg.detector_shape
    pix = _rtk_pixels(pcfs, (rows, cols), layout.spacing, layout.origin)
    pix = np.stack([layout.from_rtk(pix[..., c]) for c in range(3)], -1)
    mine = vg.pixel_positions()[..., 0, :]
    scale = np.max(np.abs(mine))
    if vg.is_cone:
        np.testing.assert_allclose(source, vg.source, rtol=0, atol=GEOM_RTOL * scale)
        np.testing.assert_allclose(pix, mine, rtol=0, atol=GEOM_RTOL * scale)
    else:
        np.testing.assert_allclose(-rot[:, 2, :], vg.ray_direction, rtol=0, atol=GEOM_RTOL)
        # RTK puts the parallel detector at r_z = -SID: the pixels agree across the rays
        d = vg.ray_direction[:, None, None, :]
        diff = pix - mine
        across = diff - np.sum(diff * d, axis=-1, keepdims=True) * d
        assert np.max(np.abs(across)) < GEOM_RTOL * scale


def _small_phantom(n=16, h=0.1):
    i = (np.arange(n) - (n - 1) / 2) * h
    z, y, x = np.meshgrid(i, i, i, indexing="ij")
    vol = 1.0 * (((x - 0.05) / 0.5) ** 2 + ((y + 0.08) / 0.42) ** 2 + ((z - 0.03) / 0.36) ** 2 <= 1)
    vol += 1.5 * (((x + 0.2) ** 2 + (y - 0.15) ** 2 + (z + 0.1) ** 2) <= 0.15 ** 2)
    assert not np.any(vol[:3]) and not np.any(vol[-3:]) and not np.any(vol[:, :, :3]) and not np.any(vol[:, :, -3:])
    return Volume(vol.astype(np.float32), h, origin=(-(n - 1) / 2 * h + 0.02, -(n - 1) / 2 * h - 0.03,
                                                      -(n - 1) / 2 * h + 0.01))


@LIVE
@pytest.mark.parametrize("beam", ["cone", "parallel"])
def test_live_rtk_projects_our_file_as_grainlab_does(itk_rtk, tmp_path, beam):
    """grainlab geometry -> our file -> RTK's Joseph on layout.to_rtk-ordered images equals
    grainlab's Joseph, as well as the two agree on an aligned geometry RTK made itself."""
    _, rtk = itk_rtk
    vol = _small_phantom()
    # angles >= 20 degrees from the diagonals (the fan is 0.1 degree wide): both Joseph sweeps
    # follow the same major axis (see make_rtk_fixture.py)
    theta = np.array([0.0, 20.0, 70.0, 95.0, 160.0, 200.0, 250.0, 290.0, 340.0])
    if beam == "cone":
        g = ConeBeam3D(1385.46, 1567.04, 0.127, (24, 20), theta, offset=(0.3, -0.2))
        sid, sdd = 1385.46, 1567.04
    else:
        g = Parallel3D((0.11, 0.12), (24, 20), theta, offset=(0.03, -0.05))
        sid, sdd = 300.0, 0.0
    layout = write_rtk_geometry(tmp_path / "ours.xml", g)
    geo = _rtk_read(itk_rtk, tmp_path / "ours.xml")
    rtk_ours = layout.from_rtk(_rtk_project(itk_rtk, geo, vol, layout, len(theta)))
    err = _errors(project(vol, g, method="joseph"), rtk_ours)

    # the yardstick: RTK's aligned geometry (plain gantry angles, centred detector), read by us
    aligned = rtk.ThreeDCircularProjectionGeometry.New()
    for t in theta:
        aligned.AddProjection(sid, sdd, float(np.mod(180.0 - t, 360.0)))
    _rtk_write(itk_rtk, aligned, tmp_path / "aligned.xml")
    rows, cols = g.detector_shape
    pixel = g.pixel_size
    centred = RTKDetectorLayout(size=(cols, rows), spacing=pixel,
                                origin=(-(cols - 1) / 2 * pixel[0], -(rows - 1) / 2 * pixel[1]), flip_rows=False)
    vg_al = read_rtk_geometry(tmp_path / "aligned.xml", (rows, cols), pixel)
    err_al = _errors(project(vol, vg_al, method="joseph"), _rtk_project(itk_rtk, aligned, vol, centred, len(theta)))
    assert err_al[0] < 1e-3
    assert err[0] <= 1.5 * err_al[0] + L2_ROUNDOFF, (err, err_al)
    assert err[1] <= 1.5 * err_al[1] + MAX_ROUNDOFF, (err, err_al)
