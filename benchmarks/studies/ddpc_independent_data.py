"""D-DPC accuracy on data grainlab did not make: the end-to-end pipeline of
``tests/ddpc/test_pipeline.py`` (reference scan -> SART -> segmentation -> correlate from rest,
product defaults) over seeds, grain sizes and reference angle counts.

The scans are rendered by ``tests/independent.py`` (analytic ellipsoid chords, 4 x 4 sub-rays,
Poisson counts with flat and dark fields; 12 ellipsoids of distinct sizes, three of twice the
attenuation; the sec. 2.8 cone in voxels; 4 views of the moved state at 0/45/90/135 degrees,
motions up to 1.5 voxel and 3 degrees, gain 1.03, source 2 % weaker).  One JSON line per case:
translation error (max, std per component, voxels) and rotation error (std per component, max,
degrees; taken in the rotations each grain was solved for), the largest predicted standard
deviations, the SART stop and the wall times.  Run from the repository root:

    python benchmarks/studies/ddpc_independent_data.py [--quick] > benchmarks/studies/results/ddpc_independent_data.jsonl
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
from tests.independent import ellipsoid_sample, radiographs  # noqa: E402

import grainlab  # noqa: E402
from grainlab.ddpc import pipeline  # noqa: E402
from grainlab.ddpc.experiment import refer_to_centres  # noqa: E402
from grainlab.tomo import ConeBeam3D  # noqa: E402
from grainlab.tomo.preprocess import line_integrals_from_counts  # noqa: E402

SOD, SDD, PIXEL = 1385.46 / 0.112, 1567.04 / 0.112, 0.127 / 0.112


def case(seed: int, n: int, r_min: float, r_max: float, n_angles: int, i0: float = 9e4) -> dict:
    rng = np.random.default_rng(seed)
    bodies = ellipsoid_sample(rng, 12, n, r_min, r_max)
    ndet = int(np.ceil(n * 1.2 * SDD / SOD / PIXEL))
    ref_geo = ConeBeam3D(SOD, SDD, PIXEL, (ndet, ndet), np.arange(n_angles) * 360.0 / n_angles)
    t0 = time.perf_counter()
    p_ref = line_integrals_from_counts(*radiographs(bodies, ref_geo, rng, i0=i0, subrays=4))
    q = np.c_[rng.uniform(-1.5, 1.5, (12, 3)), np.deg2rad(rng.uniform(-3, 3, (12, 3)))]
    moved = [b.moved(q[i, :3], q[i, 3:]) for i, b in enumerate(bodies)]
    geo4 = ConeBeam3D(SOD, SDD, PIXEL, (ndet, ndet), [0.0, 45.0, 90.0, 135.0])
    p4 = line_integrals_from_counts(*radiographs(moved, geo4, rng, i0=i0, subrays=4, gain=1.03,
                                                 intensity=np.exp(-0.02)))
    t_render = time.perf_counter() - t0
    ref = pipeline.reference_from_scan(p_ref, ref_geo, (n, n, n), 1.0)
    t1 = time.perf_counter()
    res = pipeline.measure(ref.grains, geo4, p4)
    t_ddpc = time.perf_counter() - t1
    true_c = np.array([b.centre for b in bodies])
    dist = np.linalg.norm(ref.grains.centres[:, None] - true_c[None], axis=2)
    match = dist.argmin(axis=0)
    out = {"seed": seed, "grid": n, "radii": [r_min, r_max], "reference_angles": n_angles,
           "grains_found": ref.grains.n_grains, "matched_once": len(set(match.tolist())) == 12,
           "sart": {k: ref.info["sart"][k] for k in ("passes", "epsilon", "stopped", "target", "seconds")},
           "segmentation_seconds": ref.info["seconds"] - ref.info["sart"]["seconds"],
           "ddpc": {"message": res.message, "iterations": res.iterations, "seconds": t_ddpc,
                    "status": {s: res.status.count(s) for s in set(res.status)}},
           "render_seconds": t_render, "threads": grainlab.get_num_threads()}
    if ref.grains.n_grains == 12 and out["matched_once"]:
        truth = refer_to_centres(q, true_c, ref.grains.centres[match])
        err = res.q[match] - truth
        for j, g in enumerate(match):
            for axis in res.unseen_axes[g]:
                err[j, 3:] -= (err[j, 3:] @ axis) * axis
        du, dw = err[:, :3], np.rad2deg(err[:, 3:])
        std = np.sqrt(np.einsum("nii->ni", res.covariance[match]))
        out.update({"u_max_vox": float(np.abs(du).max()), "u_std_vox": du.std(axis=0).round(4).tolist(),
                    "w_std_deg": dw.std(axis=0).round(3).tolist(), "w_max_deg": float(np.abs(dw).max()),
                    "predicted_u_std_max_vox": float(np.nanmax(std[:, :3])),
                    "predicted_w_std_max_deg": float(np.rad2deg(np.nanmax(std[:, 3:]))),
                    "unseen_axes": int(sum(len(res.unseen_axes[g]) for g in match))})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the test's case only (seed 0, 48^3, 180 angles)")
    args = ap.parse_args(argv)
    cases = [(0, 48, 3.6, 7.0, 180)] if args.quick else [
        (s, n, lo, hi, a) for (n, lo, hi) in ((48, 3.6, 7.0), (60, 5.5, 9.0)) for a in (180, 360) for s in (0, 1, 2)]
    for c in cases:
        print(json.dumps(case(*c), default=float), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
