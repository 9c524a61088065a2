"""Check the peer projectors of benchmarks/peers.py against analytic phantoms (not pytest).

    python benchmarks/check_peers.py            # checks (about a minute on 2 cores)
    python benchmarks/check_peers.py --timing   # also the benchmark timings

3D: an off-centre sphere (uniform density) in a non-cubic, non-centred volume with anisotropic
detector pixels, detector offsets, magnification 3, angles including non-symmetric ones, is
discretised by supersampling voxel occupancy and projected by RTK; the truth is the exact chord
of the sphere along the rays of ``geometry.rays()``.  2D: same with an off-centre rotated
ellipse and skimage radon.  Printed: max |error| relative to the maximum of the truth, the
same in the interior (truth > 30, 60, 90 % of the max: away from the discretised edge), and the
projection centroids (row/col, in pixels) of peer and truth -- a mirror, sign or offset error
would show up as a centroid error of many pixels; the "mirrored" number shows what a flipped
column axis would give.  Two truths are used: the chord at the pixel centre (what a ray-driven
projector nominally samples) and the chord averaged over the detector pixel (closer to what a
projector of a voxel-averaged volume gives, since voxel and pixel footprints are similar here).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
import warnings

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import peers  # noqa: E402


def _load_geometry():
    """grainlab.tomo.geometry, or the file itself if the package cannot be imported (yet)."""
    try:
        from grainlab.tomo import geometry
        return geometry
    except ImportError:
        path = os.path.join(HERE, "..", "python", "grainlab", "tomo", "geometry.py")
        spec = importlib.util.spec_from_file_location("_grainlab_geometry", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
        return mod


G = _load_geometry()


# --------------------------------------------------------------------------------------------
# analytic phantoms
# --------------------------------------------------------------------------------------------
def sphere_chords(origins, directions, t_max, centre, radius):
    """Length of origin + t d (t in [0, t_max]) inside the sphere |x - c| <= R."""
    oc = origins - np.asarray(centre)
    b = np.einsum("...d,...d->...", directions, oc)
    c = np.einsum("...d,...d->...", oc, oc) - radius ** 2
    disc = b * b - c
    sq = np.sqrt(np.clip(disc, 0, None))
    t1, t2 = -b - sq, -b + sq
    t1, t2 = np.clip(t1, 0, t_max), np.clip(t2, 0, t_max)
    return np.where(disc > 0, t2 - t1, 0.0)


def ellipse_chords(origins, directions, centre, semi_axes, angle_deg):
    """Length of the line origin + t d (all t) inside the ellipse (2D, points (x, z))."""
    a = np.deg2rad(angle_deg)
    q = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # to ellipse frame
    s = 1.0 / np.asarray(semi_axes, dtype=np.float64)
    q0 = np.einsum("ij,...j->...i", q, origins - np.asarray(centre)) * s
    q1 = np.einsum("ij,...j->...i", q, directions) * s
    A = np.einsum("...d,...d->...", q1, q1)
    B = 2 * np.einsum("...d,...d->...", q0, q1)
    C = np.einsum("...d,...d->...", q0, q0) - 1.0
    disc = B * B - 4 * A * C
    return np.where(disc > 0, np.sqrt(np.clip(disc, 0, None)) / A, 0.0)


def ellipse_inside(x, z, centre, semi_axes, angle_deg):
    a = np.deg2rad(angle_deg)
    dx, dz = x - centre[0], z - centre[1]
    xe = np.cos(a) * dx + np.sin(a) * dz
    ze = -np.sin(a) * dx + np.cos(a) * dz
    return (xe / semi_axes[0]) ** 2 + (ze / semi_axes[1]) ** 2 <= 1.0


def sphere_volume(shape_zyx, h, origin_xyz, centre, radius, ss=6):
    """Voxel occupancy fraction of the sphere, ss^3 sub-samples per voxel."""
    nz, ny, nx = shape_zyx
    h = np.broadcast_to(np.asarray(h, dtype=np.float64), (3,))
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    ax = [origin_xyz[d] + (np.arange(n)[:, None] + sub[None, :]).ravel() * h[d]
          for d, n in zip(range(3), (nx, ny, nz))]
    x, y = ax[0] - centre[0], ax[1] - centre[1]
    r2xy = (y[:, None] ** 2 + x[None, :] ** 2)                                # (ny*ss, nx*ss)
    vol = np.empty(shape_zyx)
    for k in range(nz):
        z = ax[2][k * ss:(k + 1) * ss] - centre[2]
        inside = (r2xy[None] + z[:, None, None] ** 2 <= radius ** 2)          # (ss, ny*ss, nx*ss)
        vol[k] = inside.reshape(ss, ny, ss, nx, ss).mean(axis=(0, 2, 4))
    return vol


def centroid(p):
    """(row, col) centroid of a 2D image, or (col,) of a 1D profile, in pixel indices."""
    w = np.clip(p, 0, None)
    idx = np.indices(w.shape)
    return np.array([(w * i).sum() / w.sum() for i in idx])


def report(name, peer, truths, angles):
    """Error and centroid summary of ``peer`` against each truth in ``truths`` (label -> array)."""
    out = {}
    for label, truth in truths.items():
        m = truth.max()
        err = np.abs(peer - truth)
        inner = [err[truth > f * m].max() / m for f in (0.3, 0.6, 0.9)]
        cen = np.array([centroid(peer[k]) - centroid(truth[k]) for k in range(len(angles))])
        mir = np.array([centroid(peer[k][..., ::-1])[-1] - centroid(truth[k])[-1] for k in range(len(angles))])
        print(f"  {name} vs {label}: max|err|/max = {err.max() / m:.4f}; where truth > 30/60/90 % of max: "
              + " / ".join(f"{v:.4f}" for v in inner)
              + f"; rms/max = {np.sqrt((err ** 2).mean()) / m:.5f}; integral ratio = {peer.sum() / truth.sum():.5f}")
        print(f"    centroid diff peer - truth [px] (row, col) per angle {angles}:")
        print("     " + "  ".join(np.array2string(c, precision=4, floatmode='fixed', sign='+') for c in cen))
        print(f"    worst |centroid diff| = {np.abs(cen).max():.4f} px   (with mirrored columns it would be "
              f"{np.abs(mir).max():.2f} px)")
        out[label] = dict(max_err=err.max() / m, inner=inner, centroid=np.abs(cen).max())
    return out


# --------------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------------
def check_rtk_matrices(geo):
    """RTK's own vector form (source, detector origin, row/column vectors) must give the same
    projection matrices and gantry angles as our 9-parameter mapping."""
    import itk
    from itk import RTK as rtk

    v = geo.vectors()
    rows, cols = geo.detector_shape
    ours = peers.rtk_geometry(geo)
    ref = rtk.ThreeDCircularProjectionGeometry.New()
    for k in range(v.n_angles):
        # detector physical point (a, b) = (0, 0) of the RTK projection image: a = -u, b = v, so
        # (u, v) = (0, 0) on the detector plane; row vector = direction of +a = -det_u/|det_u|.
        u_hat = v.det_u[k] / np.linalg.norm(v.det_u[k])
        v_hat = v.det_v[k] / np.linalg.norm(v.det_v[k])
        px, py = geo.pixel_size
        ox, oy = geo.offset
        det0 = v.det_center[k] - ox * u_hat - oy * v_hat  # point with u = v = 0
        ok = ref.AddProjection(itk.Point[itk.D, 3](v.source[k].tolist()), itk.Point[itk.D, 3](det0.tolist()),
                               itk.Vector[itk.D, 3]((-u_hat).tolist()), itk.Vector[itk.D, 3](v_hat.tolist()))
        assert ok
    g1 = np.array(ours.GetGantryAngles()) * 180 / np.pi
    g2 = np.array(ref.GetGantryAngles()) * 180 / np.pi
    dg = np.abs((g1 - g2 + 180) % 360 - 180).max()
    dm = max(np.abs(itk.array_from_matrix(ours.GetMatrix(k)) - itk.array_from_matrix(ref.GetMatrix(k))).max()
             for k in range(v.n_angles))
    print(f"  RTK vector-form cross-check: max gantry angle diff {dg:.2e} deg, max projection-matrix diff {dm:.2e}")
    return dg, dm


def check_rtk():
    print("RTK cone beam (Joseph, CPU)")
    cases = [
        # (shape [z, y, x], voxel size (x, y, z), origin shift from centred or None, angles,
        #  ConeBeam3D args)
        ((64, 56, 72), 0.1, (0.23, -0.17, 0.11), [0.0, 37.0, 90.0, 200.0, 311.5, -63.0],
         dict(source_origin=20.0, source_detector=60.0, pixel_size=(0.25, 0.30), detector_shape=(60, 88),
              offset=(0.37, -0.41))),
        ((60, 70, 50), (0.12, 0.09, 0.11), None, [-170.0, 15.0, 137.5, 269.0],
         dict(source_origin=12.0, source_detector=30.0, pixel_size=(0.31, 0.22), detector_shape=(92, 70),
              offset=(-0.6, 0.25))),
    ]
    centre, radius = np.array([1.1, -0.7, 0.6]), 1.5
    results = []
    for shape, h, shift, angles, kw in cases:
        geo = G.ConeBeam3D(angles=angles, **kw)
        hv = np.broadcast_to(np.asarray(h, dtype=np.float64), (3,))
        centred = -(np.array(shape[::-1], dtype=float) - 1) / 2 * hv
        origin = None if shift is None else centred + np.asarray(shift)
        o_used = centred if origin is None else origin
        print(f"  case volume {shape} h={h}, origin {o_used} ({'default' if origin is None else 'explicit'}), "
              f"sphere c={centre} R={radius}; magnification {geo.magnification}, detector {geo.detector_shape} "
              f"px={geo.pixel_size} offset={geo.offset}")
        vol = sphere_volume(shape, hv, o_used, centre, radius)
        t0 = time.perf_counter()
        proj = peers.rtk_cone_forward(vol, h, origin, geo)
        print(f"  projection {proj.shape} in {time.perf_counter() - t0:.2f} s (the first one includes the "
              f"one-time ITK wrapping load)")
        truths = {}
        for label, sr in (("analytic @ pixel centre", 1), ("analytic, pixel-averaged (4x4 rays)", 4)):
            o, d, tmax = geo.rays(sr)
            truths[label] = sphere_chords(o, d, tmax, centre, radius).mean(-1)
        results.append(report("RTK", proj.astype(np.float64), truths, angles))
        check_rtk_matrices(geo)
    return results


def check_skimage():
    print("skimage radon (2D parallel)")
    results = []
    cases = [
        # (shape [z, x], h, origin or None, n_det, offset, circle)
        ((61, 61), 0.5, None, 91, 2 * 0.5, False),
        ((64, 50), 0.5, (-(50 // 2 + 3) * 0.5, -(64 // 2 - 4) * 0.5), 100, 0.5 * 0.5, False),
        ((61, 61), 0.5, None, 61, 0.0, True),
    ]
    angles = [0.0, 37.0, 90.0, 200.0, 311.5, -63.0, 123.4]
    centre, semi, tilt = np.array([2.1, -3.4]), (6.0, 3.5), 27.0   # (x, z)
    for shape, h, origin, n_det, offset, circle in cases:
        nz, nx = shape
        o = (-(np.array([nx, nz]) - 1) / 2 * h) if origin is None else np.asarray(origin, dtype=float)
        ss = 8
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        x = o[0] + (np.arange(nx)[:, None] + sub).ravel() * h
        z = o[1] + (np.arange(nz)[:, None] + sub).ravel() * h
        inside = ellipse_inside(x[None, :], z[:, None], centre, semi, tilt)
        img = inside.reshape(nz, ss, nx, ss).mean(axis=(1, 3))
        geo = G.Parallel2D(h, n_det, angles, offset=offset)
        print(f"  case shape={shape} h={h} origin={o} n_det={n_det} offset={offset} circle={circle}")
        proj = peers.skimage_radon(img, h, geo, origin=origin, circle=circle)
        truths = {}
        for label, sr in (("analytic @ pixel centre", 1), ("analytic, pixel-averaged (8 rays)", 8)):
            ro, rd, _ = geo.rays(sr)
            truths[label] = ellipse_chords(ro, rd, centre, semi, tilt).mean(-1)
        results.append(report("skimage", proj, truths, angles))
    # restrictions must raise
    for bad, why in [(dict(geometry=G.Parallel2D(0.4, 91, angles)), "pixel size"),
                     (dict(geometry=G.Parallel2D(0.5, 90, angles)), "unmatched detector"),
                     (dict(geometry=G.Parallel2D(0.5, 91, angles), origin=(-15.25, -15.0)), "axis off pixel centre")]:
        try:
            peers.skimage_radon(np.zeros((61, 61)), 0.5, **bad)
            print(f"  restriction NOT enforced: {why}")
        except ValueError:
            print(f"  restriction enforced: {why}")
    return results


# --------------------------------------------------------------------------------------------
# timings
# --------------------------------------------------------------------------------------------
def _best(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        c0 = time.process_time()
        fn()
        ts.append((time.perf_counter() - t0, time.process_time() - c0))
    return min(ts)


def timing(repeat=5):
    print("Timings (best of %d; wall / process CPU seconds)" % repeat)
    # The first use of an ITK/RTK template in a process loads the wrapping (~20 s): warm up.
    peers.RTKConeProjector(np.zeros((2, 2, 2), np.float32), 1.0, None,
                           G.ConeBeam3D(10.0, 20.0, 1.0, (2, 2), [0.0]))
    n = 128
    rng = np.random.default_rng(0)
    vol = rng.random((n, n, n), dtype=np.float32)
    geo = G.ConeBeam3D(500.0, 1000.0, 2.0, (128, 128), np.linspace(0, 360, 90, endpoint=False))
    for threads in (1, 2):
        t0 = time.perf_counter()
        pr = peers.RTKConeProjector(vol, 1.0, None, geo, threads=threads)
        setup = time.perf_counter() - t0
        w, c = _best(pr.run, repeat)
        t0 = time.perf_counter()
        pr.result()
        conv = time.perf_counter() - t0
        print(f"  RTK Joseph CPU 128^3 -> 90 x 128^2, threads={threads}: run {w:.3f} s wall ({c:.3f} s CPU), "
              f"setup {setup * 1e3:.1f} ms, result() conversion {conv * 1e3:.2f} ms")
    img = rng.random((60, 60))
    geo2 = G.Parallel2D(1.0, 85, np.linspace(0, 360, 360, endpoint=False), offset=0.0)
    for circle in (False, True):
        # matched detectors: all of skimage's output pixels (85 resp. 60; axis at index 30)
        g = geo2 if not circle else G.Parallel2D(1.0, 60, geo2.angles, offset=-0.5)
        pr = peers.SkimageRadonProjector(img, 1.0, g, origin=(-30.0, -30.0), circle=circle)
        with warnings.catch_warnings():  # circle=True: the random image is not zero outside the circle
            warnings.simplefilter("ignore")
            w, c = _best(pr.run, repeat)
        t0 = time.perf_counter()
        pr.result()
        conv = time.perf_counter() - t0
        print(f"  skimage radon 60x60, 360 angles, circle={circle} (padded {pr.image.shape}, {pr.n_out} det): "
              f"run {w:.3f} s wall ({c:.3f} s CPU), result() {conv * 1e3:.2f} ms")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--timing", action="store_true")
    args = ap.parse_args()
    import itk
    import skimage
    from importlib.metadata import version
    print(f"itk-rtk {version('itk-rtk')}, ITK {itk.Version.GetITKVersion()}, scikit-image {skimage.__version__}, "
          f"ITK threader {itk.MultiThreaderBase.ThreaderTypeToString(itk.MultiThreaderBase.GetGlobalDefaultThreader())}")
    check_rtk()
    check_skimage()
    if args.timing:
        timing()


if __name__ == "__main__":
    main()
