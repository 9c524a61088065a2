"""spam's DV-DIC (``spam.DIC.ddic``) on an experiment's reconstructions; run with a Python that
has spam (GPL, heavy dependencies, so not a grainlab dependency)::

    /path/to/spam-env/bin/python benchmarks/spam_peer.py reference.h5 out.json --guess GZ GY GX

Reads ``scan1/volume``, ``segmentation_scan1/labels`` and ``scan3/volume`` from a
``grainlab ddpc experiment`` ``reference.h5``, correlates every label with the initial
displacement ``guess`` (voxels, z y x: spam's order), and writes per label the displacement
(x, y, z voxels), the rotation vector (degrees, x y z), spam's PSCC, return status and the
wall time.
"""
import argparse
import json
import time

import h5py
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("reference")
    ap.add_argument("output")
    ap.add_argument("--guess", type=float, nargs=3, default=(0.0, 0.0, 0.0))
    ap.add_argument("--processes", type=int, default=2)
    args = ap.parse_args()
    import spam.deformation
    import spam.DIC

    with h5py.File(args.reference, "r") as f:
        im1 = f["scan1/volume"][...].astype(np.float32)
        im2 = f["scan3/volume"][...].astype(np.float32)
        lab = f["segmentation_scan1/labels"][...].astype(np.uint32)
    n = int(lab.max())
    phi = np.zeros((n + 1, 4, 4))
    for i in range(n + 1):
        phi[i] = np.eye(4)
        phi[i, :3, 3] = args.guess
    t0 = time.perf_counter()
    phi_out, status, error, iterations, _, _, pscc = spam.DIC.ddic(
        im1, im2, lab, labelsToCorrelate=np.arange(1, n + 1), PhiField=phi, processes=args.processes, margin=3,
        labelDilate=1)
    seconds = time.perf_counter() - t0
    rows = []
    for i in range(1, n + 1):
        d = spam.deformation.decomposePhi(phi_out[i])
        rows.append({"label": i, "u_xyz_vox": [float(v) for v in d["t"][::-1]],
                     "w_xyz_deg": [float(v) for v in np.asarray(d["r"])[::-1]],
                     "pscc": float(pscc[i]), "status": int(status[i]), "error": float(error[i]),
                     "iterations": int(iterations[i])})
    with open(args.output, "w") as f:
        json.dump({"seconds": seconds, "labels": rows}, f)


if __name__ == "__main__":
    main()
