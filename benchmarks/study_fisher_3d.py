"""Monte Carlo against the Fisher prediction in a dense 3D pack (issue 3, thesis sec. 3.2).

An accuracy study, not a timing: how the D-DPC error under noise compares with its prediction
sigma^2 (A^T A)^-1 (3.10b) as the noise grows.  Sample and geometry as the 3D Fisher test
(``tests/ddpc/test_correlate.py``): 64 star grains (radius 7-8 vox) on a jittered lattice, the
near-parallel cone of sec. 2.8, 4 views; Joseph's model and its analytic Jacobian; each draw is
correlated from rest with gray levels fixed and ``covariance="exact"``.  For every pack and draw
the errors are normalised by the predicted standard deviations, z = dq / std; the mean of z^2
is 1 where the estimate is linear in the noise (the Cramer-Rao bound is attained).

The noise level is an SNR by the thesis's measure (2.40), relative to the RMS of the
projections (``--definition thesis``, :func:`grainlab.ddpc.noise.sigma_for_snr`), or
sigma = max P / SNR (``--definition peak``; on these packs peak SNR 50 is an SNR of 8-9 by (2.40)).
``--blur`` smooths every grain with a Gaussian of that many voxels first (a reconstruction's
edges instead of supersampled sharp ones).

    python benchmarks/study_fisher_3d.py --snr 50 --definition thesis --draws 8
    python benchmarks/study_fisher_3d.py --snr 50,200 --definition peak --draws 8

Prints one JSON line per (definition, SNR, blur): mean z^2 overall and per component
(u_x, u_y, u_z, w_x, w_y, w_z), its standard error over the draws, LM iterations, wall time.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from common import emit
from grainlab.ddpc import GrainSet, correlate
from grainlab.ddpc.noise import gaussian_noise, sigma_for_snr
from grainlab.tomo import ConeBeam3D, Volume
from grainlab.tomo.samples import star_lattice


def pack(seed: int, blur: float):
    rng = np.random.default_rng(seed)
    volumes, size = star_lattice(4, rng, (7.0, 8.0), spacing=22, half=12, dtype=np.float64)
    if blur:
        from scipy.ndimage import gaussian_filter
        volumes = [Volume(gaussian_filter(v.data, blur), v.voxel_size, v.origin) for v in volumes]
    grains = GrainSet.from_volumes(volumes)
    geometry = ConeBeam3D(4.0 * size, 8.0 * size, 2.0, (int(1.2 * size) + 6,) * 2, [0.0, 45.0, 90.0, 135.0])
    q_true = np.c_[rng.uniform(-1, 1, (grains.n_grains, 3)), np.deg2rad(rng.uniform(-6, 6, (grains.n_grains, 3)))]
    return grains, geometry, q_true, rng


def study(snr: float, definition: str, blur: float, draws: int, seeds) -> dict:
    t0 = time.perf_counter()
    per_draw, iterations, not_converged = [], [], 0
    for seed in seeds:
        grains, geometry, q_true, rng = pack(seed, blur)
        clean = grains.project(geometry, q_true, method="joseph")
        sigma = sigma_for_snr(clean, snr) if definition == "thesis" else float(clean.max()) / snr
        for _ in range(draws):
            noisy = gaussian_noise(clean, sigma, rng)
            res = correlate(grains, geometry, noisy, gray_affine=False, sigma=sigma, method="joseph",
                            jacobian="analytic", covariance="exact")
            not_converged += not res.converged
            iterations.append(res.iterations)
            per_draw.append((res.q - q_true) / np.sqrt(np.einsum("nii->ni", res.covariance)))
    z2 = np.stack(per_draw) ** 2
    return {"bench": "ddpc.fisher_3d", "definition": definition, "snr": snr, "blur_vox": blur,
            "packs": len(seeds), "draws_per_pack": draws, "mean_z2": float(z2.mean()),
            "mean_z2_sem": (float(z2.mean(axis=(1, 2)).std(ddof=1) / np.sqrt(len(per_draw)))
                            if len(per_draw) > 1 else None),
            "mean_z2_per_component": z2.mean(axis=(0, 1)).round(3).tolist(),
            "iterations_median": float(np.median(iterations)), "not_converged": not_converged,
            "wall_s": time.perf_counter() - t0}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--snr", default="50", help="comma-separated SNR values")
    ap.add_argument("--definition", choices=("thesis", "peak"), default="thesis")
    ap.add_argument("--blur", default="0", help="comma-separated Gaussian blur of the grains, voxels")
    ap.add_argument("--draws", type=int, default=8, help="noise draws per pack")
    ap.add_argument("--seeds", default="5,6,7", help="comma-separated pack seeds")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    for blur in (float(b) for b in args.blur.split(",")):
        for snr in (float(s) for s in args.snr.split(",")):
            emit(study(snr, args.definition, blur, args.draws, seeds))


if __name__ == "__main__":
    main()
