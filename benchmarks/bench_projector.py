"""Benchmarks of the grainlab forward projector (not pytest).

    python benchmarks/bench_projector.py                    # full run (several minutes on 2 cores)
    python benchmarks/bench_projector.py --quick            # smoke run (small sizes, 2 repeats)
    python benchmarks/bench_projector.py --only table21,skimage --repeat 9

Sections (``--only``):

* ``table21`` -- thesis Table 2.1: a 60 x 60 sharp ellipse (a = 25, b = 15 voxels), 360 angles
  evenly over [0, 180), Parallel2D with 85 pixels of one voxel; naive, Siddon and Jacobs at one
  thread and at all threads, against the thesis's Python times and ratios to Siddon.
* ``cone`` -- 3D cone beam, float32 grain phantom on n^3 unit voxels, magnification 2, n x n
  detector covering the phantom, 60 angles: voxel segments per second per core at each thread
  count and the parallel speed-up (Jacobs at every size, Siddon at the smallest).
* ``rtk`` -- the same cone-beam projections side by side with RTK's CPU Joseph forward
  projector (``benchmarks/peers.py``) at each thread count: times, throughput ratio and the
  agreement of the projections (and of each with the exact projection of the phantom), for our
  chord model (``jacobs``) and our Joseph model -- the same model as RTK's (``--rtk-methods``).
* ``skimage`` -- 2D parallel beam side by side with ``skimage.transform.radon`` on geometries it
  supports (peers.py restrictions): time ratio and agreement (and errors against the exact
  projection of the ellipse).

Our runs and the peer's runs are interleaved (``common.interleaved_times``: alternating, order
reversed every round) and medians are reported, because the machine is shared and noisy.
Output: one JSON line per measurement and a final ``"name": "summary"`` line; the fields are
described in ``benchmarks/README.md``.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import grainlab
from common import emit, interleaved_times, voxel_segments
from grainlab.tomo import (
    ConeBeam3D,
    Parallel2D,
    Volume,
    phantoms,
    project,
)

SECTIONS = ("table21", "cone", "rtk", "skimage")

#: Thesis Table 2.1 (Python implementation): seconds and ratio to Siddon.
THESIS_SECONDS = {"naive": 6.25, "siddon": 10.21, "jacobs": 3.43}
THESIS_RATIO_TO_SIDDON = {"naive": 0.61, "siddon": 1.0, "jacobs": 0.34}


def rel_l2(a, b) -> float:
    """||a - b||_2 / ||b||_2 over all pixels (float64)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def threads_setter(n: int):
    return lambda: grainlab.set_num_threads(n)


def _timing_fields(t: dict, threads: int) -> dict:
    """seconds/times/cpu fields of one interleaved_times entry, plus cores actually obtained."""
    return {
        "seconds": t["seconds"],
        "times": t["times"],
        "threads": threads,
        "cpu_seconds": t["cpu_seconds"],
        "cpu_times": t["cpu_times"],
        "cores_used": t["cpu_seconds"] / t["seconds"] if t["seconds"] > 0 else None,
    }


# --------------------------------------------------------------------------------------------
# 3D phantom: ellipsoidal grains in a cylinder (syringe_sample-like, built on bounding boxes)
# --------------------------------------------------------------------------------------------
def grain_phantom(n: int, n_grains: int = 30, seed: int = 0, supersample: int = 2):
    """Non-overlapping random ellipsoids (semi-axes 0.05-0.09 n, random orientation,
    attenuation 0.8-1.2 per unit length) in a cylinder of radius 0.42 n about e_y, |y| < 0.45 n,
    on an n^3 grid of unit voxels centred on O; partial-volume edges from ``supersample``.
    Like :func:`grainlab.tomo.samples.syringe_sample` but each grain is discretised on its
    bounding box only (fast at 256^3) and kept >= 2 voxels from the volume border (RTK's Joseph
    projector under-weights the outer half voxel).  Returns ``(float32 [z, y, x], grains)``
    with ``grains`` a list of ``(centre, semi_axes, rotation, mu)``."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    data = np.zeros((n, n, n), dtype=np.float64)
    radius, half_height = 0.42 * n, 0.45 * n
    origin = -(n - 1) / 2.0
    grains: list = []
    tries = 0
    while len(grains) < n_grains and tries < 20000:
        tries += 1
        semi = rng.uniform(0.05, 0.09, size=3) * n
        bound = float(semi.max())
        c = np.array([rng.uniform(-radius, radius), rng.uniform(-half_height, half_height),
                      rng.uniform(-radius, radius)])
        if np.hypot(c[0], c[2]) + bound > radius or abs(c[1]) + bound > half_height:
            continue
        if any(np.linalg.norm(c - d) < bound + b + 1.0 for d, _, _, _, b in grains):
            continue
        rot = Rotation.random(random_state=rng).as_matrix()
        mu = float(rng.uniform(0.8, 1.2))
        grains.append((c, semi, rot, mu, bound))
    for c, semi, rot, mu, bound in grains:
        lo = np.maximum(np.floor(c - bound - origin).astype(int) - 1, 0)         # (x, y, z) index
        hi = np.minimum(np.ceil(c + bound - origin).astype(int) + 2, n)
        sub = phantoms.ellipsoid_volume(tuple((hi - lo)[::-1]), 1.0, semi, center=c, rotation=rot, mu=mu,
                                        supersample=supersample, origin=origin + lo.astype(float))
        data[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] += sub
    return data.astype(np.float32), [(c, s, r, m) for c, s, r, m, _ in grains]


def exact_grain_projection(grains, geometry) -> np.ndarray:
    """Exact line integrals of the (non-overlapping) grains along the pixel-centre rays."""
    o, d, tmax = geometry.rays(1)
    shape = tmax.shape[:-1]
    o = o.reshape(shape[0], -1, 3)
    d = d.reshape(shape[0], -1, 3)
    tmax = tmax.reshape(shape[0], -1)
    out = np.zeros(tmax.shape)
    for a in range(shape[0]):                       # per angle: bounded temporaries
        oa, da, ta = o[a], d[a], tmax[a]
        for c, semi, rot, mu in grains:
            rel = oa - c
            tc = -np.einsum("ij,ij->i", rel, da)
            perp = rel + tc[:, None] * da           # nearest point of the line to the centre
            near = np.einsum("ij,ij->i", perp, perp) < semi.max() ** 2
            if not near.any():
                continue
            q = (perp[near] @ rot) / semi
            e = (da[near] @ rot) / semi
            aa = np.einsum("ij,ij->i", e, e)
            bb = np.einsum("ij,ij->i", q, e)
            cc = np.einsum("ij,ij->i", q, q) - 1.0
            disc = bb * bb - aa * cc
            root = np.sqrt(np.clip(disc, 0.0, None))
            t1 = np.clip(tc[near] + (-bb - root) / aa, 0.0, ta[near])
            t2 = np.clip(tc[near] + (-bb + root) / aa, 0.0, ta[near])
            out[a, near] += mu * np.where(disc > 0, t2 - t1, 0.0)
    return out.reshape(shape)


def cone_geometry(n: int, n_angles: int) -> ConeBeam3D:
    """Magnification 2 (source-axis 4 n, source-detector 8 n voxels), n x n pixels of 2.4
    voxels: covers the grain cylinder (radius 0.42 n, height 0.9 n) at every angle; the cube's
    corners fall outside the detector.  Angles evenly over [0, 360)."""
    return ConeBeam3D(4.0 * n, 8.0 * n, 2.4, (n, n), np.linspace(0.0, 360.0, n_angles, endpoint=False))


class ConeCase:
    """One cone-beam problem (volume, geometry, segment count), built once and shared."""

    def __init__(self, n: int, n_angles: int):
        t0 = time.perf_counter()
        self.n = n
        self.data, self.grains = grain_phantom(n)
        self.volume = Volume(self.data, 1.0)
        self.geometry = cone_geometry(n, n_angles)
        self.build_seconds = time.perf_counter() - t0
        self.segments = voxel_segments(self.volume, self.geometry)
        self.rays = int(np.prod(self.geometry.projection_shape))
        self._exact = None

    @property
    def exact(self):
        if self._exact is None:
            self._exact = exact_grain_projection(self.grains, self.geometry)
        return self._exact

    def params(self) -> dict:
        g = self.geometry
        return {
            "volume": [self.n] * 3, "dtype": "float32", "voxel_size": 1.0,
            "phantom": f"{len(self.grains)} ellipsoidal grains (semi-axes 0.05-0.09 n, mu 0.8-1.2) in a "
                       f"cylinder r = 0.42 n, supersample 2; occupancy {float((self.data > 0).mean()):.3f}",
            "source_origin": g.source_origin, "source_detector": g.source_detector,
            "magnification": g.magnification, "pixel_size": list(g.pixel_size),
            "detector": list(g.detector_shape), "angles": len(g.angles), "angle_range_deg": [0, 360],
            "rays": self.rays, "voxel_segments": self.segments,
        }


# --------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------
def bench_table21(args, thread_list, summary):
    img = phantoms.ellipse_image((60, 60), 1.0, 25.0, 15.0)              # sharp, mu = 1
    vol = Volume(img, 1.0)
    geo = Parallel2D(1.0, 85, np.arange(360) * 0.5)
    params = {"image": [60, 60], "ellipse": {"a": 25, "b": 15, "mu": 1.0, "discretisation": "sharp"},
              "angles": 360, "angle_range_deg": [0, 180], "n_det": 85, "pixel_size": 1.0,
              "dtype": "float64", "voxel_segments": voxel_segments(vol, geo)}
    exact = phantoms.ellipse_projection(geo, 25.0, 15.0)
    outs = {}
    fns = {}
    for m in ("naive", "siddon", "jacobs"):
        for t in thread_list:
            fns[(m, t)] = (threads_setter(t), (lambda m=m: project(vol, geo, m)))
        grainlab.set_num_threads(1)
        outs[m] = project(vol, geo, m)
    res = interleaved_times(fns, args.repeat, args.warmup)
    table = {}
    for (m, t), r in res.items():
        sid = res[("siddon", t)]["seconds"]
        rec = {"name": "table21", "params": {**params, "method": m}, **_timing_fields(r, t),
               "thesis_seconds": THESIS_SECONDS[m],
               "speedup_vs_thesis": THESIS_SECONDS[m] / r["seconds"],
               "ratio_to_siddon": r["seconds"] / sid,
               "thesis_ratio_to_siddon": THESIS_RATIO_TO_SIDDON[m],
               "rel_error_vs_exact": phantoms.relative_error(exact, outs[m]),
               "rel_l2_vs_jacobs": rel_l2(outs[m], outs["jacobs"])}
        if m != "naive":   # the naive chord sums over whole grid columns: no traversal segments
            rec["segments_per_s_per_core"] = params["voxel_segments"] / (r["seconds"] * t)
        emit(rec)
        table[f"{m}@{t}"] = {"seconds": r["seconds"], "speedup_vs_thesis": rec["speedup_vs_thesis"],
                             "ratio_to_siddon": rec["ratio_to_siddon"]}
    summary["table21"] = table


def bench_cone(args, thread_list, cases, summary):
    out = {}
    for i, n in enumerate(args.sizes):
        case = cases[n]
        methods = ["jacobs"] + (["siddon"] if i == 0 else [])   # Siddon is ~10x slower: smallest size only
        for m in methods:
            fns = {t: (threads_setter(t), (lambda m=m, case=case: project(case.volume, case.geometry, m))) for t in thread_list}
            # Bitwise determinism across thread counts (claimed by projector.hpp), checked once.
            projs = {}
            for t in thread_list:
                grainlab.set_num_threads(t)
                projs[t] = project(case.volume, case.geometry, m)
            identical = all(np.array_equal(projs[thread_list[0]], p) for p in projs.values())
            res = interleaved_times(fns, args.repeat, args.warmup)
            t1 = res[thread_list[0]]["seconds"]
            for t, r in res.items():
                emit({"name": "cone", "params": {**case.params(), "method": m}, **_timing_fields(r, t),
                      "segments_per_s": case.segments / r["seconds"],
                      "segments_per_s_per_core": case.segments / (r["seconds"] * t),
                      "rays_per_s": case.rays / r["seconds"],
                      "speedup_vs_1_thread": t1 / r["seconds"],
                      "parallel_efficiency": t1 / r["seconds"] / t,
                      "identical_across_threads": identical})
            tmax = thread_list[-1]
            out[f"{m}@{n}^3"] = {
                "seconds": {str(t): res[t]["seconds"] for t in thread_list},
                "Msegments_per_s_per_core": {str(t): case.segments / (res[t]["seconds"] * t) / 1e6 for t in thread_list},
                f"speedup_{tmax}_threads": t1 / res[tmax]["seconds"],
                "identical_across_threads": identical,
            }
    summary["cone"] = out


def _itk_warmup() -> float:
    """First ITK/RTK template use loads the wrapping (~20 s): do it before any timing."""
    import peers

    t0 = time.perf_counter()
    peers.RTKConeProjector(np.zeros((2, 2, 2), np.float32), 1.0, None, ConeBeam3D(10.0, 20.0, 1.0, (2, 2), [0.0]),
                           threads=1).run()
    return time.perf_counter() - t0


def bench_rtk(args, thread_list, cases, summary):
    import peers

    summary["itk_load_seconds"] = _itk_warmup()
    out = {}
    for n in args.sizes:
        case = cases[n]
        rtk_result = None
        for method in args.rtk_methods:
            grainlab.set_num_threads(1)
            ours = project(case.volume, case.geometry, method)
            # RTK's projector is Joseph's too: with method "joseph" both compute the same model
            params = {**case.params(), "grainlab_method": method,
                      "rtk": "rtk.JosephForwardProjectionImageFilter (CPU), peers.RTKConeProjector"}
            per_t = {}
            for t in thread_list:
                pr = peers.RTKConeProjector(case.data, 1.0, None, case.geometry, threads=t)
                fns = {"grainlab": (threads_setter(t), lambda case=case, method=method: project(case.volume,
                                                                                                case.geometry, method)),
                       "rtk": pr.run}
                res = interleaved_times(fns, args.repeat, args.warmup)
                if rtk_result is None:
                    rtk_result = pr.result()
                agreement = {"rel_l2_grainlab_vs_rtk": rel_l2(ours, rtk_result)}
                if not args.no_exact:
                    agreement["rel_l2_grainlab_vs_exact"] = rel_l2(ours, case.exact)
                    agreement["rel_l2_rtk_vs_exact"] = rel_l2(rtk_result, case.exact)
                g, r = res["grainlab"], res["rtk"]
                emit({"name": "rtk.grainlab", "params": params, **_timing_fields(g, t),
                      "segments_per_s_per_core": case.segments / (g["seconds"] * t),
                      "rays_per_s": case.rays / g["seconds"]})
                emit({"name": "rtk.rtk_joseph", "params": {**params, "rtk_setup_seconds": pr.setup_seconds},
                      **_timing_fields(r, t), "rays_per_s": case.rays / r["seconds"]})
                ratio = r["seconds"] / g["seconds"]
                emit({"name": "rtk.compare", "params": params, "threads": t,
                      "seconds": {"grainlab": g["seconds"], "rtk": r["seconds"]},
                      "times": {"grainlab": g["times"], "rtk": r["times"]},
                      "throughput_ratio_grainlab_over_rtk": ratio, **agreement})
                per_t[str(t)] = {"grainlab_s": g["seconds"], "rtk_s": r["seconds"],
                                 "throughput_ratio_grainlab_over_rtk": ratio}
                del pr
            key = f"{n}^3" if method == "jacobs" else f"{n}^3 {method}"
            out[key] = {"threads": per_t, **agreement}
    summary["rtk"] = out


def skimage_cases(quick: bool):
    # (n, angles): odd n puts the rotation axis (the centred origin) on a pixel centre.
    return [(61, 60)] if quick else [(61, 360), (255, 180)]


def bench_skimage(args, thread_list, summary):
    import peers

    out = {}
    for n, n_angles in skimage_cases(args.quick):
        a, b, c, tilt = 0.4 * n, 0.25 * n, (0.05 * n, -0.03 * n), 30.0
        img = phantoms.ellipse_image((n, n), 1.0, a, b, center=c, angle_deg=tilt, supersample=4)
        vol = Volume(img, 1.0)
        n_det = int(np.ceil(np.sqrt(2.0) * n))     # skimage's output size (circle=False)
        offset = ((n_det - 1) / 2.0 - n_det // 2) * 1.0
        geo = Parallel2D(1.0, n_det, np.arange(n_angles) * (180.0 / n_angles), offset=offset)
        pr = peers.SkimageRadonProjector(img, 1.0, geo)
        params = {"image": [n, n], "ellipse": {"a": a, "b": b, "center": list(c), "angle_deg": tilt,
                                                "supersample": 4},
                  "angles": n_angles, "angle_range_deg": [0, 180], "n_det": n_det, "pixel_size": 1.0,
                  "offset": offset, "dtype": "float64", "grainlab_method": "jacobs",
                  "skimage": "skimage.transform.radon(circle=False), peers.SkimageRadonProjector",
                  "voxel_segments": voxel_segments(vol, geo)}
        fns = {f"grainlab@{t}": (threads_setter(t), lambda vol=vol, geo=geo: project(vol, geo, "jacobs"))
               for t in thread_list}
        fns["skimage"] = pr.run
        res = interleaved_times(fns, args.repeat, args.warmup)
        grainlab.set_num_threads(1)
        ours = project(vol, geo, "jacobs")
        pr.run()
        theirs = pr.result()
        exact = phantoms.ellipse_projection(geo, a, b, center=c, angle_deg=tilt)
        agreement = {"rel_l2_grainlab_vs_skimage": rel_l2(ours, theirs),
                     "rel_l2_grainlab_vs_exact": phantoms.relative_error(exact, ours),
                     "rel_l2_skimage_vs_exact": phantoms.relative_error(exact, theirs)}
        sk = res["skimage"]
        emit({"name": "skimage.skimage_radon", "params": params, **_timing_fields(sk, 1)})
        row = {"skimage_s": sk["seconds"]}
        for t in thread_list:
            g = res[f"grainlab@{t}"]
            ratio = sk["seconds"] / g["seconds"]
            emit({"name": "skimage.grainlab", "params": params, **_timing_fields(g, t),
                  "segments_per_s_per_core": params["voxel_segments"] / (g["seconds"] * t)})
            emit({"name": "skimage.compare", "params": params, "threads": t,
                  "seconds": {"grainlab": g["seconds"], "skimage": sk["seconds"]},
                  "times": {"grainlab": g["times"], "skimage": sk["times"]},
                  "speedup_grainlab_vs_skimage": ratio, **agreement})
            row[f"grainlab_s@{t}"] = g["seconds"]
            row[f"speedup@{t}"] = ratio
        out[f"{n}x{n}/{n_angles}"] = {**row, **agreement}
    summary["skimage"] = out


# --------------------------------------------------------------------------------------------
def environment() -> dict:
    env = {"python": platform.python_version(), "numpy": np.__version__, "grainlab": grainlab.__version__,
           "openmp": grainlab.has_openmp(), "cpu_count": os.cpu_count(), "machine": platform.machine()}
    try:
        with open("/proc/cpuinfo") as f:
            env["cpu"] = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        env["loadavg"] = os.getloadavg()
    except OSError:
        pass
    from importlib.metadata import PackageNotFoundError, version
    for pkg in ("itk-rtk", "itk", "scikit-image"):
        try:
            env[pkg] = version(pkg)
        except PackageNotFoundError:
            env[pkg] = None
    return env


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: cone/rtk at 64^3 with 12 angles, skimage 61x61/60 angles, 2 repeats")
    ap.add_argument("--repeat", type=int, default=None, help="timed runs per measurement (default 5; 2 with --quick)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs before timing (default 1)")
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections to run, of {','.join(SECTIONS)} (default: all)")
    ap.add_argument("--sizes", default=None, help="cone/rtk volume sizes n (n^3), default 128,256 (64 with --quick)")
    ap.add_argument("--angles", type=int, default=None, help="cone/rtk number of angles (default 60; 12 with --quick)")
    ap.add_argument("--threads", default=None,
                    help="comma-separated thread counts (default: 1 and all, i.e. grainlab.get_num_threads())")
    ap.add_argument("--no-exact", action="store_true", help="skip the exact projections of the 3D phantom")
    ap.add_argument("--rtk-methods", default="jacobs,joseph",
                    help="grainlab methods compared with RTK's Joseph projector (default jacobs,joseph)")
    args = ap.parse_args(argv)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        ap.error(f"unknown section(s) {bad}; choose from {SECTIONS}")
    args.only = only
    if args.repeat is None:
        args.repeat = 2 if args.quick else 5
    if args.repeat < 1 or args.warmup < 0:
        ap.error("need --repeat >= 1 and --warmup >= 0")
    args.sizes = [int(s) for s in (args.sizes or ("64" if args.quick else "128,256")).split(",")]
    args.angles = args.angles or (12 if args.quick else 60)
    args.rtk_methods = [m.strip() for m in args.rtk_methods.split(",") if m.strip()]
    return args


def main(argv=None):
    args = parse_args(argv)
    t_start = time.perf_counter()
    all_threads = grainlab.get_num_threads()
    if args.threads:
        thread_list = [int(t) for t in args.threads.split(",")]
    else:
        thread_list = sorted({1, all_threads})
    summary = {"name": "summary", "quick": args.quick, "repeat": args.repeat, "warmup": args.warmup,
               "threads": thread_list, "sections": args.only, "environment": environment()}
    if "table21" in args.only:
        bench_table21(args, thread_list, summary)
    cases = {}
    if "cone" in args.only or "rtk" in args.only:
        for n in args.sizes:
            cases[n] = ConeCase(n, args.angles)
        summary["cone_cases"] = {f"{n}^3": {"build_seconds": c.build_seconds, "grains": len(c.grains),
                                            "voxel_segments": c.segments, "rays": c.rays} for n, c in cases.items()}
    if "cone" in args.only:
        bench_cone(args, thread_list, cases, summary)
    if "rtk" in args.only:
        bench_rtk(args, thread_list, cases, summary)
    if "skimage" in args.only:
        bench_skimage(args, thread_list, summary)
    grainlab.set_num_threads(all_threads)
    try:
        summary["environment"]["loadavg_end"] = os.getloadavg()
    except OSError:
        pass
    summary["total_seconds"] = time.perf_counter() - t_start
    emit(summary)


if __name__ == "__main__":
    main()
