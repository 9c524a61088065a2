"""D-DPC accuracy against the sub-voxel phase of a rigid translation (issue 4).

Scan 3 of the sec. 2.8 experiment is one translation, (2.78, 0, -2.12) mm: 12.41 and -9.46
voxels at binning 2, so its result depends on where that lands between voxels.  This study
moves the whole synthetic sample by translations of chosen sub-voxel phase -- none, the thesis's,
whole voxels, half voxels in x and z, half a voxel along the rotation axis y -- makes 4 sparse
projections of each with the scanner (exact line integrals, ``--scan-subrays`` sub-rays per
pixel side, Poisson noise), and runs D-DPC from q0 = 0 with the reference grains and the model
of an existing experiment folder.  The truth is the applied motion (u referred to each grain's
segmented centre, as in the experiment).  One JSON line per case: std over the grains of the
error of u (voxels) and w (degrees), and each grain's |error w|.

    grainlab ddpc experiment --output exp
    python benchmarks/study_subvoxel_phase.py exp --scan-subrays 4
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np

from grainlab.ddpc.experiment import (ExperimentConfig, _angle_indices, _rng, load_reference, measure,
                                      reconstruction_grid, refer_to_centres, syringe_sample)
from grainlab.tomo import scanner as sc
from grainlab.tomo.segmentation import quality

from common import emit  # noqa: E402  (run as a script from benchmarks/)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workdir", help="a `grainlab ddpc experiment` output folder")
    ap.add_argument("--scan-subrays", type=int, default=None,
                    help="scanner sub-rays per pixel side (default: the experiment's scan_subrays)")
    ap.add_argument("--cases", default="none,thesis,integer,half,y_half")
    args = ap.parse_args(argv)
    res = json.load(open(os.path.join(args.workdir, "results.json")))
    cfg = ExperimentConfig.from_dict(res["config"])
    h = cfg.voxel_size
    cached = load_reference(os.path.join(args.workdir, "reference.h5"), cfg)
    if cached is None:
        raise SystemExit(f"{args.workdir}/reference.h5 does not belong to its results.json configuration")
    rec, seg, _ = cached
    sigma = res["noise"]["sigma"]
    sample = syringe_sample(cfg)
    geometry = sc.thesis_geometry(np.arange(cfg.n_angles) * 360.0 / cfg.n_angles, binning=cfg.binning)
    g4 = geometry.vectors().select(_angle_indices(cfg, cfg.ddpc_angles))
    s1 = seg["scan1"]
    grains = s1.grains(rec["scan1"], with_container=True)
    container = grains.n_grains - 1
    like = reconstruction_grid(cfg)
    _, true_labels = sample.voxelise(like.shape, h, like.origin, supersample=1)
    match = quality(s1.labels, np.where(true_labels <= cfg.n_grains, true_labels, 0)).matched - 1
    c_seg = grains.centres[match]
    true_centres = np.array([g.center for g in sample.grains])
    translations = {"none": (0.0, 0.0, 0.0), "thesis": tuple(cfg.translation), "integer": (12 * h, 0.0, -9 * h),
                    "half": (12.5 * h, 0.0, -9.5 * h), "y_half": (0.0, 0.5 * h, 0.0)}
    scan_subrays = cfg.scan_subrays if args.scan_subrays is None else args.scan_subrays
    scanner = sc.Scanner(g4, i0=cfg.i0, frames=cfg.frames, voxel_size=h, subrays=scan_subrays)
    for name in args.cases.split(","):
        t = translations[name]
        state = sample.rigid_motion(t)
        truth = refer_to_centres(sample.grain_motions(state), true_centres, c_seg)
        p = scanner.projections(state, _rng(cfg, 3), intensity=cfg.scan3_intensity)
        out = measure(grains, g4, p, sigma, container, cfg.max_iterations, **cfg.ddpc_options)
        err = out.q[match] - truth
        ew = np.degrees(err[:, 3:])
        emit({"study": "subvoxel_phase", "case": name, "translation_vox": (np.array(t) / h).round(3).tolist(),
              "model_subrays": cfg.subrays, "scan_subrays": scan_subrays, "binning": cfg.binning,
              "u_std_vox": (err[:, :3].std(axis=0) / h).round(4).tolist(), "w_std_deg": ew.std(axis=0).round(2).tolist(),
              "w_error_norm_deg": np.linalg.norm(ew, axis=1).round(1).tolist(), "seconds": round(out.seconds, 1)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
