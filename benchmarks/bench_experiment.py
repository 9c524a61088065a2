"""Table 2.5 side by side: our DV-DIC-like registration and ID-Track-like pairing beside spam's
DV-DIC (``spam.DIC.ddic``) on one experiment's reconstructions (issue 4).

Input: the working folder of ``grainlab ddpc experiment`` (``reference.h5`` with the SART
reconstructions of scans 1 and 3 and the scan-1 labels; ``results.json`` with the D-DPC figures
and the configuration).  Scan 3 is a pure translation, so every grain's true displacement is
the configuration's ``translation``; each method is scored by the mean and standard deviation
over grains of its error (voxels), and timed (median of ``--repeat`` runs; spam once, in its own
interpreter, given by ``--spam-python``, with the same global start as ours).

    grainlab ddpc experiment --output exp                    # or --quick
    python benchmarks/bench_experiment.py exp --spam-python /path/to/spam-env/bin/python
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from grainlab.ddpc.baselines import global_shift, id_track, volume_registration
from grainlab.ddpc.experiment import ExperimentConfig, load_reference

from common import emit, median_time  # noqa: E402  (run as a script from benchmarks/)

HERE = os.path.dirname(os.path.abspath(__file__))


def score(u_vox, truth_vox) -> dict:
    u = np.asarray(u_vox, dtype=np.float64)
    err = u - truth_vox
    return {"mean_error_vox": err.mean(axis=0).tolist(), "std_vox": u.std(axis=0).tolist(),
            "max_abs_error_vox": float(np.abs(err).max()), "n": int(u.shape[0])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("workdir")
    ap.add_argument("--spam-python", default=None, help="interpreter with spam installed (default: skip spam)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with open(os.path.join(args.workdir, "results.json")) as f:
        results = json.load(f)
    cfg = ExperimentConfig.from_dict(results["config"])
    ref_path = os.path.join(args.workdir, "reference.h5")
    loaded = load_reference(ref_path, cfg)
    if loaded is None or "scan3" not in loaded[0]:
        print("reference.h5 lacks scan 3 (run the experiment with baselines)", file=sys.stderr)
        return 2
    rec, seg, _ = loaded
    h = cfg.voxel_size
    truth = np.asarray(cfg.translation) / h
    params = {"workdir": os.path.abspath(args.workdir), "binning": cfg.binning, "voxel_mm": h,
              "grains": cfg.n_grains, "grid": list(rec["scan1"].shape)}
    guess = global_shift(rec["scan1"], rec["scan3"])

    reg = {}
    t_reg, times = median_time(lambda: reg.update(r=volume_registration(rec["scan1"], seg["scan1"].labels,
                                                                         rec["scan3"], search_voxels=3, guess=guess)),
                               repeat=args.repeat, warmup=0)
    emit({"name": "experiment.dvdic_grainlab", "params": params, "seconds": t_reg, "times": times,
          **score(reg["r"].q[:, :3] / h, truth)})
    it = {}
    t_it, times = median_time(lambda: it.update(r=id_track(seg["scan1"].labels, rec["scan1"], seg["scan3"].labels,
                                                           rec["scan3"], 0.5 * cfg.grain_size, guess=guess)),
                              repeat=args.repeat, warmup=0)
    u_it = it["r"].u[np.isfinite(it["r"].u[:, 0])]
    emit({"name": "experiment.idtrack_grainlab", "params": params, "seconds": t_it, "times": times,
          **score(u_it / h, truth)})
    d = results["ddpc"]["scan3"]
    emit({"name": "experiment.ddpc_grainlab", "params": {**params, "projections": len(cfg.ddpc_angles)},
          "seconds": d["seconds"], "mean_error_vox": [m for m, _ in d["error"]["u_vox"]],
          "std_vox": [s for _, s in d["table"]["u_vox"]]})
    if args.spam_python:
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "spam.json")
            g = (guess / h)[::-1]                     # spam: z, y, x voxels
            subprocess.run([args.spam_python, os.path.join(HERE, "spam_peer.py"), ref_path, out, "--guess",
                            *(f"{v:.6f}" for v in g)], check=True, stdout=subprocess.DEVNULL)
            with open(out) as f:
                sp = json.load(f)
        u = np.array([r["u_xyz_vox"] for r in sp["labels"]])
        ok = np.array([r["status"] == 2 for r in sp["labels"]])
        emit({"name": "experiment.dvdic_spam", "params": {**params, "peer": "spam.DIC.ddic"}, "seconds": sp["seconds"],
              "converged": int(ok.sum()), **score(u, truth),
              "speed_ratio_grainlab_over_spam": sp["seconds"] / t_reg})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
