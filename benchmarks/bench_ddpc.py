"""D-DPC solver benchmark (issue 3): scale, linear solvers, threads, and SciPy side by side.

Sample: per_side^3 ellipsoidal grains (irregular star-shaped grains of mean radius ``--radius``,
i.e. ~20-26 vox diameter by default, with an internal attenuation gradient) on a jittered cubic lattice, each voxelised in its
own box (``GrainSet.from_volumes``), so 10 000 grains never need the whole volume.  Geometry:
cone beam, magnification 2, 2-unit pixels (one voxel in the sample plane), detector wide enough
for the whole rotated sample, 4 projections (0, 45, 90, 135 deg).  Motions: u in [-1, 1] vox,
w in [-6, 6] deg per component, data from the model (exact zero of F), start at q = 0.  Model:
Joseph's interpolating projection with its analytic Jacobian and a lumped beam by default
(``--method joseph --jacobian analytic --subrays 1``), the configuration we recommend for dense
packs; the thesis's chord model is ``--method jacobs --jacobian secant --subrays 2`` (its
lumped beam is a staircase in sub-voxel motions on rays nearly parallel to voxel faces, which
puts secondary minima in F within a few degrees of the solution; 2 x 2 sub-rays (3.27) smooth it).

Prints JSON lines (common.emit):

* ``ddpc.kernels``: one projection, one Jacobian, one J v and J^T r, Jacobian memory.
* ``ddpc.grainlab``: per linear solver and thread count -- wall time to convergence,
  iterations, the cost of one LM iteration broken down (projection, Jacobian, linear solve),
  the extra memory of the solve (peak RSS during correlate minus RSS before), error vs truth.
* ``ddpc.scipy_*``: ``scipy.optimize.least_squares(method="trf")`` on the same residual from
  the same start, with finite differences on the Jacobian's sparsity (what SciPy alone offers)
  and with our C++ Jacobian as a sparse matrix, and the ratio to grainlab.

    python benchmarks/bench_ddpc.py --grains-per-side 6 --scipy          # 216 grains vs SciPy
    python benchmarks/bench_ddpc.py --grains-per-side 10 --threads 1,2   # 1000 grains
    python benchmarks/bench_ddpc.py --grains-per-side 22 --solvers cg    # 10 648 grains
"""
from __future__ import annotations

import argparse
import os
import threading
import time

import numpy as np
from scipy.optimize import least_squares

import grainlab
from grainlab.ddpc import GrainSet, correlate
from grainlab.tomo import ConeBeam3D
from grainlab.tomo.samples import star_lattice

from common import emit, median_time  # noqa: E402  (run as a script from benchmarks/)


def lattice_sample(per_side: int, rng, radius=(9.0, 11.0), **options):
    """:func:`grainlab.tomo.samples.star_lattice` as a GrainSet; returns (grains, box side)."""
    volumes, size = star_lattice(per_side, rng, radius, **options)
    return GrainSet.from_volumes(volumes), size


def bench_geometry(size: float) -> ConeBeam3D:
    """Cone beam with magnification 2 whose detector holds the whole sample at every angle."""
    source = 4.0 * size
    near = source - size / np.sqrt(2)            # closest point of the rotating sample box
    half_width = 2.0 * source * (size / np.sqrt(2)) / near
    n = int(np.ceil(half_width)) + 4              # 2-unit pixels: 2 * half_width / 2
    return ConeBeam3D(source, 2 * source, 2.0, (n, n), [0.0, 45.0, 90.0, 135.0])


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak_rss_during(fn):
    """Run fn(); return (its result, peak RSS while it ran - RSS before), sampling every 20 ms."""
    base = rss_bytes()
    peak = [base]
    done = threading.Event()

    def watch():
        while not done.wait(0.02):
            peak[0] = max(peak[0], rss_bytes())

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        out = fn()
    finally:
        done.set()
        t.join()
    peak[0] = max(peak[0], rss_bytes())
    return out, peak[0] - base


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grains-per-side", type=int, default=3)
    ap.add_argument("--radius", type=float, nargs=2, default=(9.0, 11.0), help="range of mean grain radii (vox)")
    ap.add_argument("--solvers", default="cg", help="comma-separated: cg,direct")
    ap.add_argument("--threads", default="all", help="comma-separated thread counts, 'all' = all cores")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each kernel")
    ap.add_argument("--solve-all-threads", action="store_true",
                    help="run the solver at every --threads count (default: the first only; kernels at all)")
    ap.add_argument("--no-kernels", action="store_true", help="skip the kernel timings (large samples)")
    ap.add_argument("--scipy", action="store_true", help="also run scipy.optimize.least_squares")
    ap.add_argument("--scipy-budget", type=float, default=1800.0, help="wall-clock seconds per SciPy run")
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("--jacobian", default="analytic", help="correlate's jacobian option (default analytic)")
    ap.add_argument("--method", default="joseph", choices=("jacobs", "joseph"),
                    help="projection model of data and solver (default joseph; jacobs is the chord model)")
    ap.add_argument("--subrays", type=int, default=1,
                    help="beam model of data and solver: 1 lumped (default), n = n x n integrated sub-rays")
    args = ap.parse_args()
    all_threads = grainlab.get_num_threads()
    threads = [all_threads if t == "all" else int(t) for t in args.threads.split(",")]
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    gs, size = lattice_sample(args.grains_per_side, rng, tuple(args.radius))
    t_build = time.perf_counter() - t
    geo = bench_geometry(size)
    q_true = np.c_[rng.uniform(-1, 1, (gs.n_grains, 3)), np.deg2rad(rng.uniform(-6, 6, (gs.n_grains, 3)))]
    sub = args.subrays
    p = gs.project(geo, q_true, subrays=sub, method=args.method)
    q0 = np.zeros_like(q_true)
    params = {"grains": gs.n_grains, "sample_box": size, "grain_size_vox": [float(gs.size.min()), float(gs.size.max())],
              "grain_voxels_MiB": gs._data.nbytes / 2**20, "detector": list(geo.detector_shape), "angles": 4,
              "pixels": int(p.size), "subrays": sub, "method": args.method, "build_seconds": t_build}

    for nt in ([] if args.no_kernels else threads):   # kernel timings at every thread count
        grainlab.set_num_threads(nt)
        jac = gs.block_jacobian(geo, q0, subrays=sub, method=args.method)
        t_proj, _ = median_time(lambda: gs.project(geo, q0, subrays=sub, method=args.method), args.repeat)
        t_jac, _ = median_time(lambda: gs.block_jacobian(geo, q0, subrays=sub, method=args.method), args.repeat)
        t_sec, _ = median_time(lambda: gs.block_jacobian(geo, q0, subrays=sub, method=args.method, secant_step=1.0), args.repeat)
        v = rng.normal(size=jac.shape[1])
        t_jv, _ = median_time(lambda: jac.matvec(v), args.repeat)
        t_jtr, _ = median_time(lambda: jac.rmatvec(p), args.repeat)
        emit({"name": "ddpc.kernels", "params": {**params, "threads": nt}, "project_seconds": t_proj,
              "jacobian_seconds": t_jac, "secant_jacobian_seconds": t_sec, "jv_seconds": t_jv, "jtr_seconds": t_jtr,
              "jacobian_MiB": jac.nbytes / 2**20, "jacobian_values": int(jac.values.size)})
    jac = None  # free it before the solves

    t_ours, res_ours = None, None
    solve_threads = threads if args.solve_all_threads else threads[:1]
    for solver in args.solvers.split(","):
        for nt in solve_threads:
            grainlab.set_num_threads(nt)
            t = time.perf_counter()
            res, extra = peak_rss_during(lambda: correlate(gs, geo, p, q0=q0, gray_affine=False, linear_solver=solver, subrays=sub, method=args.method,
                                                           jacobian=args.jacobian, max_iterations=args.max_iterations))
            wall = time.perf_counter() - t
            if t_ours is None or (solver == "cg" and nt == all_threads):
                t_ours, res_ours = wall, res
            it = max(res.iterations, 1)
            emit({"name": "ddpc.grainlab", "params": {**params, "threads": nt, "linear_solver": solver, "jacobian": args.jacobian},
                  "seconds": wall, "iterations": res.iterations, "message": res.message,
                  "final_cost": res.cost[-1], "max_error_translation": float(np.abs(res.q - q_true)[:, :3].max()),
                  "max_error_rotation_deg": float(np.rad2deg(np.abs(res.q - q_true)[:, 3:]).max()),
                  "converged_grains": int(sum(s == "converged" for s in res.status)),
                  "grains_within_1e-6": int(np.sum(np.abs(res.q - q_true).max(axis=1) <= 1e-6)),
                  "grains_within_1e-3": int(np.sum(np.abs(res.q - q_true).max(axis=1) <= 1e-3)),
                  "per_iteration_seconds": {k: v / it for k, v in res.timing.items() if k != "cg_iterations_last_step"},
                  "cg_iterations_last_step": res.timing.get("cg_iterations_last_step"),
                  "solve_extra_MiB": extra / 2**20})
    grainlab.set_num_threads(all_threads)

    if not args.scipy:
        return
    y = p.ravel().astype(np.float64)
    ours_cost, ours_err = res_ours.cost[-1], float(np.abs(res_ours.q - q_true).max())

    class Track:
        """The residual with a wall-clock budget and a record of the best point, so that a
        SciPy run that would take hours is stopped and reported where it stands, and the time
        at which it first reaches grainlab's final F is known."""

        def __init__(self, budget):
            self.t0, self.budget = time.perf_counter(), budget
            self.best = (np.inf, q0.ravel().copy())
            self.t_match = None

        def __call__(self, x):
            if time.perf_counter() - self.t0 > self.budget:
                raise TimeoutError
            rr = gs.project(geo, x.reshape(q0.shape), subrays=sub, method=args.method).ravel() - y
            f = float(rr @ rr)
            if f < self.best[0]:
                self.best = (f, x.copy())
            if self.t_match is None and f <= ours_cost:
                self.t_match = time.perf_counter() - self.t0
            return rr

    def run_scipy(name, **kw):
        track = Track(args.scipy_budget)
        try:
            out = least_squares(track, q0.ravel(), method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                                **kw)
            finished, nfev = True, int(out.nfev)
        except TimeoutError:
            finished, nfev = False, None
        wall = time.perf_counter() - track.t0
        f_best, x_best = track.best
        emit({"name": name, "params": params, "seconds": wall, "finished": finished, "nfev": nfev,
              "best_cost": f_best, "max_error": float(np.abs(x_best.reshape(q0.shape) - q_true).max()),
              "grainlab_cost": ours_cost, "grainlab_max_error": ours_err, "grainlab_seconds": t_ours,
              "seconds_to_grainlab_cost": track.t_match,
              "speedup_grainlab": (track.t_match if track.t_match is not None else wall) / t_ours,
              "speedup_is_lower_bound": track.t_match is None})

    run_scipy("ddpc.scipy_trf_fd_sparsity", jac_sparsity=gs.jacobian(geo, q0, method=args.method) != 0, max_nfev=2000)
    # SciPy with our C++ Jacobian as a sparse matrix: the analytic one when we use it, else the
    # one-voxel secant (the chord model's analytic derivative spikes, see correlate)
    step = None if args.jacobian == "analytic" else 1.0
    run_scipy("ddpc.scipy_trf_our_jac", max_nfev=500,
              jac=lambda x: gs.jacobian(geo, x.reshape(q0.shape), subrays=sub, method=args.method, secant_step=step))


if __name__ == "__main__":
    main()
