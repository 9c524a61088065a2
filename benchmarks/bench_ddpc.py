"""D-DPC solver benchmark: grainlab.ddpc.correlate against scipy.optimize.least_squares on
the same residual (gray levels fixed), from the same start, with

* SciPy "trf" + finite differences restricted to the Jacobian's sparsity (``jac_sparsity``),
  i.e. what one would write with SciPy alone, and
* SciPy "trf" fed our analytic sparse Jacobian (isolates the solver from the derivatives).

Also times one projection and one Jacobian.  Prints JSON lines (see common.emit).

    python benchmarks/bench_ddpc.py [--grains-per-side 3] [--repeat 3]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

import grainlab
from grainlab.ddpc import GrainSet, correlate
from grainlab.tomo import ConeBeam3D
from grainlab.tomo.phantoms import ellipsoid_volume

from common import emit, median_time  # noqa: E402  (run as a script from benchmarks/)


def lattice_sample(per_side: int, rng, spacing: int = 14):
    """per_side^3 ellipsoidal grains (semi-axes 4-6 vox, random orientation, smooth edges) on a
    jittered lattice; each grain is voxelised in its own box, so large samples stay cheap."""
    size = per_side * spacing + 4
    vol = np.zeros((size, size, size))
    lab = np.zeros(vol.shape, np.int32)
    half = 8  # box half-width around each centre, > max semi-axis + jitter
    k = 0
    for i in range(per_side):
        for j in range(per_side):
            for m in range(per_side):
                k += 1
                c_idx = 2 + spacing // 2 + np.array([i, j, m]) * spacing          # (x, y, z) index
                jitter = rng.uniform(-1, 1, 3)
                box = tuple(slice(ci - half, ci + half) for ci in c_idx[::-1])     # [z, y, x]
                g = ellipsoid_volume((2 * half,) * 3, 1.0, rng.uniform(4, 6, 3), center=jitter,
                                     rotation=Rotation.random(random_state=rng).as_matrix(),
                                     mu=rng.uniform(0.8, 1.2), supersample=2, origin=(-half + 0.5,) * 3)
                lab[box][g > 0.4] = k
                vol[box] += g
    return GrainSet.from_labels(vol, lab, 1.0), size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grains-per-side", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-scipy", action="store_true", help="only time grainlab (large samples)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    gs, size = lattice_sample(args.grains_per_side, rng)
    geo = ConeBeam3D(1.6 * size, 3.2 * size, 1.0, (int(1.8 * size),) * 2, [0.0, 45.0, 90.0, 135.0])
    q_true = np.c_[rng.uniform(-1, 1, (gs.n_grains, 3)), np.deg2rad(rng.uniform(-6, 6, (gs.n_grains, 3)))]
    p = gs.project(geo, q_true)
    q0 = 0.5 * q_true  # inside the basin, so that every solver can reach the exact zero of F
    params = {"grains": gs.n_grains, "volume": [size] * 3, "detector": list(geo.detector_shape), "angles": 4,
              "threads": grainlab.get_num_threads()}

    t_proj, _ = median_time(lambda: gs.project(geo, q0), args.repeat)
    t_jac, _ = median_time(lambda: gs.jacobian(geo, q0), args.repeat)
    emit({"name": "ddpc.kernels", "params": params, "project_seconds": t_proj, "jacobian_seconds": t_jac,
          "jacobian_over_projection": t_jac / t_proj, "jacobian_nnz": int(gs.jacobian(geo, q0).nnz)})

    import resource

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    ours = correlate(gs, geo, p, q0=q0, gray_affine=False)
    t_ours = time.perf_counter() - t
    params["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    params["rss_growth_MiB"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    err_ours = float(np.abs(ours.q - q_true).max())
    emit({"name": "ddpc.grainlab", "params": params, "seconds": t_ours, "iterations": ours.iterations,
          "final_cost": ours.cost[-1], "max_error": err_ours, "message": ours.message})

    if args.no_scipy:
        return
    y = p.ravel()

    def fun(x):
        return gs.project(geo, x.reshape(q0.shape)).ravel() - y

    sparsity = gs.jacobian(geo, q0) != 0
    t = time.perf_counter()
    fd = least_squares(fun, q0.ravel(), method="trf", jac_sparsity=sparsity, x_scale="jac", xtol=1e-15, ftol=1e-15,
                       gtol=1e-15, max_nfev=2000)
    t_fd = time.perf_counter() - t
    emit({"name": "ddpc.scipy_trf_fd_sparsity", "params": params, "seconds": t_fd, "nfev": int(fd.nfev),
          "final_cost": float(2 * fd.cost), "max_error": float(np.abs(fd.x.reshape(q0.shape) - q_true).max()),
          "speedup_grainlab": t_fd / t_ours})

    t = time.perf_counter()
    an = least_squares(fun, q0.ravel(), jac=lambda x: gs.jacobian(geo, x.reshape(q0.shape)), method="trf",
                       x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=500)
    t_an = time.perf_counter() - t
    emit({"name": "ddpc.scipy_trf_analytic_jac", "params": params, "seconds": t_an, "nfev": int(an.nfev),
          "njev": int(an.njev), "final_cost": float(2 * an.cost),
          "max_error": float(np.abs(an.x.reshape(q0.shape) - q_true).max()), "speedup_grainlab": t_an / t_ours})


if __name__ == "__main__":
    main()
