"""SART benchmark (issue 4): grainlab's OS-SART beside RTK's CPU SART on the same data.

Data: the sec. 2.8 syringe (``grainlab.tomo.scanner.syringe``, 15 ellipsoidal grains in a
polypropylene tube) scanned by the synthetic scanner (exact line integrals, 2 x 2 sub-rays,
Poisson noise at 1e5 photons x 40 frames) over ``--angles`` angles, cone beam of sec. 2.8 with
``--binning``.  Both codes reconstruct the same projections on the same grid with the same
number of passes, subsets and relaxation (RTK: Joseph forward/back projectors,
``NumberOfProjectionsPerSubset = angles / subsets``, positivity enforced).  Reported per code:
median wall time of ``--repeat`` interleaved runs, the relative error against the phantom
voxelised with 3^3 sub-samples, and the relative residual epsilon (2.39) measured with one
operator (grainlab's) for both.

    python benchmarks/bench_sart.py                    # binning 2, 352 angles, 5 passes x 32 subsets
    python benchmarks/bench_sart.py --binning 1 --repeat 1
    python benchmarks/bench_sart.py --quick
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import grainlab
from grainlab.tomo import Volume, project, sart, scanner as sc

from common import emit, interleaved_times  # noqa: E402  (run as a script from benchmarks/)
from peers import RTKSart  # noqa: E402


def rel(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a, np.float64) - b) / np.linalg.norm(b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binning", type=int, default=2)
    ap.add_argument("--angles", type=int, default=352)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--subsets", type=int, default=32)
    ap.add_argument("--relaxation", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="binning 4, 64 angles, 3 passes x 8 subsets, 1 repeat")
    args = ap.parse_args(argv)
    if args.quick:
        args.binning, args.angles, args.passes, args.subsets, args.repeat = 4, 64, 3, 8, 1
    if args.angles % args.subsets:
        ap.error("--angles must be a multiple of --subsets (RTK's subsets have equal sizes)")

    t0 = time.perf_counter()
    sample = sc.syringe(seed=0)
    geometry = sc.thesis_geometry(np.arange(args.angles) * 360.0 / args.angles, binning=args.binning)
    h = 0.112 * args.binning
    p = sc.Scanner(geometry, i0=1e5, frames=40, voxel_size=h).projections(sample, np.random.default_rng(0))
    n_x, n_y = int(np.ceil(12.0 / h)), int(np.ceil(31.6 / h))
    like = Volume(np.zeros((n_x, n_y, n_x), dtype=np.float32), h)
    truth, _ = sample.voxelise(like.shape, h, like.origin, supersample=3)
    setup = time.perf_counter() - t0

    # ITK loads its wrapping on first use (~20 s): warm it up before timing
    RTKSart(p[:2], sc.thesis_geometry([0.0, 90.0], binning=args.binning), (4, 4, 4), h, iterations=1).run()

    results = {}

    def ours():
        results["grainlab"] = sart(p, geometry, like, iterations=args.passes, subsets=args.subsets,
                                   relaxation=args.relaxation, stall=0.0).volume.data

    rtk = RTKSart(p, geometry, like.shape, h, like.origin, iterations=args.passes,
                  projections_per_subset=args.angles // args.subsets, relaxation=args.relaxation)

    def peer():
        rtk.run()
        results["rtk"] = rtk.result()

    times = interleaved_times({"grainlab": ours, "rtk": peer}, repeat=args.repeat, warmup=0)
    params = {"binning": args.binning, "angles": args.angles, "grid": list(like.shape), "voxel_mm": h,
              "detector": list(geometry.detector_shape), "passes": args.passes, "subsets": args.subsets,
              "relaxation": args.relaxation, "threads": grainlab.get_num_threads(), "data_seconds": setup}
    summary = {}
    for name in ("grainlab", "rtk"):
        vol = results[name]
        eps = rel(project(Volume(vol, h), geometry), p.astype(np.float64))
        err = rel(vol, truth.data.astype(np.float64))
        summary[name] = {"seconds": times[name]["seconds"], "times": times[name]["times"],
                         "cpu_seconds": times[name]["cpu_seconds"], "error_vs_phantom": err, "epsilon": eps}
        emit({"name": f"sart.{name}", "params": params, **summary[name]})
    emit({"name": "sart.compare", "params": params,
          "speed_ratio_grainlab_over_rtk": summary["rtk"]["seconds"] / summary["grainlab"]["seconds"],
          "error": {k: v["error_vs_phantom"] for k, v in summary.items()},
          "epsilon": {k: v["epsilon"] for k, v in summary.items()},
          "rel_l2_grainlab_vs_rtk": rel(results["grainlab"], results["rtk"].astype(np.float64))})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
